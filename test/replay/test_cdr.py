"""The fast CDR decoders and the Odometry encoder agree with rosbags."""

import numpy as np
import pytest

from humanoid_estimator import bags
from humanoid_estimator.replay import cdr

STORE = bags.typestore()
T = STORE.types
FRAMES = ['', 'a', 'ab', 'abc', 'imu_link', 'left_sole_link', 'x' * 13]


def _header(frame, sec=1234, nanosec=567_000_001):
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=sec, nanosec=nanosec), frame_id=frame)


def _v3(v):
    return T['geometry_msgs/msg/Vector3'](x=v[0], y=v[1], z=v[2])


@pytest.mark.parametrize('frame', FRAMES)
def test_imu(frame):
    rng = np.random.default_rng(len(frame))
    g, a = rng.normal(size=3), rng.normal(size=3)
    msg = T[bags.IMU](header=_header(frame), orientation=T['geometry_msgs/msg/Quaternion'](
        x=0.1, y=0.2, z=0.3, w=0.9), orientation_covariance=rng.normal(size=9),
        angular_velocity=_v3(g), angular_velocity_covariance=rng.normal(size=9),
        linear_acceleration=_v3(a), linear_acceleration_covariance=rng.normal(size=9))
    out = cdr.decode_imu(STORE.serialize_cdr(msg, bags.IMU))
    assert out.header.frame_id == frame
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (1234, 567_000_001)
    got = [out.angular_velocity.x, out.angular_velocity.y, out.angular_velocity.z,
           out.linear_acceleration.x, out.linear_acceleration.y, out.linear_acceleration.z]
    assert got == list(g) + list(a)


@pytest.mark.parametrize('frame', FRAMES)
def test_wrench(frame):
    f, tq = np.array([1.5, -2.0, 400.0]), np.array([0.1, 0.2, -0.3])
    msg = T[bags.WRENCH](header=_header(frame), wrench=T['geometry_msgs/msg/Wrench'](
        force=_v3(f), torque=_v3(tq)))
    out = cdr.decode_wrench(STORE.serialize_cdr(msg, bags.WRENCH))
    assert out.header.frame_id == frame
    assert [out.wrench.force.x, out.wrench.force.y, out.wrench.force.z] == list(f)
    assert [out.wrench.torque.x, out.wrench.torque.y, out.wrench.torque.z] == list(tq)


@pytest.mark.parametrize('frame', FRAMES[:4])
def test_joint_state_with_cached_names(frame):
    rng = np.random.default_rng(3)
    dec = cdr.JointStateDecoder()
    names = [f'j{i}' * (i % 4 + 1) for i in range(7)]
    for k in range(3):
        n = names if k < 2 else names[:-1] + ['other']
        effort = rng.normal(size=len(n)) if k != 1 else np.zeros(0)
        msg = T[bags.JOINT_STATE](header=_header(frame, sec=k), name=n,
                                  position=rng.normal(size=len(n)),
                                  velocity=rng.normal(size=len(n)), effort=effort)
        out = dec(STORE.serialize_cdr(msg, bags.JOINT_STATE))
        assert out.name == tuple(n) and out.header.stamp.sec == k
        assert np.array_equal(out.position, msg.position)
        assert np.array_equal(out.velocity, msg.velocity)
        assert np.array_equal(out.effort, effort)


@pytest.mark.parametrize(('frame', 'child'), [('odom', 'base_link'), ('', 'b'), ('world', '')])
def test_odometry_encoder_and_decoder_round_trip(frame, child):
    rng = np.random.default_rng(9)
    pos, quat = rng.normal(size=3), rng.normal(size=4)
    lin, ang = rng.normal(size=3), rng.normal(size=3)
    pc, tc = rng.normal(size=36), rng.normal(size=36)
    data = cdr.OdometryEncoder(frame, child)(12, 345, pos, quat, pc, lin, ang, tc)
    msg = STORE.deserialize_cdr(data, bags.ODOMETRY)
    assert msg.header.frame_id == frame and msg.child_frame_id == child
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    p = msg.pose.pose
    assert [p.position.x, p.position.y, p.position.z] == list(pos)
    assert [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] == list(quat)
    assert np.array_equal(msg.pose.covariance, pc)
    assert np.array_equal(msg.twist.covariance, tc)
    assert [msg.twist.twist.angular.x, msg.twist.twist.angular.z] == [ang[0], ang[2]]
    # Same bytes as rosbags' serialiser.
    assert STORE.serialize_cdr(msg, bags.ODOMETRY) == data
    t, values = cdr.decode_odometry(data)
    assert t == pytest.approx(12 + 345e-9)
    assert np.array_equal(values, np.concatenate((pos, quat, pc, lin, ang, tc)))


def test_bool():
    for value in (True, False):
        data = STORE.serialize_cdr(T[bags.BOOL](data=value), bags.BOOL)
        assert cdr.decode_bool(data) is value
        assert STORE.deserialize_cdr(cdr.encode_bool(value), bags.BOOL).data is value


def test_unexpected_payloads_raise_cdr_error():
    msg = T[bags.WRENCH](header=_header('sole'), wrench=T['geometry_msgs/msg/Wrench'](
        force=_v3([1.0, 2.0, 3.0]), torque=_v3([0.0, 0.0, 0.0])))
    data = STORE.serialize_cdr(msg, bags.WRENCH)
    with pytest.raises(cdr.CdrError):
        cdr.decode_wrench(data[:30])
    with pytest.raises(cdr.CdrError):
        cdr.decode_wrench(b'\x00\x00' + data[2:])      # big-endian encapsulation
    with pytest.raises(cdr.CdrError):
        cdr.JointStateDecoder()(data[:20])


def test_rosbags_fallback_gives_the_fast_decoders_output(tmp_path):
    from humanoid_estimator.replay.run import _CONTACT, _IMU, _TRUTH, _slow_decode

    rng = np.random.default_rng(4)
    odom = STORE.serialize_cdr(T[bags.ODOMETRY](
        header=_header('world'), child_frame_id='base_link',
        pose=T['geometry_msgs/msg/PoseWithCovariance'](
            pose=T['geometry_msgs/msg/Pose'](
                position=T['geometry_msgs/msg/Point'](x=1.0, y=2.0, z=3.0),
                orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.6, w=0.8)),
            covariance=rng.normal(size=36)),
        twist=T['geometry_msgs/msg/TwistWithCovariance'](
            twist=T['geometry_msgs/msg/Twist'](linear=_v3([0.1, 0.2, 0.3]),
                                               angular=_v3([0.4, 0.5, 0.6])),
            covariance=rng.normal(size=36))), bags.ODOMETRY)
    t, values = _slow_decode(tmp_path, '/gt', bags.ODOMETRY, _TRUTH, odom)
    t_fast, values_fast = cdr.decode_odometry(odom)
    assert t == t_fast and np.array_equal(values, values_fast)
    flag = STORE.serialize_cdr(T[bags.BOOL](data=True), bags.BOOL)
    assert _slow_decode(tmp_path, '/c', bags.BOOL, _CONTACT, flag) is True
    with pytest.raises(bags.BagError, match='/imu'):
        _slow_decode(tmp_path, '/imu', bags.IMU, _IMU, b'\x00\x01\x00\x00\x01')


def _batch(payloads, pad=3):
    """Concatenate payloads at unaligned offsets, as in a decompressed MCAP chunk."""
    buf, start = b'', []
    for k, p in enumerate(payloads):
        buf += b'\xee' * (pad + k % 5)
        start.append(len(buf))
        buf += p
    return buf, np.frombuffer(buf, np.uint8), np.array(start), np.array([len(p) for p in
                                                                          payloads])


def _imu_msg(frame, g, a, sec=5, nanosec=123):
    return T[bags.IMU](header=_header(frame, sec, nanosec),
                       orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0),
                       orientation_covariance=np.zeros(9), angular_velocity=_v3(g),
                       angular_velocity_covariance=np.zeros(9), linear_acceleration=_v3(a),
                       linear_acceleration_covariance=np.zeros(9))


@pytest.mark.parametrize('frame', FRAMES)
def test_bulk_imu_fields_equal_the_per_message_decoder(frame):
    rng = np.random.default_rng(len(frame) + 20)
    msgs = [_imu_msg(frame, rng.normal(size=3), rng.normal(size=3), sec=k,
                     nanosec=int(rng.integers(0, 10**9))) for k in range(12)]
    msgs[4] = _imu_msg(frame + 'x', [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])   # another frame
    payloads = [STORE.serialize_cdr(m, bags.IMU) for m in msgs]
    buf, arr, start, size = _batch(payloads)
    lay = cdr.imu_layout(payloads[0])
    assert lay is not None and lay.frame == frame.encode()
    ok = cdr.matching(buf, arr, start, size, lay)
    assert ok.tolist() == [k != 4 for k in range(12)]
    idx = np.flatnonzero(ok)
    w = cdr.gather_f8(arr, start[idx] + lay.values, np.r_[13:16, 25:28])
    t = cdr.gather_stamps(arr, start[idx])
    for row, tk, k in zip(w, t, idx, strict=True):
        one = cdr.decode_imu(payloads[k])
        g, a = one.angular_velocity, one.linear_acceleration
        assert row.tolist() == [g.x, g.y, g.z, a.x, a.y, a.z]
        assert tk == one.header.stamp.sec + one.header.stamp.nanosec * 1e-9   # bit-identical


def test_bulk_wrench_and_odometry_fields_equal_the_per_message_decoders():
    rng = np.random.default_rng(21)
    wrenches = [STORE.serialize_cdr(T[bags.WRENCH](
        header=_header('left_sole_link', k, 1000 * k), wrench=T['geometry_msgs/msg/Wrench'](
            force=_v3(rng.normal(size=3)), torque=_v3(rng.normal(size=3)))), bags.WRENCH)
        for k in range(9)]
    buf, arr, start, size = _batch(wrenches)
    lay = cdr.wrench_layout(wrenches[0])
    assert cdr.matching(buf, arr, start, size, lay).all()
    w = cdr.gather_f8(arr, start + lay.values, np.arange(6))
    for row, data in zip(w, wrenches, strict=True):
        m = cdr.decode_wrench(data).wrench
        assert row.tolist() == [m.force.x, m.force.y, m.force.z, m.torque.x, m.torque.y,
                                m.torque.z]
    enc = cdr.OdometryEncoder('world', 'base_link')
    values = rng.normal(size=(7, 85))
    odoms = enc.many(np.arange(7), np.arange(7) * 10, values)
    assert odoms[3] == enc(3, 30, values[3, 0:3], values[3, 3:7], values[3, 7:43],
                           values[3, 43:46], values[3, 46:49], values[3, 49:85])
    buf, arr, start, size = _batch(odoms)
    lay = cdr.odometry_layout(odoms[0])
    assert cdr.matching(buf, arr, start, size, lay).all()
    got = cdr.gather_f8(arr, start + lay.values, np.arange(85))
    assert np.array_equal(got, values)
    assert np.array_equal(cdr.gather_stamps(arr, start), np.arange(7) + np.arange(7) * 1e-8)


@pytest.mark.parametrize('effort', [True, False])
def test_bulk_joint_state_layout_and_name_check(effort):
    rng = np.random.default_rng(22)
    names = [f'joint_{i}' * (i % 3 + 1) for i in range(9)]

    def msg(k, n=names):
        return STORE.serialize_cdr(T[bags.JOINT_STATE](
            header=_header('', k, 7), name=list(n), position=rng.normal(size=len(n)),
            velocity=rng.normal(size=len(n)),
            effort=rng.normal(size=len(n)) if effort else np.zeros(0)), bags.JOINT_STATE)

    renamed = names[:3] + ['joint_X'] + names[4:]       # same length, one name differs
    payloads = [msg(k) for k in range(6)] + [msg(6, renamed), msg(7, names[:-1]), msg(8)]
    buf, arr, start, size = _batch(payloads)
    lay = cdr.joint_state_layout(payloads[0])
    assert lay is not None and lay.names == tuple(names)
    ok = cdr.matching(buf, arr, start, size, lay)
    assert ok.tolist() == [True] * 6 + [False, False, True]
    p0, v0, e0, ne = lay.arrays
    assert ne == (len(names) if effort else 0)
    index = np.arange(len(names))[::-1].copy()
    q = cdr.gather_f8(arr, start + lay.values, p0 + index)
    v = cdr.gather_f8(arr, start + lay.values, v0 + index)
    dec = cdr.JointStateDecoder()
    for k in np.flatnonzero(ok):
        one = dec(payloads[k])
        assert np.array_equal(q[k], one.position[index])
        assert np.array_equal(v[k], one.velocity[index])
        if effort:
            tau = cdr.gather_f8(arr, start[k:k + 1] + lay.values, e0 + index)[0]
            assert np.array_equal(tau, one.effort[index])
    # Arrays that do not match the names have no bulk layout (the per-message path decides).
    bad = STORE.serialize_cdr(T[bags.JOINT_STATE](
        header=_header(''), name=names, position=np.zeros(len(names)),
        velocity=np.zeros(len(names) - 1), effort=np.zeros(0)), bags.JOINT_STATE)
    assert cdr.joint_state_layout(bad) is None
    assert cdr.joint_state_layout(payloads[0][:-3]) is None
