"""The node in its own process against played bags: missing foot, stopped sensor, clock jump.

Each test starts the node (config/talos.yaml, diagnostics every 0.25 s, reliable inputs so a
busy machine delays rather than drops samples), the recorder on the node's outputs and the
player on a standing-still fixture bag (test/replay/synth.py, 500 Hz, seeded noise), then reads
the recorded Odometry and diagnostics.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from humanoid_estimator.ros.monitor import ERROR, OK, WARN

from ..replay.synth import T0, write_standing_bag
from .conftest import (
    FILTER,
    SENSOR_TOPICS,
    read_diagnostics,
    read_odometry,
    wait_until_drained,
)

RATE = 500.0         # [Hz] of the fixture bags
NODE_ARGS = ('-p', 'diagnostics.period:=0.25', '-p', 'qos.reliability:=reliable',
             '-p', 'qos.history:=keep_all')


def run_live(procs, out, bag, topics, node_args=(), play_args=()):
    """Play ``bag`` into a node; return (node log, odometry, diagnostics, end of play [ns])."""
    node = procs.node(*NODE_ARGS, *node_args)
    node.wait_for('ready', 60)
    rec = procs.recorder(out, ['/estimator/odom', '/diagnostics'])
    rec.wait_for('recording /estimator/odom', 30)
    rec.wait_for('recording /diagnostics', 30)
    time.sleep(0.5)
    player = procs.play(bag, '--topics', *topics, '--qos-history', 'keep_all', *play_args)
    assert player.wait(120) == 0, player.output()
    end_ns = time.time_ns()
    wait_until_drained(node)
    time.sleep(0.5)
    assert rec.stop() == 0
    assert node.stop() == 0
    log = node.output()
    assert 'Traceback' not in log
    return log, read_odometry(out), read_diagnostics(out), end_ns


def filter_levels(diags):
    """Return [(stamp, level, message, values)] of the filter while the IMU still arrived.

    The end of the bag stops every stream (an error, by design): the diagnostics from the last
    one with the IMU flowing on (when the streams time out, a few ms apart) are left out.
    """
    flowing = [i for i, d in enumerate(diags)
               if d.status['humanoid_estimator: input imu'][2]['status'] == 'ok']
    return [(d.stamp, *d.status[FILTER]) for d in diags[:flowing[-1]]] if flowing else []


def test_missing_foot_topic_warns_and_runs_on(procs, tmp_path, talos):
    bag = write_standing_bag(tmp_path / 'stand', talos, duration=3.0, rate=RATE,
                             omit=('/left_foot/wrench',))
    topics = [t for t in SENSOR_TOPICS if t != '/left_foot/wrench']
    log, (t, odom), diags, end = run_live(procs, tmp_path / 'out', bag, topics)
    assert 'no left message' in log and 'running without the left foot' in log
    # Odometry for every tick after the 0.2 s initialisation, and the pose holds (standing).
    assert t.size >= 0.97 * (3.0 - 0.2) * RATE
    assert np.max(np.linalg.norm(odom[:, 0:3] - odom[0, 0:3], axis=1)) < 0.01
    levels = filter_levels(diags)   # before the streams time out
    assert any(lv == WARN and 'left missing' in msg for _, lv, msg, _ in levels)
    assert all(lv != ERROR for _, lv, _, _ in levels), levels
    final = levels[-1][3]
    assert 'left' not in final['streams_awaited'].split()
    assert diags[-1].status['humanoid_estimator: input left'][0] == WARN


@pytest.mark.parametrize('stream', ['right', 'imu'])
def test_stopped_sensor_is_an_error_until_it_returns(procs, tmp_path, talos, stream):
    topic = {'right': '/right_foot/wrench', 'imu': '/imu'}[stream]
    bag = write_standing_bag(tmp_path / 'stand', talos, duration=4.5, rate=RATE,
                             silence={topic: (1.0, 2.5)})
    log, (t, odom), diags, end = run_live(procs, tmp_path / 'out', bag, SENSOR_TOPICS)
    assert f'{stream} input stopped' in log and f'{stream} input resumed' in log
    levels = filter_levels(diags)
    error_at = [i for i, (_, lv, msg, _) in enumerate(levels)
                if lv == ERROR and f'{stream} stopped' in msg]
    assert error_at, levels
    after = levels[error_at[-1] + 1:]
    assert after and after[-1][1] == OK, after           # recovered once it returned
    assert after[-1][3]['streams_awaited'].split() == ['imu', 'joints', 'left', 'right']
    rel = t - T0
    if stream == 'imu':    # no IMU, no tick: the output pauses and resumes
        assert np.sum((rel > 1.01) & (rel < 2.49)) == 0 and np.sum(rel > 2.6) > 500
    else:                  # a foot missing for a while: the estimate goes on
        assert np.sum((rel > 1.0) & (rel < 2.5)) >= 0.97 * 1.5 * RATE
    assert np.all(np.isfinite(odom))


def test_clock_jump_back_resets_with_a_warning(procs, tmp_path, talos):
    bag = write_standing_bag(tmp_path / 'stand', talos, duration=2.0, rate=RATE)
    log, (t, odom), diags, end = run_live(
        procs, tmp_path / 'out', bag, SENSOR_TOPICS, node_args=('-p', 'use_sim_time:=true'),
        play_args=('--loop', '2', '--clock'))
    assert 'clock jumped back' in log and 'filter reset' in log
    jumps = np.flatnonzero(np.diff(t) < -1.0)
    assert jumps.size == 1
    assert jumps[0] >= 0.97 * 1.8 * RATE and t.size - jumps[0] >= 0.97 * 1.8 * RATE
    assert np.all(np.isfinite(odom))
    levels = filter_levels(diags)
    assert any(lv == WARN and 'filter reset' in msg for _, lv, msg, _ in levels)
    assert levels[-1][3]['resets'] == '1'
    # use_sim_time: the diagnostics are stamped with the bag's clock, not the system's.
    playing = [d.stamp for d in diags if d.stamp > 0 and d.log_time <= end]
    assert playing and all(T0 - 0.1 <= s <= T0 + 2.1 for s in playing)


def test_unconvertible_messages_are_counted_and_warned(procs, tmp_path, talos):
    def spoil(topic, k, msg):
        if topic == '/imu' and k % 100 == 50:        # NaN gyro: 15 of 1500 IMU messages
            msg.angular_velocity.x = float('nan')
        return msg

    bag = write_standing_bag(tmp_path / 'stand', talos, duration=3.0, rate=RATE, hook=spoil)
    log, (t, odom), diags, end = run_live(procs, tmp_path / 'out', bag, SENSOR_TOPICS)
    assert '/imu: message rejected: Imu holds NaN or Inf' in log
    assert log.count('message rejected') < 15                   # the warning is throttled
    final = diags[-1].status
    assert final[FILTER][2]['rejected'] == '15'
    assert final['humanoid_estimator: input imu'][2]['rejected'] == '15'
    levels = filter_levels(diags)
    assert any(lv == WARN and 'rejected' in msg for _, lv, msg, _ in levels)
    assert np.all(np.isfinite(odom)) and t.size >= 0.95 * (3.0 - 0.2) * RATE


def test_dynamics_estimator_selected_by_parameter(procs, tmp_path, talos):
    bag = write_standing_bag(tmp_path / 'stand', talos, duration=1.5, rate=RATE)
    log, (t, odom), diags, end = run_live(procs, tmp_path / 'out', bag, SENSOR_TOPICS,
                                          node_args=('-p', 'estimator:=dynamics'))
    assert 'ready: estimator dynamics' in log
    assert diags[-1].status[FILTER][2]['estimator'] == 'dynamics'
    assert t.size >= 0.9 * (1.5 - 0.2) * RATE and np.all(np.isfinite(odom))
    # Standing still: the estimate stays where it started (to within a centimetre).
    assert np.max(np.linalg.norm(odom[:, 0:3] - odom[0, 0:3], axis=1)) < 0.01
