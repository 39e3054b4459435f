"""The dynamics EKF on the simulated walk: accuracy and consistency against ground truth."""

import pytest

from humanoid_estimator.core.config import schema_param
from humanoid_estimator.replay.run import run_bag

from ..conftest import BAG_DIR


@pytest.fixture(scope='module')
def walk(talos_config, talos):
    if not (BAG_DIR / 'walk').is_dir():
        pytest.skip('bags/walk is not in the checkout')
    # The schema default of the dynamics model noise is the tuned one (config files generated
    # before it changed still carry the old value).
    name = 'filter.dynamics_model_noise'
    config = talos_config.replace(**{name: schema_param(name).default})
    return (run_bag(BAG_DIR / 'walk', config, 'dynamics', robot=talos),
            run_bag(BAG_DIR / 'walk', config, 'ins', robot=talos))


def test_walk_accuracy(walk):
    dyn, ins = walk
    m = dyn.metrics
    assert m['distance_m'] > 1.0
    assert m['final_horizontal_drift_percent'] <= 1.0
    assert m['ate_rmse_m'] <= 0.01
    assert m['tilt_rmse_deg'] <= 0.05      # measured 0.014 deg
    assert m['yaw_rmse_deg'] <= 0.5
    # The dynamics EKF measures the base velocity and tilt better than the inertial-kinematic
    # one (2.3 vs 6.3 mm/s, 0.014 vs 0.037 deg measured).
    assert m['linear_velocity_rmse_mps'] <= ins.metrics['linear_velocity_rmse_mps']
    assert m['tilt_rmse_deg'] <= ins.metrics['tilt_rmse_deg']
    assert m['angular_velocity_rmse_radps'] <= ins.metrics['angular_velocity_rmse_radps']


def test_walk_consistency(walk):
    dyn, _ = walk
    nees = dyn.metrics['nees']
    for part in ('pose', 'velocity'):
        dof = nees[part]['dof']
        # Conservative (small NEES) is tolerated down to a tenth; over-confidence is not.
        assert 0.1 * dof <= nees[part]['mean'] <= 3.0 * dof, (part, nees[part])
    stats = dyn.report()['estimator_stats']
    accepted = sum(stats['accepted'].values())
    assert sum(stats['rejected'].values()) <= 1e-3 * accepted
    assert dyn.report()['non_finite_estimates'] == 0
