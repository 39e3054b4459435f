"""``humanoid-estimator replay`` end to end on fixture bags (the ins estimator)."""

import json

import pytest

from humanoid_estimator import bags
from humanoid_estimator.cli import main

from ..conftest import CONFIG_DIR
from .synth import IMU_TOPIC, write_standing_bag

CONFIG = str(CONFIG_DIR / 'talos.yaml')


@pytest.fixture(scope='module')
def standing_bag(tmp_path_factory, talos):
    return write_standing_bag(tmp_path_factory.mktemp('cli') / 'stand', talos, duration=1.5)


def test_replay_cli_writes_report_bag_and_plot(tmp_path, standing_bag, capsys):
    out, report, plot = tmp_path / 'est', tmp_path / 'r.json', tmp_path / 'fig.png'
    status = main(['replay', str(standing_bag), '--config', CONFIG, '--estimator', 'ins',
                   '--out', str(out), '--report', str(report), '--plot', str(plot)])
    assert status == 0
    text = capsys.readouterr().out
    assert 'ATE' in text and 'mean NEES pose' in text and 'x real time' in text
    rep = json.loads(report.read_text())
    m = rep['metrics']
    # Standing still with a noisy IMU and encoders: the filter must hold the pose.
    assert m['ate_rmse_m'] < 2e-3
    assert m['tilt_rmse_deg'] < 0.1
    assert abs(m['final_yaw_error_deg']) < 0.1
    assert m['linear_velocity_rmse_mps'] < 5e-3
    assert m['contacts']['overall'] == 1.0
    assert rep['estimator'] == 'ins' and rep['estimator_stats']['accepted']['kinematics'] > 100
    assert rep['timing']['ticks'] == rep['estimates'] < rep['pipeline']['processed']['imu']
    assert plot.stat().st_size > 50_000 and plot.read_bytes()[:4] == b'\x89PNG'
    topics = bags.bag_topics(out)
    assert topics['/estimator/odom'] == bags.ODOMETRY
    assert topics['/estimator/contacts/left'] == bags.BOOL
    assert topics['/estimator/imu_bias'] == bags.IMU


def test_replay_cli_error_is_one_line(tmp_path, talos, capsys):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.1, omit=(IMU_TOPIC,))
    status = main(['replay', str(bag), '--config', CONFIG, '--no-progress'])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('humanoid-estimator replay: error:')
    assert IMU_TOPIC in err[0]


def test_replay_cli_refuses_existing_output(tmp_path, standing_bag, capsys):
    (tmp_path / 'exists').mkdir()
    status = main(['replay', str(standing_bag), '--config', CONFIG,
                   '--out', str(tmp_path / 'exists')])
    assert status == 2 and 'exists already' in capsys.readouterr().err


def test_progress_bar_draws_and_clears(standing_bag, capsys):
    status = main(['replay', str(standing_bag), '--config', CONFIG, '--progress', '--quiet'])
    assert status == 0
    captured = capsys.readouterr()
    assert captured.out == ''
    assert 'replay stand [' in captured.err and '% ' in captured.err
    assert captured.err.endswith('\r')          # the bar is wiped at the end


def test_no_progress_bar_off_a_terminal(standing_bag, capsys):
    assert main(['replay', str(standing_bag), '--config', CONFIG, '--quiet']) == 0
    assert 'replay stand [' not in capsys.readouterr().err


def test_no_estimate_exits_1_and_says_why(tmp_path, talos, capsys):
    # Every JointState holds NaN: counted rejections, ins never initialises.
    def nan_joints(topic, k, msg):
        if topic == '/joint_states':
            msg.position[0] = float('nan')
        return msg

    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.4, hook=nan_joints)
    report = tmp_path / 'r.json'
    status = main(['replay', str(bag), '--config', CONFIG, '--report', str(report)])
    assert status == 1
    out = capsys.readouterr()
    assert 'the estimator produced no estimate' in out.out
    rep = json.loads(report.read_text())
    assert rep['pipeline']['rejected'] == {'joints: NaN/Inf': 200}
    assert rep['metrics'] is None and rep['estimates'] == 0
