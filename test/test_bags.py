import numpy as np
import pytest

from humanoid_estimator.bags import IMU, BagWriter, bag_topics, read_messages
from humanoid_estimator.core.errors import BagError


def write_imu_bag(path, n=50):
    with BagWriter(path) as bag:
        Imu = bag.msg(IMU)
        Header = bag.msg('std_msgs/msg/Header')
        Time = bag.msg('builtin_interfaces/msg/Time')
        Vector3 = bag.msg('geometry_msgs/msg/Vector3')
        Quaternion = bag.msg('geometry_msgs/msg/Quaternion')
        cov = np.zeros(9)
        for k in range(n):
            ns = 5_000_000_000 + k * 1_000_000
            msg = Imu(Header(Time(ns // 10**9, ns % 10**9), 'imu_link'),
                      Quaternion(0.0, 0.0, 0.0, 1.0), np.r_[-1.0, cov[1:]],
                      Vector3(0.0, 0.0, 0.01 * k), cov, Vector3(0.0, 0.0, 9.81), cov)
            bag.write('/imu', IMU, msg, ns)


def test_round_trip(tmp_path):
    write_imu_bag(tmp_path / 'bag')
    assert bag_topics(tmp_path / 'bag') == {'/imu': IMU}
    msgs = list(read_messages(tmp_path / 'bag'))
    assert len(msgs) == 50
    assert msgs[7].msg.angular_velocity.z == pytest.approx(0.07)
    assert msgs[7].msg.header.stamp.nanosec == 7_000_000
    assert list(read_messages(tmp_path / 'bag', ['/not_in_the_bag'])) == []


def test_missing_and_corrupt_bags(tmp_path):
    with pytest.raises(BagError, match='bag not found'):
        list(read_messages(tmp_path / 'nothing'))
    write_imu_bag(tmp_path / 'bag', n=3000)
    mcap = next((tmp_path / 'bag').glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError) as err:
        list(read_messages(tmp_path / 'bag'))
    assert str(tmp_path / 'bag') in str(err.value)
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'bag')
