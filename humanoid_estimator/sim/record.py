"""Write a simulation to a rosbag2 MCAP bag in the package's data contract.

Topics (names from the config): joint states, IMU, both foot wrenches (ground on foot, in the
sole frames) and the ground-truth odometry (base pose in ``world``, twist in the base frame),
plus the simulator's truth for scoring: the contact state of each foot (``std_msgs/Bool`` at
100 Hz and at every tick where it changes, so holding the last value gives the exact switching
times) and the IMU biases (``sensor_msgs/Imu``, 100 Hz). Header stamps are simulated time from
``start_time``; every message's log time equals its stamp.

The ground truth is rounded to 2^-20 m (1 us), 2^-24 per quaternion component and 2^-16 m/s or
rad/s (15 um/s), far below any estimator's error, which makes it compress four times better.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from humanoid_estimator.bags import (
    BOOL,
    IMU,
    JOINT_STATE,
    ODOMETRY,
    TRUE_CONTACT_TOPIC,
    TRUE_IMU_BIAS_TOPIC,
    WRENCH,
    BagWriter,
)
from humanoid_estimator.core.config import Config
from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.core.robot import FEET, RobotModel
from humanoid_estimator.sim.controller import SimLog
from humanoid_estimator.sim.sensors import Measured, SensorNoise

WORLD_FRAME = 'world'
START_TIME = 100.0    # [s] stamp of the first sample
BIAS_RATE = 100.0     # [Hz] of the true IMU bias topic
CONTACT_RATE = 100.0  # [Hz] of the true contact topics (plus every change)
TRUTH_RESOLUTION = {'position': 2.0 ** -20, 'quaternion': 2.0 ** -24, 'twist': 2.0 ** -16}


def _round(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(x / step) * step


def truth_arrays(robot: RobotModel, log: SimLog, quantise: bool = True
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return the base position [m], quaternion (xyzw), linear and angular velocity (base frame).

    Args:
        robot: Robot model (base frame placement on the root joint).
        log: Simulation log.
        quantise: Round to TRUTH_RESOLUTION.

    Returns:
        Arrays (N, 3), (N, 4), (N, 3), (N, 3) in the world frame (pose) and base frame (twist);
        consecutive quaternions lie in the same hemisphere.

    """
    n = log.n
    pos, quat, lin, ang = (np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3)),
                           np.empty((n, 3)))
    for k in range(n):
        oMb = robot.base_placement(log.q[k])
        twist = robot.jMb.actInv(pin.Motion(log.v[k, :6]))
        pos[k] = oMb.translation
        quat[k] = pin.Quaternion(oMb.rotation).coeffs()
        if k and quat[k] @ quat[k - 1] < 0.0:
            quat[k] = -quat[k]   # keep the quaternion continuous (same hemisphere)
        lin[k] = twist.linear
        ang[k] = twist.angular
    if quantise:
        pos = _round(pos, TRUTH_RESOLUTION['position'])
        quat = _round(quat, TRUTH_RESOLUTION['quaternion'])
        lin = _round(lin, TRUTH_RESOLUTION['twist'])
        ang = _round(ang, TRUTH_RESOLUTION['twist'])
    return pos, quat, lin, ang


def write_bag(path: str | Path, robot: RobotModel, config: Config, log: SimLog,
              measured: Measured, noise: SensorNoise, start_time: float = START_TIME,
              truth_rate: float = 1000.0, quantise_truth: bool = True) -> int:
    """Write the bag; return the number of messages written.

    Args:
        path: Output rosbag2 directory (must not exist).
        robot: Robot model (joint names, frames).
        config: Config (topic names).
        log: Simulation log (ground truth).
        measured: Sensor readings.
        noise: The sensor model (its white-noise figures fill the covariances).
        start_time: Stamp of the first tick [s].
        truth_rate: Rate of the ground-truth odometry [Hz]; a divisor of the tick rate.
        quantise_truth: Round the ground truth to TRUTH_RESOLUTION.

    Raises:
        BagError: The output exists or cannot be written.
        ConfigError: truth_rate does not divide the tick rate.

    """
    tick_ns = int(round(log.dt * 1e9))
    rate = 1.0 / log.dt
    truth_every = int(round(rate / truth_rate)) if truth_rate > 0 else 0
    if truth_every < 1 or abs(truth_every * truth_rate - rate) > 1e-6 * rate:
        raise ConfigError(f'truth rate {truth_rate} Hz must divide the tick rate {rate:g} Hz')
    bias_every = max(int(round(rate / BIAS_RATE)), 1)
    contact_every = max(int(round(rate / CONTACT_RATE)), 1)
    pos, quat_xyzw, lin, ang = truth_arrays(robot, log, quantise_truth)
    start_ns = int(round(start_time * 1e9))
    topics = {
        'joints': config['joint_states.topic'], 'imu': config['imu.topic'],
        'odom': config['ground_truth.topic'],
        'left': config['feet.left.wrench_topic'], 'right': config['feet.right.wrench_topic'],
    }
    count = 0
    with BagWriter(path) as bag:
        t = bag.msg('builtin_interfaces/msg/Time')
        header = bag.msg('std_msgs/msg/Header')
        vec = bag.msg('geometry_msgs/msg/Vector3')
        quat = bag.msg('geometry_msgs/msg/Quaternion')
        point = bag.msg('geometry_msgs/msg/Point')
        joint_state = bag.msg(JOINT_STATE)
        imu = bag.msg(IMU)
        wrench_stamped = bag.msg(WRENCH)
        wrench = bag.msg('geometry_msgs/msg/Wrench')
        odometry = bag.msg(ODOMETRY)
        pose_cov = bag.msg('geometry_msgs/msg/PoseWithCovariance')
        pose = bag.msg('geometry_msgs/msg/Pose')
        twist_cov = bag.msg('geometry_msgs/msg/TwistWithCovariance')
        twist = bag.msg('geometry_msgs/msg/Twist')
        boolean = bag.msg(BOOL)

        def v3(x: np.ndarray) -> object:
            return vec(x=float(x[0]), y=float(x[1]), z=float(x[2]))

        gyro_var = (noise.gyro_noise ** 2) * rate
        accel_var = (noise.accel_noise ** 2) * rate
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        gyro_cov = np.diag([gyro_var] * 3).ravel()
        accel_cov = np.diag([accel_var] * 3).ravel()
        zero9 = np.zeros(9)
        zero36 = np.zeros(36)
        identity = quat(x=0.0, y=0.0, z=0.0, w=1.0)
        names = list(robot.joint_names)
        for k in range(log.n):
            stamp_ns = start_ns + k * tick_ns
            stamp = t(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)

            def hdr(frame: str, stamp: object = stamp) -> object:
                return header(stamp=stamp, frame_id=frame)

            bag.write(topics['joints'], JOINT_STATE, joint_state(
                header=hdr(''), name=names,
                position=measured.joint_position[k], velocity=measured.joint_velocity[k],
                effort=measured.joint_torque[k]), stamp_ns)
            bag.write(topics['imu'], IMU, imu(
                header=hdr(robot.imu_frame), orientation=identity,
                orientation_covariance=no_orientation, angular_velocity=v3(measured.gyro[k]),
                angular_velocity_covariance=gyro_cov,
                linear_acceleration=v3(measured.accel[k]),
                linear_acceleration_covariance=accel_cov), stamp_ns)
            for foot in FEET:
                w = measured.wrench[foot][k]
                bag.write(topics[foot], WRENCH, wrench_stamped(
                    header=hdr(robot.feet[foot].frame),
                    wrench=wrench(force=v3(w[:3]), torque=v3(w[3:]))), stamp_ns)
                state = log.contact[foot]
                if k % contact_every == 0 or state[k] != state[k - 1]:
                    bag.write(TRUE_CONTACT_TOPIC.format(foot=foot), BOOL,
                              boolean(data=bool(state[k])), stamp_ns)
                    count += 1
            count += 4
            if k % truth_every == 0:
                p, o = pos[k], quat_xyzw[k]
                bag.write(topics['odom'], ODOMETRY, odometry(
                    header=hdr(WORLD_FRAME), child_frame_id=robot.base_frame,
                    pose=pose_cov(pose=pose(
                        position=point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                        orientation=quat(x=float(o[0]), y=float(o[1]), z=float(o[2]),
                                         w=float(o[3]))), covariance=zero36),
                    twist=twist_cov(twist=twist(linear=v3(lin[k]), angular=v3(ang[k])),
                                    covariance=zero36)), stamp_ns)
                count += 1
            if k % bias_every == 0:
                bag.write(TRUE_IMU_BIAS_TOPIC, IMU, imu(
                    header=hdr(robot.imu_frame), orientation=identity,
                    orientation_covariance=no_orientation,
                    angular_velocity=v3(measured.gyro_bias[k]),
                    angular_velocity_covariance=zero9,
                    linear_acceleration=v3(measured.accel_bias[k]),
                    linear_acceleration_covariance=zero9), stamp_ns)
                count += 1
    return count
