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


@pytest.fixture(scope='module')
def sway(talos_config, talos):
    if not (BAG_DIR / 'sway').is_dir():
        pytest.skip('bags/sway is not in the checkout')
    return run_bag(BAG_DIR / 'sway', talos_config, 'dynamics', robot=talos)


def test_walk_accuracy(walk):
    dyn, ins = walk
    m = dyn.metrics
    assert m['distance_m'] > 1.0
    assert m['final_horizontal_drift_percent'] <= 1.0
    assert m['ate_rmse_m'] <= 0.01
    assert m['tilt_rmse_deg'] <= 0.03      # measured 0.0073 deg
    assert m['yaw_rmse_deg'] <= 0.5
    # The dynamics EKF measures the base velocity and tilt better than the inertial-kinematic
    # one (2.3 vs 6.3 mm/s, 0.0073 vs 0.0106 deg measured).
    assert m['linear_velocity_rmse_mps'] <= ins.metrics['linear_velocity_rmse_mps']
    assert m['tilt_rmse_deg'] <= ins.metrics['tilt_rmse_deg']
    assert m['angular_velocity_rmse_radps'] <= ins.metrics['angular_velocity_rmse_radps']


def _assert_consistent(result, low=0.8, high=1.2):
    """Assert the mean pose NEES in its 95 % band (times low, high) and sane blocks."""
    nees = result.metrics['nees']
    lo, hi = nees['pose']['band']
    assert low * lo <= nees['pose']['mean'] <= high * hi, nees['pose']
    # Position and orientation (3 dof each) and velocity (3 dof): neither far over- nor
    # under-confident.
    for part in ('position', 'orientation', 'velocity'):
        assert 0.1 <= nees[part]['mean'] <= 6.0, (part, nees[part])
    stats = result.report()['estimator_stats']
    accepted = sum(stats['accepted'].values())
    assert sum(stats['rejected'].values()) <= 1e-3 * accepted
    assert result.report()['non_finite_estimates'] == 0


def test_walk_consistency(walk):
    # Measured: pose NEES 4.44 [4.4, 7.9] (position 2.1, orientation 1.4, velocity 1.7).
    _assert_consistent(walk[0])


def test_sway_consistency(sway):
    """Standing on both feet: the odom frame is the initial pose, nothing slips.

    Measured: pose NEES 6.96 [4.6, 7.6] (it was 0.49 with the initial position and yaw priors
    the start alignment removes, and random walks of the stance feet per second).
    """
    _assert_consistent(sway)
    m = sway.metrics
    assert m['ate_rmse_m'] <= 2e-3 and m['tilt_rmse_deg'] <= 0.03
