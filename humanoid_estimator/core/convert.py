"""Message to measurement conversion, shared by the node and the bag-replay harness.

The functions read message fields by name only (``msg.header.stamp.sec``, ``msg.name``...), so
they accept rclpy messages and rosbags' deserialised messages alike and import neither.
"""

from __future__ import annotations

import math
from math import isfinite
from typing import Any, NamedTuple

import numpy as np

from humanoid_estimator.core.errors import (
    JointNameError,
    MeasurementError,
    ModelError,
    NonFiniteError,
)
from humanoid_estimator.core.measurements import BaseState, ImuSample, JointSample, WrenchSample
from humanoid_estimator.core.robot import RobotModel


def stamp_to_sec(stamp: Any) -> float:
    """Return a builtin_interfaces/Time as float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def sec_to_stamp(t: float) -> tuple[int, int]:
    """Return (sec, nanosec) of a float time in seconds."""
    ns = int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def imu_sample(msg: Any, saturation_gyro: float = np.inf,
               saturation_accel: float = np.inf) -> ImuSample:
    """Convert a sensor_msgs/Imu into an ImuSample.

    Raises:
        NonFiniteError: NaN or Inf in the stamp, angular velocity or acceleration.
        MeasurementError: A value at or beyond the sensor's range (saturated).

    """
    w, a = msg.angular_velocity, msg.linear_acceleration
    wx, wy, wz, ax, ay, az = w.x, w.y, w.z, a.x, a.y, a.z
    # Six scalar checks on the fields cost less than one numpy reduction over them.
    if not (isfinite(wx) and isfinite(wy) and isfinite(wz) and isfinite(ax) and isfinite(ay)
            and isfinite(az)):
        raise NonFiniteError('Imu holds NaN or Inf')
    if (max(abs(wx), abs(wy), abs(wz)) >= saturation_gyro
            or max(abs(ax), abs(ay), abs(az)) >= saturation_accel):
        raise MeasurementError('Imu saturated')
    v = np.array((wx, wy, wz, ax, ay, az), dtype=float)
    return ImuSample(stamp_to_sec(msg.header.stamp), v[:3], v[3:])


class JointStateConverter:
    """Map sensor_msgs/JointState into the model's joint order, matching names.

    Joints the model does not have are ignored (``ignored`` lists them); a message lacking a
    model joint is rejected. The name-to-index mapping is cached per distinct name list.

    Args:
        robot: The robot model.

    """

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.ignored: set[str] = set()
        self._cache: dict[tuple[str, ...], np.ndarray] = {}
        self._names: tuple[str, ...] | None = None     # the last name list, and its indices
        self._index = np.empty(0, dtype=int)

    def indices(self, names: tuple[str, ...]) -> np.ndarray:
        """Return the message index of every model joint, for this list of names.

        Args:
            names: JointState names, in message order.

        Returns:
            (nj,) indices into the message arrays, in the model's joint order.

        Raises:
            JointNameError: Duplicate names, or a model joint missing.

        """
        index = self._cache.get(names)
        if index is not None:
            return index
        where = {name: i for i, name in enumerate(names)}
        if len(where) != len(names):
            raise JointNameError('JointState names are not unique')
        missing = [j for j in self.robot.joint_names if j not in where]
        if missing:
            shown = ', '.join(missing[:5]) + (' ...' if len(missing) > 5 else '')
            raise JointNameError(f'JointState lacks {len(missing)} model joint(s): {shown}')
        self.ignored |= set(names) - set(self.robot.joint_names)
        index = np.array([where[j] for j in self.robot.joint_names], dtype=int)
        self._cache[names] = index
        return index

    def __call__(self, msg: Any) -> JointSample:
        """Convert one JointState.

        Raises:
            JointNameError: Missing model joint, duplicate names, or array lengths that do not
                match the names (effort may be empty: no torques).
            NonFiniteError: NaN or Inf in the stamp, positions, velocities or efforts.

        """
        names = msg.name
        if names is not self._names:        # the fast decoder hands out one tuple per list
            names = tuple(names)
        n = len(names)
        pos = np.asarray(msg.position, dtype=float)
        vel = np.asarray(msg.velocity, dtype=float)
        eff = np.asarray(msg.effort, dtype=float)
        if pos.size != n or vel.size != n or eff.size not in (0, n):
            raise JointNameError(
                f'JointState arrays do not match its {n} names (position {pos.size}, '
                f'velocity {vel.size}, effort {eff.size})')
        if names is self._names:
            index = self._index
        else:
            index = self.indices(names)
            self._names, self._index = names, index
        # q, v (and tau) are rows of one fresh array: one finiteness check covers them all.
        out = np.empty((3 if eff.size else 2, index.size))
        out[0] = pos[index]
        out[1] = vel[index]
        if eff.size:
            out[2] = eff[index]
        if not np.isfinite(out).all():
            raise NonFiniteError('JointState holds NaN or Inf')
        return JointSample(stamp_to_sec(msg.header.stamp), out[0], out[1],
                           out[2] if eff.size else None)


class WrenchConverter:
    """Express a geometry_msgs/WrenchStamped in the sole frame of its foot.

    Args:
        robot: The robot model (frames).
        foot: 'left' or 'right'.
        max_force: Largest plausible force norm [N]; beyond it the sample is rejected.

    """

    def __init__(self, robot: RobotModel, foot: str, max_force: float = np.inf):
        self.robot = robot
        self.foot = foot
        self.max_force = max_force
        self.sole_frame = robot.feet[foot].frame

    def __call__(self, msg: Any) -> WrenchSample:
        """Convert one WrenchStamped (frame_id empty means the sole frame).

        Raises:
            NonFiniteError: NaN or Inf.
            MeasurementError: Force beyond max_force, or a frame not on the foot
                (ModelError is re-raised as a MeasurementError).

        """
        f, m = msg.wrench.force, msg.wrench.torque
        fx, fy, fz, mx, my, mz = f.x, f.y, f.z, m.x, m.y, m.z
        if not (isfinite(fx) and isfinite(fy) and isfinite(fz) and isfinite(mx)
                and isfinite(my) and isfinite(mz)):
            raise NonFiniteError('WrenchStamped holds NaN or Inf')
        w = np.array((fx, fy, fz, mx, my, mz), dtype=float)
        force, torque = w[:3], w[3:]
        if math.sqrt(force @ force) > self.max_force:
            raise MeasurementError(f'{self.foot} foot force beyond {self.max_force:g} N')
        frame = msg.header.frame_id or self.sole_frame
        if frame != self.sole_frame:
            try:
                X = self.robot.wrench_to_foot(frame, self.foot)
            except ModelError as err:
                raise MeasurementError(str(err)) from err
            w = X @ w
            force, torque = w[:3], w[3:]
        return WrenchSample(stamp_to_sec(msg.header.stamp), self.foot, force, torque)


class OdometryValues(NamedTuple):
    """The fields of a nav_msgs/Odometry for one estimate, ready to put into a message.

    Attributes:
        sec: Stamp seconds.
        nanosec: Stamp nanoseconds.
        position: Base position in the odom frame [m] (3,).
        quaternion: Orientation (x, y, z, w) (4,).
        pose_covariance: Row-major 6x6 pose covariance (36,).
        linear: Linear velocity in the base (child) frame [m/s] (3,).
        angular: Angular velocity in the base frame [rad/s] (3,).
        twist_covariance: Row-major 6x6 twist covariance (36,).

    """

    sec: int
    nanosec: int
    position: np.ndarray
    quaternion: np.ndarray
    pose_covariance: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    twist_covariance: np.ndarray


ODOMETRY_FIELDS = 85   # position 3, quaternion 4, pose cov. 36, linear 3, angular 3, twist cov. 36


def odometry_fill(state: BaseState, out: np.ndarray) -> None:
    """Write the Odometry fields of an estimate into ``out``, in message order (no stamp).

    Args:
        state: The estimate.
        out: (85,) float64: position [m, odom], quaternion (x, y, z, w), row-major pose
            covariance, linear [m/s] and angular [rad/s] velocity in the base (child) frame
            (REP-105), row-major twist covariance.

    """
    out[0:3] = state.position
    out[3:7] = state.quaternion
    out[7:43] = state.pose_covariance.reshape(36)
    out[43:46] = state.linear_velocity
    out[46:49] = state.angular_velocity
    out[49:85] = state.twist_covariance.reshape(36)


def odometry_values(state: BaseState) -> OdometryValues:
    """Return the Odometry fields of an estimate (REP-105: twist in the child frame)."""
    sec, nanosec = sec_to_stamp(state.t)
    v = np.empty(ODOMETRY_FIELDS)
    odometry_fill(state, v)
    return OdometryValues(sec, nanosec, v[0:3], v[3:7], v[7:43], v[43:46], v[46:49], v[49:85])
