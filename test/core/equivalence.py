"""Shared checks of the equivalence tests: an optimised estimator against its frozen reference.

Both estimators run through the same replay harness on the first seconds of the bundled walk;
every output field of every tick, the update counters, the event times, the final covariance
and the last update of each measurement group must agree.
"""

import numpy as np
import pytest

from humanoid_estimator.replay.run import run_bag

from ..conftest import BAG_DIR, head_of_bag

TOL = 1e-9
FIELDS = ('t', 'position', 'quaternion', 'linear_velocity', 'angular_velocity',
          'pose_covariance', 'twist_covariance')


def replay_both(tmp_path_factory, config, fast, ref, seconds):
    """Replay the first ``seconds`` of bags/walk through both estimators."""
    bag = tmp_path_factory.mktemp(f'{fast.name}_equivalence') / 'walk_head'
    head_of_bag(BAG_DIR / 'walk', bag, seconds)
    return run_bag(bag, config, fast), run_bag(bag, config, ref), fast, ref


def assert_field_matches(fast, ref, field, tol=TOL):
    """Assert one output field of every tick agrees within ``tol``."""
    a, b = getattr(fast.estimates, field), getattr(ref.estimates, field)
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0.0, atol=tol)


def assert_stats_match(fast, ref, fast_est, ref_est, tol=TOL):
    """Assert contacts, counters, event times, P and each group's last update agree."""
    for foot in ('left', 'right'):
        np.testing.assert_array_equal(fast.estimates.contacts[foot], ref.estimates.contacts[foot])
    assert fast.estimator_stats.accepted == ref.estimator_stats.accepted
    assert fast.estimator_stats.rejected == ref.estimator_stats.rejected
    assert fast_est.stats.isolated == ref_est.stats.isolated
    assert [t for t, _ in fast.estimator_stats.events] == [
        t for t, _ in ref.estimator_stats.events]
    np.testing.assert_allclose(fast_est.P, ref_est.P, rtol=0.0, atol=tol)
    for group, info in ref.estimator_stats.last.items():
        mine = fast.estimator_stats.last[group]
        assert mine.accepted == info.accepted
        np.testing.assert_allclose(mine.innovation, info.innovation, rtol=0.0, atol=tol)
        np.testing.assert_allclose(mine.covariance, info.covariance, rtol=0.0, atol=tol)
        assert mine.nis == pytest.approx(info.nis, rel=1e-7, abs=1e-9)
