"""The optimised ``ins`` EKF reproduces the straightforward reference within 1e-9.

Both run through the same replay harness on the first seconds of the bundled walk (rest,
initialisation, then steps: contacts made and broken, single and double stance), and every
output field of every tick is compared, as are the update counters and the final covariance.
"""

import numpy as np
import pytest

from humanoid_estimator.core.ins import InsEstimator
from humanoid_estimator.replay.run import run_bag

from ..conftest import BAG_DIR, head_of_bag
from .ins_reference import ReferenceInsEstimator

SECONDS = 4.0
TOL = 1e-9
FIELDS = ('t', 'position', 'quaternion', 'linear_velocity', 'angular_velocity',
          'pose_covariance', 'twist_covariance', 'gyro_bias', 'accel_bias')


@pytest.fixture(scope='module')
def replays(tmp_path_factory, talos_config, talos):
    bag = tmp_path_factory.mktemp('equivalence') / 'walk_head'
    head_of_bag(BAG_DIR / 'walk', bag, SECONDS)
    fast = InsEstimator(talos, talos_config)
    ref = ReferenceInsEstimator(talos, talos_config)
    return run_bag(bag, talos_config, fast), run_bag(bag, talos_config, ref), fast, ref


def test_slice_exercises_contact_changes(replays):
    fast, _, _, _ = replays
    changes = [text for _, text in fast.estimator_stats.events if 'contact' in text]
    assert len(changes) >= 4          # feet lifted and put down: single and double stance
    assert len(fast.estimates) > 0.8 * SECONDS * 1000


@pytest.mark.parametrize('field', FIELDS)
def test_every_output_field_matches(replays, field):
    fast, ref, _, _ = replays
    a, b = getattr(fast.estimates, field), getattr(ref.estimates, field)
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0.0, atol=TOL)


def test_contacts_counters_and_covariance_match(replays):
    fast, ref, fast_est, ref_est = replays
    for foot in ('left', 'right'):
        np.testing.assert_array_equal(fast.estimates.contacts[foot], ref.estimates.contacts[foot])
    assert fast.estimator_stats.accepted == ref.estimator_stats.accepted
    assert fast.estimator_stats.rejected == ref.estimator_stats.rejected
    assert [t for t, _ in fast.estimator_stats.events] == [
        t for t, _ in ref.estimator_stats.events]
    np.testing.assert_allclose(fast_est.P, ref_est.P, rtol=0.0, atol=TOL)
    for group, info in ref.estimator_stats.last.items():
        mine = fast.estimator_stats.last[group]
        assert mine.accepted == info.accepted
        np.testing.assert_allclose(mine.innovation, info.innovation, rtol=0.0, atol=TOL)
        np.testing.assert_allclose(mine.covariance, info.covariance, rtol=0.0, atol=TOL)
        assert mine.nis == pytest.approx(info.nis, rel=1e-7, abs=1e-9)
