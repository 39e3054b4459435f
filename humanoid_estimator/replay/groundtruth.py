"""Ground truth of a simulated bag: base odometry, true contacts and IMU biases.

The simulator records (README, "Bags"):

- ``ground_truth.topic`` (nav_msgs/Odometry): base pose in the ``world`` frame, twist in the base
  frame (REP-105), one message per simulation sample;
- ``bags.TRUE_CONTACT_TOPIC`` (std_msgs/Bool per foot): the true contact state; Bool has no
  header, so the bag log time is the stamp; the state holds until the next message;
- ``bags.TRUE_IMU_BIAS_TOPIC`` (sensor_msgs/Imu): true gyro bias in ``angular_velocity`` and
  accelerometer bias in ``linear_acceleration`` [rad/s, m/s^2, IMU frame].

The replay harness collects these messages with :class:`TruthRecorder` while it reads the bag
(one pass over the file) and interpolates them onto the estimate stamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.convert import stamp_to_sec


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Return rotation matrices of unit quaternions.

    Args:
        q: Quaternions (x, y, z, w), shape (N, 4); normalised here.

    Returns:
        Rotation matrices (N, 3, 3).

    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rpy(R: np.ndarray) -> np.ndarray:
    """Return roll, pitch, yaw [rad] (R = Rz(yaw) Ry(pitch) Rx(roll)) of matrices (N, 3, 3)."""
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.stack((roll, pitch, yaw), axis=1)


@dataclass
class Truth:
    """The simulator's truth, as arrays sorted by stamp.

    Attributes:
        t: Odometry stamps [s] (N,).
        position: Base position in the world frame [m] (N, 3).
        rotation: World-from-base rotations (N, 3, 3).
        linear_velocity: Base linear velocity [m/s] in the base frame (N, 3).
        angular_velocity: Base angular velocity [rad/s] in the base frame (N, 3).
        contacts: Per foot, (stamps [s] (M,), states (M,) bool) of the true contact messages.
        bias_t: Stamps of the true IMU biases [s] (K,).
        gyro_bias: True gyro bias [rad/s], IMU frame (K, 3).
        accel_bias: True accelerometer bias [m/s^2], IMU frame (K, 3).

    """

    t: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    contacts: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    bias_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    gyro_bias: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    accel_bias: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))

    def __len__(self) -> int:
        return self.t.size


class TruthRecorder:
    """Collect ground-truth messages while a bag is read; build a :class:`Truth` at the end.

    Only plain floats are kept per message (no message objects), so recording is cheap.
    """

    def __init__(self) -> None:
        self._odom: list[tuple[float, ...]] = []
        self._contacts: dict[str, list[tuple[float, bool]]] = {}
        self._bias: list[tuple[float, ...]] = []

    def add_odometry(self, msg: Any) -> None:
        """Record one nav_msgs/Odometry (pose in the world, twist in the base frame)."""
        p = msg.pose.pose.position
        q = msg.pose.pose.orientation
        v = msg.twist.twist.linear
        w = msg.twist.twist.angular
        self._odom.append((stamp_to_sec(msg.header.stamp), p.x, p.y, p.z, q.x, q.y, q.z, q.w,
                           v.x, v.y, v.z, w.x, w.y, w.z))

    def add_odometry_values(self, t: float, values: tuple[float, ...]) -> None:
        """Record one Odometry from its stamp [s] and fields (``cdr.decode_odometry``)."""
        self._odom.append((t, *values[0:7], *values[43:49]))

    def add_contact(self, foot: str, log_time_ns: int, in_contact: bool) -> None:
        """Record the true contact state of ``foot`` (std_msgs/Bool data) at its log time."""
        self._contacts.setdefault(foot, []).append((log_time_ns * 1e-9, bool(in_contact)))

    def add_bias(self, msg: Any) -> None:
        """Record one sensor_msgs/Imu holding the true gyro and accelerometer biases."""
        g = msg.angular_velocity
        a = msg.linear_acceleration
        self._bias.append((stamp_to_sec(msg.header.stamp), g.x, g.y, g.z, a.x, a.y, a.z))

    def build(self) -> Truth | None:
        """Return the recorded truth sorted by stamp (duplicates dropped), or None if no odometry.

        Samples with a non-finite field are dropped.
        """
        if not self._odom:
            return None
        odom = np.array(self._odom, dtype=float)
        odom = odom[np.all(np.isfinite(odom), axis=1)]
        odom = odom[np.argsort(odom[:, 0], kind='stable')]
        keep = np.concatenate(([True], np.diff(odom[:, 0]) > 0))
        odom = odom[keep]
        if odom.shape[0] == 0:
            return None
        contacts = {}
        for foot, rows in self._contacts.items():
            arr = np.array(rows, dtype=float)
            order = np.argsort(arr[:, 0], kind='stable')
            contacts[foot] = (arr[order, 0], arr[order, 1] > 0.5)
        truth = Truth(odom[:, 0], odom[:, 1:4], quat_to_matrix(odom[:, 4:8]), odom[:, 8:11],
                      odom[:, 11:14], contacts)
        if self._bias:
            bias = np.array(self._bias, dtype=float)
            bias = bias[np.argsort(bias[:, 0], kind='stable')]
            truth.bias_t = bias[:, 0]
            truth.gyro_bias, truth.accel_bias = bias[:, 1:4], bias[:, 4:7]
        return truth


@dataclass
class TruthAt:
    """Ground truth interpolated onto estimate stamps.

    Attributes:
        valid: Stamps covered by the truth (inside its time span, no gap longer than the
            allowed one) (N,) bool; the other rows are NaN.
        position: World position [m] (N, 3).
        rotation: World-from-base rotation (N, 3, 3).
        linear_velocity: Base-frame linear velocity [m/s] (N, 3).
        angular_velocity: Base-frame angular velocity [rad/s] (N, 3).

    """

    valid: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray


def interpolate(truth: Truth, t: np.ndarray, max_gap: float = 0.1) -> TruthAt:
    """Interpolate the truth at stamps ``t``: linear in position and velocity, geodesic in SO(3).

    Args:
        truth: The recorded truth.
        t: Query stamps [s] (N,).
        max_gap: Longest truth interval that is interpolated across [s]; a stamp inside a
            longer gap, or outside the truth's span, is marked invalid.

    Returns:
        The truth at each stamp.

    """
    t = np.asarray(t, dtype=float)
    ts = truth.t
    k = np.searchsorted(ts, t, side='right') - 1   # ts[k] <= t < ts[k+1]
    exact = (k >= 0) & (k < ts.size) & (ts[np.clip(k, 0, ts.size - 1)] == t)
    inside = (k >= 0) & (k < ts.size - 1)
    k0 = np.clip(k, 0, ts.size - 1)
    k1 = np.clip(k + 1, 0, ts.size - 1)
    dt = ts[k1] - ts[k0]
    valid = exact | (inside & (dt <= max_gap))
    alpha = np.where(inside & (dt > 0), (t - ts[k0]) / np.where(dt > 0, dt, 1.0), 0.0)
    alpha = np.where(exact, 0.0, alpha)[:, None]

    position = (1 - alpha) * truth.position[k0] + alpha * truth.position[k1]
    linear = (1 - alpha) * truth.linear_velocity[k0] + alpha * truth.linear_velocity[k1]
    angular = (1 - alpha) * truth.angular_velocity[k0] + alpha * truth.angular_velocity[k1]
    rotation = truth.rotation[k0].copy()
    between = np.flatnonzero(valid & (alpha[:, 0] > 0))
    if between.size:
        # R0 exp3(alpha log3(R0^T R1)): the products batched, exp3/log3 (Pinocchio) per row.
        R0 = truth.rotation[k0[between]]
        relative = np.swapaxes(R0, 1, 2) @ truth.rotation[k1[between]]
        steps = np.array([pin.exp3(a * pin.log3(D)) for a, D in zip(
            alpha[between, 0].tolist(), relative, strict=True)])
        rotation[between] = R0 @ steps
    bad = ~valid
    position[bad] = np.nan
    linear[bad] = np.nan
    angular[bad] = np.nan
    rotation[bad] = np.nan
    return TruthAt(valid, position, rotation, linear, angular)


def step_values(stamps: np.ndarray, values: np.ndarray, t: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate a piecewise-constant signal (value holds from its stamp on) at stamps ``t``.

    Returns:
        (valid (N,) bool: a value is known at t, value (N,) of the values' dtype).

    """
    k = np.searchsorted(stamps, t, side='right') - 1
    valid = k >= 0
    return valid, values[np.clip(k, 0, max(values.size - 1, 0))]


def sample_bias(truth: Truth, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Return (valid, gyro bias (N, 3), accel bias (N, 3)) at stamps t (linear interpolation)."""
    if truth.bias_t.size == 0:
        return None
    valid = (t >= truth.bias_t[0]) & (t <= truth.bias_t[-1])
    gyro = np.stack([np.interp(t, truth.bias_t, truth.gyro_bias[:, i]) for i in range(3)], 1)
    accel = np.stack([np.interp(t, truth.bias_t, truth.accel_bias[:, i]) for i in range(3)], 1)
    return valid, gyro, accel
