"""Message -> measurement conversion, with property-based fuzzing (rosbags message classes)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from humanoid_estimator.bags import typestore
from humanoid_estimator.core.convert import (
    JointStateConverter,
    WrenchConverter,
    imu_sample,
    odometry_values,
    sec_to_stamp,
    stamp_to_sec,
)
from humanoid_estimator.core.errors import JointNameError, MeasurementError, NonFiniteError
from humanoid_estimator.core.measurements import BaseState

T = typestore().types
Time, Header = T['builtin_interfaces/msg/Time'], T['std_msgs/msg/Header']
Vector3, Quaternion = T['geometry_msgs/msg/Vector3'], T['geometry_msgs/msg/Quaternion']
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
finite = st.floats(-1e3, 1e3)


def header(t=1.5, frame=''):
    sec, nsec = sec_to_stamp(t)
    return Header(Time(sec, nsec), frame)


def imu_msg(gyro, accel, t=1.5):
    cov = np.zeros(9)
    return T['sensor_msgs/msg/Imu'](header(t, 'imu_link'), Quaternion(0.0, 0.0, 0.0, 1.0), cov,
                                    Vector3(*gyro), cov, Vector3(*accel), cov)


def joint_msg(names, pos, vel, eff, t=1.5):
    return T['sensor_msgs/msg/JointState'](header(t), list(names), np.asarray(pos, float),
                                           np.asarray(vel, float), np.asarray(eff, float))


def wrench_msg(force, torque, frame='left_sole_link', t=1.5):
    W = T['geometry_msgs/msg/Wrench']
    return T['geometry_msgs/msg/WrenchStamped'](header(t, frame),
                                                W(Vector3(*force), Vector3(*torque)))


def test_stamps_round_trip():
    for t in (0.0, 1.5, 123456.000001, 1602266022.845576960):
        assert stamp_to_sec(Time(*sec_to_stamp(t))) == pytest.approx(t, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.lists(floats, min_size=6, max_size=6))
def test_imu_conversion_finite_or_rejected(values):
    msg = imu_msg(values[:3], values[3:])
    if all(np.isfinite(values)):
        sample = imu_sample(msg)
        np.testing.assert_array_equal(sample.gyro, values[:3])
        assert np.all(np.isfinite(sample.accel))
    else:
        with pytest.raises(NonFiniteError):
            imu_sample(msg)


def test_imu_saturation_rejected():
    with pytest.raises(MeasurementError, match='saturated'):
        imu_sample(imu_msg([0, 0, 40.0], [0, 0, 9.8]), saturation_gyro=34.9)


def test_joint_state_by_name_any_order_extra_ignored(talos):
    conv = JointStateConverter(talos)
    names = list(reversed(talos.joint_names)) + ['finger_joint']
    pos = np.arange(len(names), dtype=float)
    sample = conv(joint_msg(names, pos, -pos, 2 * pos))
    # model joint i is at message index nj-1-i
    np.testing.assert_array_equal(sample.q, pos[talos.nj - 1::-1])
    np.testing.assert_array_equal(sample.tau, 2 * pos[talos.nj - 1::-1])
    assert conv.ignored == {'finger_joint'}
    no_effort = conv(joint_msg(names, pos, pos, []))
    assert no_effort.tau is None


def test_joint_state_errors(talos):
    conv = JointStateConverter(talos)
    names = list(talos.joint_names)
    n = len(names)
    with pytest.raises(JointNameError, match='lacks 1 model joint.*head_2_joint'):
        conv(joint_msg(names[:-1], np.zeros(n - 1), np.zeros(n - 1), []))
    with pytest.raises(JointNameError, match='do not match'):
        conv(joint_msg(names, np.zeros(n), np.zeros(n - 1), []))
    with pytest.raises(JointNameError, match='not unique'):
        conv(joint_msg(names + names[:1], np.zeros(n + 1), np.zeros(n + 1), []))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 31), st.sampled_from(['position', 'velocity', 'effort']),
       st.sampled_from([np.nan, np.inf, -np.inf]))
def test_joint_state_non_finite_rejected(talos, index, field, bad):
    conv = JointStateConverter(talos)
    n = talos.nj
    arrays = {'position': np.zeros(n), 'velocity': np.zeros(n), 'effort': np.zeros(n)}
    arrays[field][index] = bad
    with pytest.raises(NonFiniteError):
        conv(joint_msg(talos.joint_names, arrays['position'], arrays['velocity'],
                       arrays['effort']))


@settings(max_examples=100, deadline=None)
@given(st.lists(finite, min_size=6, max_size=6))
def test_wrench_from_ankle_frame_matches_sole(talos, values):
    conv = WrenchConverter(talos, 'left')
    at_sole = conv(wrench_msg(values[:3], values[3:]))
    np.testing.assert_array_equal(at_sole.force, values[:3])
    at_ankle = conv(wrench_msg(values[:3], values[3:], frame='leg_left_6_link'))
    # same force; torque about the sole = torque about the ankle + r x f, r = ankle - sole
    r = np.array([0.0, 0.0, 0.107])
    np.testing.assert_allclose(at_ankle.torque, np.array(values[3:]) + np.cross(r, values[:3]),
                               atol=1e-9)


def test_wrench_rejections(talos):
    conv = WrenchConverter(talos, 'left', max_force=1e4)
    with pytest.raises(MeasurementError, match='beyond'):
        conv(wrench_msg([0, 0, 1e6], [0, 0, 0]))
    with pytest.raises(NonFiniteError):
        conv(wrench_msg([0, np.nan, 1.0], [0, 0, 0]))
    with pytest.raises(MeasurementError, match='not on the left foot'):
        conv(wrench_msg([0, 0, 1.0], [0, 0, 0], frame='right_sole_link'))


def test_odometry_values():
    state = BaseState(2.25, np.ones(3), np.array([0, 0, 0, 1.0]), np.zeros(3), np.ones(3),
                      np.diag(np.arange(6.0)), np.eye(6))
    values = odometry_values(state)
    assert (values.sec, values.nanosec) == (2, 250_000_000)
    assert values.pose_covariance.shape == (36,) and values.pose_covariance[7] == 1.0
