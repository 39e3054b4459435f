"""The dynamics EKF on the simulated walk: accuracy and consistency against ground truth."""

import pytest

from humanoid_estimator.core.config import schema_param
from humanoid_estimator.replay.run import run_bag

from ..conftest import BAG_DIR, head_of_bag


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
    assert m['ate_rmse_m'] <= 3e-4         # measured 0.058 mm (0.46 mm without the sole creep)
    assert m['tilt_rmse_deg'] <= 0.01      # measured 0.0019 deg
    assert m['yaw_rmse_deg'] <= 0.5
    # The dynamics EKF measures the base velocity and tilt better than the inertial-kinematic
    # one (1.06 vs 5.8 mm/s, 0.0019 vs 0.0054 deg measured).
    assert m['linear_velocity_rmse_mps'] <= ins.metrics['linear_velocity_rmse_mps']
    assert m['tilt_rmse_deg'] <= ins.metrics['tilt_rmse_deg']
    assert m['angular_velocity_rmse_radps'] <= ins.metrics['angular_velocity_rmse_radps']


def _assert_consistent(result):
    """Assert the mean pose NEES inside its band (0.6 times its bottom to 1.2 times its top).

    With config/talos.yaml's noise (the simulated Talos's; README, "Consistency"). Before, with
    the margins of a real floor and robot, it was 0.35 (walk) and 1.07 (sway): that fails, as
    over-confidence does. The 3-dof blocks: 1/100 to 2 times their 3 (the velocity is 6 times
    too wide in variance on the nominal robot: its model noise is sized for a 5 % mass error).
    """
    nees = result.metrics['nees']
    lo, hi = nees['pose']['band']
    assert 0.6 * lo <= nees['pose']['mean'] <= 1.2 * hi, nees['pose']
    for part in ('position', 'orientation', 'velocity'):
        assert 0.03 <= nees[part]['mean'] <= 6.0, (part, nees[part])
    stats = result.report()['estimator_stats']
    accepted = sum(stats['accepted'].values())
    assert sum(stats['rejected'].values()) <= 1e-3 * accepted
    assert result.report()['non_finite_estimates'] == 0


def test_walk_consistency(walk):
    # Measured: pose NEES 5.75 [4.5, 7.7] (position 2.80, orientation 3.13, velocity 0.47).
    _assert_consistent(walk[0])


def test_sway_consistency(sway):
    """Standing on both feet: the odom frame is the initial pose, nothing slips.

    Measured: pose NEES 6.68 [3.6, 9.0] (position 4.23, orientation 1.99, velocity 0.44);
    ATE 0.06 mm, tilt 0.0013 deg.
    """
    _assert_consistent(sway)
    m = sway.metrics
    assert m['ate_rmse_m'] <= 3e-4 and m['tilt_rmse_deg'] <= 0.01


def test_walk_survives_a_torque_noise_set_too_low(tmp_path, talos_config, talos):
    """Half the simulated torque noise: the predicted joint velocities are too confident.

    The 32-row encoder groups then fail their gate on many ticks (their NIS scales with the
    noise ratio: about twice its 32). Rejected whole, the filter lost the encoders within
    2 s of the first step and diverged (position error 0.1 m at 2.2 s, then a reset with no
    estimate until the next rest). Each channel that passes alone is applied instead, and the
    walk is estimated as with the right noise (ATE 0.064 mm against 0.063).
    """
    if not (BAG_DIR / 'walk').is_dir():
        pytest.skip('bags/walk is not in the checkout')
    bag = tmp_path / 'walk_head'
    head_of_bag(BAG_DIR / 'walk', bag, 5.0)
    config = talos_config.replace(**{'joints.torque_noise': 0.25})
    result = run_bag(bag, config, 'dynamics', robot=talos)
    report = result.report()
    assert not [msg for _, msg in result.warnings if 'diverged' in msg], result.warnings
    assert report['estimator_stats']['isolated_rows'].get('joint_velocity', 0) > 0
    m = result.metrics
    assert m['ate_rmse_m'] <= 3e-4 and m['tilt_rmse_deg'] <= 0.01, m
    assert m['linear_velocity_rmse_mps'] <= 0.005, m
