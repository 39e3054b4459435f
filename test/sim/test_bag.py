"""Bags written by the simulator: the data contract, both readers, bit-for-bit regeneration."""

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from humanoid_estimator.bags import (
    TRUE_CONTACT_TOPIC,
    TRUE_IMU_BIAS_TOPIC,
    bag_topics,
    read_messages,
)
from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.sim.run import record, run_scenario
from humanoid_estimator.sim.scenarios import ScenarioOptions
from humanoid_estimator.sim.sensors import SensorNoise

CONTRACT = {
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/imu': 'sensor_msgs/msg/Imu',
    '/left_foot/wrench': 'geometry_msgs/msg/WrenchStamped',
    '/right_foot/wrench': 'geometry_msgs/msg/WrenchStamped',
    '/ground_truth/odom': 'nav_msgs/msg/Odometry',
    TRUE_CONTACT_TOPIC.format(foot='left'): 'std_msgs/msg/Bool',
    TRUE_CONTACT_TOPIC.format(foot='right'): 'std_msgs/msg/Bool',
    TRUE_IMU_BIAS_TOPIC: 'sensor_msgs/msg/Imu',
}


@pytest.fixture(scope='module')
def noisy(talos):
    return run_scenario(talos, 'stand', ScenarioOptions(duration=0.5, rest_end=0.0),
                        noise=SensorNoise(), seed=3)


@pytest.fixture(scope='module')
def noisy_bag(tmp_path_factory, talos, talos_config, noisy):
    path = tmp_path_factory.mktemp('a') / 'stand'
    record(noisy, path, talos, talos_config, SensorNoise())
    return path


def test_topics_and_types(noisy_bag):
    assert bag_topics(noisy_bag) == CONTRACT


def test_round_trip_rosbags(noisy_bag, noisy, talos):
    n = noisy.log.n
    counts = dict.fromkeys(CONTRACT, 0)
    for m in read_messages(noisy_bag):
        counts[m.topic] += 1
        stamp = m.msg.header.stamp if hasattr(m.msg, 'header') else None
        if stamp is not None:
            assert stamp.sec * 10 ** 9 + stamp.nanosec == m.log_time
        k = (m.log_time - 100 * 10 ** 9) // 10 ** 6
        if m.topic == '/joint_states':
            assert list(m.msg.name) == list(talos.joint_names)
            np.testing.assert_array_equal(m.msg.position, noisy.measured.joint_position[k])
            np.testing.assert_array_equal(m.msg.effort, noisy.measured.joint_torque[k])
        elif m.topic == '/imu':
            assert m.msg.header.frame_id == 'imu_link'
            assert m.msg.orientation_covariance[0] == -1.0
            av = m.msg.angular_velocity
            np.testing.assert_array_equal([av.x, av.y, av.z], noisy.measured.gyro[k])
        elif m.topic.endswith('/wrench'):
            foot = m.topic.split('/')[1].split('_')[0]
            assert m.msg.header.frame_id == f'{foot}_sole_link'
            f = m.msg.wrench.force
            np.testing.assert_array_equal([f.x, f.y, f.z], noisy.measured.wrench[foot][k, :3])
        elif m.topic == '/ground_truth/odom':
            assert (m.msg.header.frame_id, m.msg.child_frame_id) == ('world', 'base_link')
            p = m.msg.pose.pose.position
            np.testing.assert_allclose([p.x, p.y, p.z], noisy.log.q[k, :3], atol=1e-6)
    assert counts['/joint_states'] == counts['/imu'] == counts['/ground_truth/odom'] == n
    assert counts[TRUE_IMU_BIAS_TOPIC] == (n + 9) // 10
    assert counts[TRUE_CONTACT_TOPIC.format(foot='left')] >= (n + 9) // 10


def test_round_trip_mcap_ros2(noisy_bag, noisy):
    files = list(noisy_bag.glob('*.mcap'))
    assert len(files) == 1
    seen = {}
    with files[0].open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message, ros_msg in reader.iter_decoded_messages():
            seen[channel.topic] = schema.name
            k = (message.log_time - 100 * 10 ** 9) // 10 ** 6
            if channel.topic == '/imu':
                la = ros_msg.linear_acceleration
                np.testing.assert_array_equal([la.x, la.y, la.z], noisy.measured.accel[k])
            elif channel.topic == TRUE_IMU_BIAS_TOPIC:
                av = ros_msg.angular_velocity
                np.testing.assert_array_equal([av.x, av.y, av.z], noisy.measured.gyro_bias[k])
            elif channel.topic == '/ground_truth/odom':
                assert ros_msg.child_frame_id == 'base_link'
    assert seen == CONTRACT


def test_regeneration_is_bit_for_bit(tmp_path, talos, talos_config, noisy_bag):
    again = run_scenario(talos, 'stand', ScenarioOptions(duration=0.5, rest_end=0.0),
                         noise=SensorNoise(), seed=3)
    path = tmp_path / 'stand'
    record(again, path, talos, talos_config, SensorNoise())
    first = next(noisy_bag.glob('*.mcap')).read_bytes()
    assert next(path.glob('*.mcap')).read_bytes() == first
    assert (path / 'metadata.yaml').read_text() == (noisy_bag / 'metadata.yaml').read_text()


def test_truth_rate_must_divide_tick_rate(tmp_path, talos, talos_config, noisy):
    with pytest.raises(ConfigError, match='truth rate'):
        record(noisy, tmp_path / 'x', talos, talos_config, SensorNoise(), truth_rate=300.0)
