"""Physics of the simulated runs: forces at rest, IMU against Pinocchio kinematics, sensors."""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.bags import read_messages
from humanoid_estimator.core.robot import FEET
from humanoid_estimator.sim.sensors import SensorNoise, measure


def test_normal_forces_sum_to_weight_at_rest(talos, stand_run):
    log = stand_run.log
    rest = slice(200, 1000)   # after the initial settling, within the first second
    weight = talos.mass * talos.gravity
    total = log.normal['left'][rest] + log.normal['right'][rest]
    np.testing.assert_allclose(total, weight, rtol=2e-3)
    # The sole F/T sensors (ground on foot, sole frame z up) carry the same load.
    ft = log.wrench['left'][rest, 2] + log.wrench['right'][rest, 2]
    np.testing.assert_allclose(ft, weight, rtol=2e-3)
    for foot in FEET:
        assert np.all(log.contact[foot][rest])
        assert np.all(log.wrench[foot][rest, 2] > 0.3 * weight)


def test_stand_holds_still(talos, stand_run):
    base = stand_run.log.q[:, :3]
    assert np.max(np.abs(base - stand_run.plan.q[:, :3])) < 5e-4


def _read_sway(path, talos):
    """Return stamps, q, v (Pinocchio) and IMU arrays from a bag."""
    rows = {}
    for m in read_messages(path):
        stamp = m.log_time
        row = rows.setdefault(stamp, {})
        if m.topic == '/ground_truth/odom':
            p, o = m.msg.pose.pose.position, m.msg.pose.pose.orientation
            lin, ang = m.msg.twist.twist.linear, m.msg.twist.twist.angular
            row['base'] = [p.x, p.y, p.z, o.x, o.y, o.z, o.w]
            row['twist'] = [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]
        elif m.topic == '/joint_states':
            assert list(m.msg.name) == list(talos.joint_names)
            row['q'], row['qd'] = m.msg.position, m.msg.velocity
        elif m.topic == '/imu':
            av, la = m.msg.angular_velocity, m.msg.linear_acceleration
            row['gyro'], row['accel'] = [av.x, av.y, av.z], [la.x, la.y, la.z]
    stamps = sorted(rows)
    q = np.array([np.concatenate([rows[s]['base'], rows[s]['q']]) for s in stamps])
    v = np.array([np.concatenate([rows[s]['twist'], rows[s]['qd']]) for s in stamps])
    gyro = np.array([rows[s]['gyro'] for s in stamps])
    accel = np.array([rows[s]['accel'] for s in stamps])
    return np.array(stamps), q, v, gyro, accel


def test_imu_agrees_with_pinocchio_kinematics_of_the_logged_motion(talos, sway_bag):
    """Gyro and accelerometer equal the IMU frame's motion computed from the bag's truth.

    MuJoCo integrates v_{k+1} = v_k + dt qacc_k with the free joint's linear velocity in the
    world frame, so the logged acceleration at tick k is a forward difference; Pinocchio's
    base acceleration is that of the base-frame velocity: a = R' a_world - w x v.
    """
    stamps, q, v, gyro, accel = _read_sway(sway_bag, talos)
    dt = (stamps[1] - stamps[0]) * 1e-9
    assert dt == pytest.approx(1e-3)
    model, data = talos.model, talos.create_data()
    fid = talos.imu_frame_id
    g_world = talos.model.gravity.linear
    moving = 0
    for k in range(0, len(q) - 1, 7):
        r0 = pin.Quaternion(q[k, 6], q[k, 3], q[k, 4], q[k, 5]).toRotationMatrix()
        r1 = pin.Quaternion(q[k + 1, 6], q[k + 1, 3], q[k + 1, 4],
                            q[k + 1, 5]).toRotationMatrix()
        a = (v[k + 1] - v[k]) / dt
        a_world = (r1 @ v[k + 1, :3] - r0 @ v[k, :3]) / dt
        a[:3] = r0.T @ a_world - np.cross(v[k, 3:6], v[k, :3])
        pin.forwardKinematics(model, data, q[k], v[k], a)
        pin.updateFramePlacements(model, data)
        omega = pin.getFrameVelocity(model, data, fid, pin.LOCAL).angular
        acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL).linear
        specific = acc - data.oMf[fid].rotation.T @ g_world
        np.testing.assert_allclose(gyro[k], omega, atol=1e-8)
        np.testing.assert_allclose(accel[k], specific, atol=1e-7)
        moving += np.linalg.norm(omega) > 0.05
    assert moving > 50   # the check covered real motion, not only rest


def test_imu_at_rest_reads_gravity_upside_down(talos, stand_run):
    """At rest the specific force is gravity's reaction in the IMU frame, whose z points down."""
    model, data = talos.model, talos.create_data()
    k = 500
    pin.framesForwardKinematics(model, data, stand_run.log.q[k])
    rot = data.oMf[talos.imu_frame_id].rotation
    assert rot[2, 2] < -0.99
    expected = -rot.T @ model.gravity.linear
    np.testing.assert_allclose(stand_run.log.accel[200:1000].mean(axis=0), expected, atol=2e-3)
    np.testing.assert_allclose(stand_run.log.gyro[200:1000].mean(axis=0), 0.0, atol=1e-3)


def test_sensor_model_statistics_and_seed(stand_run):
    log = stand_run.log
    noise = SensorNoise()
    m1 = measure(log, noise, seed=5)
    m2 = measure(log, noise, seed=5)
    m3 = measure(log, noise, seed=6)
    np.testing.assert_array_equal(m1.gyro, m2.gyro)
    assert not np.array_equal(m1.gyro, m3.gyro)
    rate = 1.0 / log.dt
    white = m1.gyro - log.gyro - m1.gyro_bias
    assert np.std(white) == pytest.approx(noise.gyro_noise * np.sqrt(rate), rel=0.05)
    white = m1.accel - log.accel - m1.accel_bias
    assert np.std(white) == pytest.approx(noise.accel_noise * np.sqrt(rate), rel=0.05)
    # Biases: a constant part plus a slow random walk.
    assert np.all(np.abs(m1.gyro_bias[-1] - m1.gyro_bias[0])
                  < 6 * noise.gyro_bias_walk * np.sqrt(log.n * log.dt))
    # 17-bit encoders: positions are multiples of 2 pi / 2^17.
    counts = m1.joint_position / (2 * np.pi / 2 ** 17)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    err = m1.joint_velocity - log.v[:, 6:]
    assert np.std(err) == pytest.approx(noise.joint_velocity, rel=0.1)
    err = m1.wrench['left'][:, :3] - log.wrench['left'][:, :3]
    assert np.std(err) == pytest.approx(noise.force, rel=0.05)


def test_sensor_model_off_is_exact(stand_run):
    m = measure(stand_run.log, SensorNoise.off(), seed=1)
    np.testing.assert_array_equal(m.gyro, stand_run.log.gyro)
    np.testing.assert_array_equal(m.joint_position, stand_run.log.q[:, 7:])
    np.testing.assert_array_equal(m.joint_torque, stand_run.log.tau)
