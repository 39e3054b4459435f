"""The ins estimator replayed on the bundled simulated bags, scored against their ground truth.

Run with config/talos.yaml as shipped (the README's command). Measured with it (ins of commit
183daf2): walk ATE 0.9 mm, drift 0.06 %, tilt 0.03 deg, velocity 8.5 mm/s, contact
agreement 94 %; sway ATE 1.5 mm, tilt 0.08 deg, velocity 8.6 mm/s, contacts 96 % (pose
NEES: see _assert_near_band).
The bounds are the issue's targets where ins meets them with margin (drift 1 %, tilt 0.3 deg,
height 1 cm), otherwise 2-10x the measured figure: generous enough not to flake, tight enough
that a broken filter, a wrong frame or sign, a lost contact or a mis-scored trajectory fails.
The contact bound is loose because the default thresholds (25 % / 10 % of the weight) detect
touchdown about 130 ms late; see test/core/test_ins.py for the tuned figures.
"""
import json

import pytest

from humanoid_estimator import bags
from humanoid_estimator.cli import main
from humanoid_estimator.replay.run import run_bag

from ..conftest import BAG_DIR, CONFIG_DIR


def test_walk_cli_report_within_bounds(tmp_path, capsys):
    out, report = tmp_path / 'walk_est', tmp_path / 'walk.json'
    status = main(['replay', str(BAG_DIR / 'walk'), '--config', str(CONFIG_DIR / 'talos.yaml'),
                   '--estimator', 'ins', '--out', str(out), '--report', str(report)])
    assert status == 0
    text = capsys.readouterr().out
    assert 'final horizontal drift' in text
    rep = json.loads(report.read_text())
    m = rep['metrics']
    # The table prints the errors in millimetres (sub-millimetre here).
    assert f"ATE (position RMSE, start aligned)     {1e3 * m['ate_rmse_m']:.3f} mm" in text
    assert 1.5 < m['distance_m'] < 2.5                      # the walk was scored in full
    assert m['final_horizontal_drift_percent'] < 1.0
    assert m['ate_rmse_m'] < 0.01
    assert abs(m['final_vertical_error_m']) < 0.01
    assert m['tilt_rmse_deg'] < 0.3
    assert abs(m['final_yaw_error_deg']) < 0.5
    assert m['linear_velocity_rmse_mps'] < 0.02
    assert m['contacts']['overall'] > 0.9
    _assert_near_band(m['nees'])
    assert 0.3 < m['nees']['velocity']['mean'] < 10.0
    assert not rep['pipeline']['rejected'] and rep['pipeline']['resets'] == 0
    assert rep['non_finite_estimates'] == 0
    assert rep['estimates'] > 0.95 * rep['pipeline']['processed']['imu']
    n_odom = sum(1 for _ in bags.read_messages(out, ['/estimator/odom'], raw=['/estimator/odom']))
    assert n_odom == rep['estimates']


def test_sway_within_bounds(talos_config, talos):
    result = run_bag(BAG_DIR / 'sway', talos_config, 'ins', robot=talos)
    m = result.metrics
    assert m['ate_rmse_m'] < 0.008
    assert abs(m['final_vertical_error_m']) < 0.01
    assert m['tilt_rmse_deg'] < 0.4
    assert m['linear_velocity_rmse_mps'] < 0.02
    assert m['contacts']['overall'] > 0.9
    assert result.estimator_stats.accepted['kinematics'] > 0.95 * len(result.estimates)
    _assert_near_band(m['nees'])


def _assert_near_band(nees):
    """Assert the mean pose NEES inside its 95 % band (with a fifth of slack either side).

    Measured (config/talos.yaml): walk 5.79 [4.9, 7.2], sway 7.79 [4.1, 8.2]. The defaults are
    the simulated Talos's noise (README, "Consistency"): with the margins a real floor and
    robot need (config/icub.yaml's) the filter was 10 times too conservative (walk 0.52), and
    that fails here, as does over-confidence. The 3-dof blocks are bounded loosely (1/6 to 3
    times their expected 3).
    """
    lo, hi = nees['pose']['band']
    assert 0.8 * lo <= nees['pose']['mean'] <= 1.2 * hi, nees['pose']
    for block in ('position', 'orientation'):
        assert 0.5 <= nees[block]['mean'] <= 9.0, (block, nees[block])


@pytest.mark.parametrize('name', ['walk', 'sway'])
def test_sample_bag_holds_the_contract(name, talos_config):
    topics = bags.bag_topics(BAG_DIR / name)
    for key in ('imu.topic', 'joint_states.topic', 'feet.left.wrench_topic',
                'feet.right.wrench_topic', 'ground_truth.topic'):
        assert talos_config[key] in topics
    assert bags.TRUE_IMU_BIAS_TOPIC in topics
