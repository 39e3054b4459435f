"""Message conversion (Odometry, diagnostics) and the stream-supervision rules, without a graph."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message

from humanoid_estimator.core.convert import odometry_values
from humanoid_estimator.core.errors import BagError
from humanoid_estimator.core.measurements import BaseState
from humanoid_estimator.replay.cdr import OdometryEncoder
from humanoid_estimator.ros.messages import (
    OdometryFiller,
    diagnostic_level,
    diagnostic_status,
    diagnostic_values,
    message_class,
)
from humanoid_estimator.ros.monitor import ERROR, OK, WARN, StreamMonitor, assess


def _state(seed: int) -> BaseState:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    a, b = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    return BaseState(123.456789, rng.normal(size=3), q / np.linalg.norm(q), rng.normal(size=3),
                     rng.normal(size=3), a @ a.T, b @ b.T)


def _fields(msg: Odometry) -> np.ndarray:
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    return np.concatenate(([p.x, p.y, p.z, o.x, o.y, o.z, o.w], msg.pose.covariance,
                           [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], msg.twist.covariance))


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_odometry_filler_and_cdr_encoder_agree(seed):
    state = _state(seed)
    filled = OdometryFiller('odom', 'base_link').fill(state)
    assert filled.header.frame_id == 'odom' and filled.child_frame_id == 'base_link'
    assert (filled.header.stamp.sec, filled.header.stamp.nanosec) == (123, 456789000)
    assert np.array_equal(np.array(filled.pose.covariance).reshape(6, 6), state.pose_covariance)
    v = odometry_values(state)
    decoded = deserialize_message(OdometryEncoder('odom', 'base_link')(*v), Odometry)
    assert decoded.header == filled.header and decoded.child_frame_id == 'base_link'
    assert np.array_equal(_fields(decoded), _fields(filled))
    again = deserialize_message(serialize_message(filled), Odometry)
    assert np.array_equal(_fields(again), _fields(filled))


def test_diagnostic_helpers():
    s = diagnostic_status('x', WARN, 'left missing', 'talos', {'rate': 999.9999, 'ok': True,
                                                                'n': 3})
    assert diagnostic_level(s) == WARN and s.level == b'\x01'
    assert diagnostic_values(s) == {'rate': '1000', 'ok': 'true', 'n': '3'}
    assert message_class('sensor_msgs/msg/Imu').__name__ == 'Imu'
    with pytest.raises(BagError, match='not installed'):
        message_class('no_such_pkg/msg/Thing')
    with pytest.raises(BagError, match='pkg/msg/Name'):
        message_class('sensor_msgs/Imu')


def _feed(mon, stream, t0, t1, rate):
    for k in range(int((t1 - t0) * rate)):
        t = t0 + k / rate
        mon.seen(stream, t, 50.0 + t)


def test_monitor_missing_foot_is_a_warning_and_leaves_the_pipeline():
    mon = StreamMonitor(timeout=0.5)
    assert mon.update(0.0) == [] and mon.active() == ('imu', 'joints', 'left', 'right')
    level, message = assess(mon, outputs=0, had_output=False, resets=0, problems=Counter())
    assert level == WARN and 'waiting for input' in message
    for s in ('imu', 'joints', 'right'):
        _feed(mon, s, 0.0, 0.6, 1000.0)
    events = mon.update(0.6)
    assert [(lv, s) for lv, s, _ in events] == [(WARN, 'left')]
    assert mon.active() == ('imu', 'joints', 'right')
    assert mon.states['imu'].rate() == pytest.approx(1000.0)
    level, message = assess(mon, outputs=600, had_output=True, resets=0, problems=Counter())
    assert level == WARN and message == 'left missing'
    assert mon.seen('left', 0.7, 50.7) == 'left input resumed'
    assert mon.active() == ('imu', 'joints', 'left', 'right')


def test_monitor_stopped_stream_is_an_error_until_it_returns():
    mon = StreamMonitor(timeout=0.5)
    for s in ('imu', 'joints', 'left', 'right'):
        _feed(mon, s, 0.0, 1.0, 500.0)
    mon.update(1.0)
    mon.start_period()
    assert assess(mon, outputs=0, had_output=True, resets=0, problems=Counter())[0] == OK
    _feed(mon, 'imu', 1.0, 2.0, 500.0)
    _feed(mon, 'joints', 1.0, 2.0, 500.0)
    _feed(mon, 'left', 1.0, 2.0, 500.0)
    events = mon.update(2.0)
    assert [(lv, s) for lv, s, _ in events] == [(ERROR, 'right')]
    level, message = assess(mon, outputs=500, had_output=True, resets=0, problems=Counter())
    assert level == ERROR and 'right stopped' in message
    assert mon.update(2.1) == []                       # reported once
    assert mon.seen('right', 2.2, 52.2) == 'right input resumed'
    mon.start_period()
    _feed(mon, 'imu', 2.2, 2.5, 500.0)
    assert assess(mon, outputs=150, had_output=True, resets=0, problems=Counter())[0] == OK
    assert assess(mon, outputs=150, had_output=True, resets=0,
                  problems=Counter(rejected=2))[0] == WARN
    assert assess(mon, outputs=0, had_output=True, resets=0, problems=Counter())[0] == ERROR
    assert assess(mon, outputs=0, had_output=True, resets=1, problems=Counter())[0] == WARN


def test_monitor_missing_imu_is_an_error():
    mon = StreamMonitor(timeout=0.5)
    _feed(mon, 'joints', 0.0, 1.0, 100.0)
    events = mon.update(1.0)
    assert (ERROR, 'imu') in [(lv, s) for lv, s, _ in events]
    assert 'imu' in mon.active()          # the IMU drives the filter: always awaited
    assert assess(mon, outputs=0, had_output=False, resets=0, problems=Counter())[0] == ERROR
