"""The node's callbacks in-process: raw CDR in, samples into the pipeline, bad payloads counted."""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu, JointState

from humanoid_estimator.ros.node import EstimatorNode


@pytest.fixture(scope='module')
def node():
    context = rclpy.Context()
    rclpy.init(context=context)
    n = EstimatorNode(context=context)
    yield n
    n.destroy_node()
    rclpy.shutdown(context=context)


def _callbacks(node):
    return {s.topic_name: s.callback for s in node.subscriptions}


def test_raw_messages_reach_the_pipeline(node, talos):
    cb = _callbacks(node)
    before = dict(node.pipeline.stats.received)
    imu = Imu()
    imu.header.stamp.sec, imu.header.frame_id = 5, 'imu_link'
    imu.linear_acceleration.z = -9.81
    cb['/imu'](serialize_message(imu))
    js = JointState(name=list(talos.joint_names), position=[0.0] * talos.nj,
                    velocity=[0.0] * talos.nj)
    js.header.stamp.sec = 5
    cb['/joint_states'](serialize_message(js))
    w = WrenchStamped()
    w.header.stamp.sec, w.header.frame_id = 5, 'left_sole_link'
    w.wrench.force.z = 400.0
    cb['/left_foot/wrench'](serialize_message(w))
    got = node.pipeline.stats.received
    for stream in ('imu', 'joints', 'left'):
        assert got[stream] == before.get(stream, 0) + 1
    assert not node.pipeline.stats.rejected


def test_bad_payloads_are_counted_not_raised(node, talos):
    cb = _callbacks(node)
    cb['/imu'](b'\x00\x01\x00\x00' + b'\x07' * 5)          # truncated payload
    js = JointState(name=['only_one'], position=[0.0], velocity=[0.0])
    js.header.stamp.sec = 6
    cb['/joint_states'](serialize_message(js))             # lacks the model's joints
    imu = Imu()
    imu.header.stamp.sec = 6
    imu.angular_velocity.x = float('inf')
    cb['/imu'](serialize_message(imu))
    reasons = {r for (_, r) in node.pipeline.stats.rejected}
    assert any(r.startswith('undecodable message') for r in reasons), reasons
    assert any('JointState lacks' in r for r in reasons), reasons
    assert 'Imu holds NaN or Inf' in reasons
    diag = node.diagnostics()
    values = {kv.key: kv.value for kv in diag.status[0].values}
    assert int(values['rejected']) == 3
    assert diag.status[0].level == b'\x01'                 # WARN: rejected in the period
    assert np.isfinite(float(values['tick_time_mean_ms']))
