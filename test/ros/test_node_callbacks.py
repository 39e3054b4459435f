"""The node's callbacks in-process: raw CDR in, samples into the pipeline, bad payloads counted."""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu, JointState

from humanoid_estimator.core.measurements import BaseState
from humanoid_estimator.ros.messages import OdometryFiller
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


def _state(seed, bad=None):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    a, b = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    state = BaseState(42.125, rng.normal(size=3), q / np.linalg.norm(q), rng.normal(size=3),
                      rng.normal(size=3), a @ a.T, b @ b.T)
    if bad is not None:
        field, index, value = bad
        getattr(state, field).flat[index] = value
    return state


@pytest.mark.parametrize('bad', [('position', 2, np.nan), ('quaternion', 0, np.inf),
                                 ('linear_velocity', 1, -np.inf), ('angular_velocity', 0, np.nan),
                                 ('pose_covariance', 35, np.nan), ('twist_covariance', 7, np.inf)])
def test_publish_sends_the_estimate_and_withholds_a_non_finite_one(node, monkeypatch, bad):
    sent = []
    monkeypatch.setattr(node.odom_pub, 'publish', sent.append)
    before = node._nonfinite
    state = _state(3)
    node._publish(state)
    filled = OdometryFiller(node.config['output.frame_id'], node.config['base_frame']).fill(state)
    (data,) = sent
    got = deserialize_message(data, Odometry)
    assert got.header == filled.header and got.child_frame_id == filled.child_frame_id
    assert got.pose == filled.pose and got.twist == filled.twist     # every value, exactly
    node._publish(_state(3, bad))
    assert len(sent) == 1 and node._nonfinite == before + 1
