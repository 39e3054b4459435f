"""Small synthetic fixture bags for the replay tests: Talos standing still, seeded sensor noise.

The standing pose is the model's neutral configuration with the base placed so that both soles
lie on the floor (z = 0). The IMU measures gravity only (specific force R_wi^T (0, 0, g)), the
feet carry half the weight each, the joint torques hold the joints still under those wrenches
(gravity minus the wrenches' share, with 0.5 N m of noise), and the ground truth is the resting
base. The base's own balance is left as it comes: half the weight on each sole holds it only
as far as the centre of mass lies midway between them (the dynamics EKF's base wrench bias
takes the rest). Hooks let a test
drop topics, rename joints, inject NaN, delay or duplicate stamps, or silence a stream.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from humanoid_estimator import bags
from humanoid_estimator.core.robot import RobotModel

IMU_TOPIC = '/imu'
JOINT_TOPIC = '/joint_states'
WRENCH_TOPICS = {'left': '/left_foot/wrench', 'right': '/right_foot/wrench'}
GT_TOPIC = '/ground_truth/odom'
T0 = 100.0   # first stamp [s] (stamps need not start at zero)


def standing_pose(robot: RobotModel) -> tuple[np.ndarray, pin.SE3, pin.SE3]:
    """Return (q, oMb world-from-base, oMi world-from-IMU) of Talos standing on z = 0."""
    model, data = robot.model, robot.create_data()
    q = pin.neutral(model)
    pin.framesForwardKinematics(model, data, q)
    z = min(data.oMf[robot.feet[f].frame_id].translation[2] for f in ('left', 'right'))
    q[2] -= z
    pin.framesForwardKinematics(model, data, q)
    return q, data.oMf[robot.base_frame_id].copy(), data.oMf[robot.imu_frame_id].copy()


class _Out:
    """Minimal writer over rosbags' Writer, for MCAP or sqlite3 storage."""

    def __init__(self, path: Path, storage: str):
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self.w = Writer(path, version=9, storage_plugin=plugin)
        self.store = bags.typestore()
        self.conns: dict[str, Any] = {}

    def __enter__(self) -> _Out:
        self.w.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.w.close()

    def connect(self, topic: str, msgtype: str) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.store)

    def write(self, topic: str, msgtype: str, msg: Any, log_ns: int) -> None:
        self.connect(topic, msgtype)
        self.w.write(self.conns[topic], log_ns, self.store.serialize_cdr(msg, msgtype))


Hook = Callable[[str, int, Any], Any]


def write_standing_bag(path: Path, robot: RobotModel, *, duration: float = 1.5,
                       rate: float = 500.0, storage: str = 'mcap', seed: int = 7,
                       omit: tuple[str, ...] = (), hook: Hook | None = None,
                       joint_names: list[str] | None = None,
                       silence: dict[str, tuple[float, float]] | None = None,
                       connect_only: bool = False, hook_truth: bool = False) -> Path:
    """Write a standing-still bag and return its path.

    Args:
        path: Output bag directory (must not exist).
        robot: The Talos model.
        duration: Length [s].
        rate: Rate of every sensor stream and the ground truth [Hz].
        storage: 'mcap' or 'sqlite3'.
        seed: Seed of the sensor noise.
        omit: Topics not written at all.
        hook: Called as hook(topic, index, msg) for each sensor message; returns the message
            to write (possibly modified), None to drop it, or a list of (msg, log_ns) pairs.
        joint_names: Names written in the JointState, in this order (default: the model's);
            values follow the names (unknown names get 0).
        silence: Stream topic -> (start, end) times after T0 [s] with no messages.
        connect_only: Create the topics but write no message (an empty bag).
        hook_truth: Pass the ground-truth messages through ``hook`` too.

    """
    rng = np.random.default_rng(seed)
    store = bags.typestore()
    T = store.types
    Header, Time = T['std_msgs/msg/Header'], T['builtin_interfaces/msg/Time']
    V3, Quat, Point = (T['geometry_msgs/msg/Vector3'], T['geometry_msgs/msg/Quaternion'],
                       T['geometry_msgs/msg/Point'])
    q, oMb, oMi = standing_pose(robot)
    g = robot.gravity
    f_imu = oMi.rotation.T @ np.array([0.0, 0.0, g])
    weight = robot.mass * g
    # Joint torques of static equilibrium under half the weight on each sole (sole frames are
    # level): tau = g(q)_joints - sum J_sole^T w; noise from its own generator, so that the
    # other streams' noise does not change with it.
    model, data = robot.model, robot.create_data()
    tau = pin.computeGeneralizedGravity(model, data, q).copy()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    for foot in ('left', 'right'):
        J = pin.getFrameJacobian(model, data, robot.feet[foot].frame_id, pin.LOCAL)
        tau -= J.T @ np.array([0.0, 0.0, weight / 2, 0.0, 0.0, 0.0])
    tau_joint = {n: tau[6 + i] for i, n in enumerate(robot.joint_names)}
    rng_tau = np.random.default_rng(seed + 1000)
    names = list(joint_names) if joint_names is not None else list(robot.joint_names)
    joint_q = {n: q[7 + i] for i, n in enumerate(robot.joint_names)}
    qb = pin.Quaternion(oMb.rotation).coeffs()
    silence = silence or {}
    n = int(round(duration * rate))
    with _Out(path, storage) as out:
        for topic, msgtype in ((IMU_TOPIC, bags.IMU), (JOINT_TOPIC, bags.JOINT_STATE),
                               (WRENCH_TOPICS['left'], bags.WRENCH),
                               (WRENCH_TOPICS['right'], bags.WRENCH),
                               (GT_TOPIC, bags.ODOMETRY)):
            if topic not in omit:
                out.connect(topic, msgtype)
        if connect_only:
            return path
        for k in range(n):
            t = T0 + k / rate
            ns = int(round(t * 1e9))
            sec, nsec = divmod(ns, 1_000_000_000)

            def header(frame: str, sec: int = sec, nsec: int = nsec) -> Any:
                return Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)

            gyro = rng.normal(0.0, 1e-3, 3)
            acc = f_imu + rng.normal(0.0, 1e-2, 3)
            msgs = [
                (IMU_TOPIC, bags.IMU, T[bags.IMU](
                    header=header(robot.imu_frame),
                    orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.array([-1.0] + [0.0] * 8),
                    angular_velocity=V3(x=gyro[0], y=gyro[1], z=gyro[2]),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=V3(x=acc[0], y=acc[1], z=acc[2]),
                    linear_acceleration_covariance=np.zeros(9))),
                (JOINT_TOPIC, bags.JOINT_STATE, T[bags.JOINT_STATE](
                    header=header(''), name=list(names),
                    position=np.array([joint_q.get(nm, 0.0) for nm in names])
                    + rng.normal(0.0, 5e-5, len(names)),
                    velocity=rng.normal(0.0, 5e-3, len(names)),
                    effort=np.array([tau_joint.get(nm, 0.0) for nm in names])
                    + rng_tau.normal(0.0, 0.5, len(names)))),
            ]
            for foot in ('left', 'right'):
                f = np.array([0.0, 0.0, weight / 2]) + rng.normal(0.0, 2.0, 3)
                msgs.append((WRENCH_TOPICS[foot], bags.WRENCH, T[bags.WRENCH](
                    header=header(robot.feet[foot].frame),
                    wrench=T['geometry_msgs/msg/Wrench'](
                        force=V3(x=f[0], y=f[1], z=f[2]), torque=V3(x=0.0, y=0.0, z=0.0)))))
            for topic, msgtype, msg in msgs:
                if topic in omit:
                    continue
                window = silence.get(topic)
                if window is not None and window[0] <= t - T0 < window[1]:
                    continue
                result = hook(topic, k, msg) if hook is not None else msg
                if result is None:
                    continue
                pairs = result if isinstance(result, list) else [(result, ns)]
                for m, log_ns in pairs:
                    out.write(topic, msgtype, m, log_ns)
            if GT_TOPIC not in omit:
                p = oMb.translation
                gt = T[bags.ODOMETRY](
                    header=header('world'), child_frame_id=robot.base_frame,
                    pose=T['geometry_msgs/msg/PoseWithCovariance'](
                        pose=T['geometry_msgs/msg/Pose'](
                            position=Point(x=p[0], y=p[1], z=p[2]),
                            orientation=Quat(x=qb[0], y=qb[1], z=qb[2], w=qb[3])),
                        covariance=np.zeros(36)),
                    twist=T['geometry_msgs/msg/TwistWithCovariance'](
                        twist=T['geometry_msgs/msg/Twist'](
                            linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)),
                        covariance=np.zeros(36)))
                if hook_truth and hook is not None:
                    gt = hook(GT_TOPIC, k, gt)
                out.write(GT_TOPIC, bags.ODOMETRY, gt, ns)
            if k == 0:
                for foot in ('left', 'right'):
                    out.write(bags.TRUE_CONTACT_TOPIC.format(foot=foot), bags.BOOL,
                              T[bags.BOOL](data=True), ns)
    return path


def with_stamp(msg: Any, t: float) -> Any:
    """Set a message's header stamp to ``t`` [s] (in place) and return it."""
    ns = int(round(t * 1e9))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg
