"""The optimised ``ins`` EKF reproduces the straightforward reference within 1e-9.

Both run through the same replay harness on the first seconds of the bundled walk (rest,
initialisation, then steps: contacts made and broken, single and double stance), and every
output field of every tick is compared, as are the update counters and the final covariance.
"""

import pytest

from humanoid_estimator.core.ins import InsEstimator

from .equivalence import FIELDS, assert_field_matches, assert_stats_match, replay_both
from .ins_reference import ReferenceInsEstimator

SECONDS = 4.0


@pytest.fixture(scope='module')
def replays(tmp_path_factory, talos_config, talos):
    return replay_both(tmp_path_factory, talos_config, InsEstimator(talos, talos_config),
                       ReferenceInsEstimator(talos, talos_config), SECONDS)


def test_slice_exercises_contact_changes(replays):
    fast, _, _, _ = replays
    changes = [text for _, text in fast.estimator_stats.events if 'contact' in text]
    assert len(changes) >= 4          # feet lifted and put down: single and double stance
    assert len(fast.estimates) > 0.8 * SECONDS * 1000


@pytest.mark.parametrize('field', (*FIELDS, 'gyro_bias', 'accel_bias'))
def test_every_output_field_matches(replays, field):
    fast, ref, _, _ = replays
    assert_field_matches(fast, ref, field)


def test_contacts_counters_and_covariance_match(replays):
    assert_stats_match(*replays)
