"""Plain measurement and estimate types, with the unit and frame of every field.

The node and the bag-replay harness both turn messages into these and hand them to the same
estimator core. Times are float seconds of the stream's clock (header stamps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


class ImuSample(NamedTuple):
    """One IMU reading.

    Attributes:
        t: Stamp [s].
        gyro: Angular velocity of the IMU frame [rad/s], in the IMU frame (3,).
        accel: Specific force (proper acceleration, REP-145) [m/s^2], in the IMU frame (3,).

    """

    t: float
    gyro: np.ndarray
    accel: np.ndarray


class JointSample(NamedTuple):
    """Encoder readings of every model joint, in the model's joint order.

    Attributes:
        t: Stamp [s].
        q: Joint positions [rad or m] (nj,).
        v: Joint velocities [rad/s or m/s] (nj,).
        tau: Measured joint torques [N m or N] (nj,), or None when the robot logs none.

    """

    t: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray | None


class WrenchSample(NamedTuple):
    """Wrench exerted by the ground on one foot.

    Attributes:
        t: Stamp [s].
        foot: 'left' or 'right'.
        force: Force [N] in the sole frame (3,); force[2] is the normal force.
        torque: Torque [N m] about the sole frame origin, in the sole frame (3,).

    """

    t: float
    foot: str
    force: np.ndarray
    torque: np.ndarray


Sample = ImuSample | JointSample | WrenchSample


@dataclass
class BaseState:
    """The floating-base estimate at one instant (what Odometry publishes).

    Attributes:
        t: Stamp [s].
        position: Base origin in the odom frame [m] (3,).
        quaternion: Base orientation in the odom frame, (x, y, z, w) (4,).
        linear_velocity: Base linear velocity [m/s], in the base frame (3,).
        angular_velocity: Base angular velocity [rad/s], in the base frame (3,).
        pose_covariance: 6x6 covariance of (position [m], orientation [rad]) with the
            rotation error about the odom axes, as nav_msgs/Odometry pose.covariance.
        twist_covariance: 6x6 covariance of (linear [m/s], angular [rad/s]) in the base frame.
        contacts: Contact state per foot ('left'/'right' -> bool).
        gyro_bias: Estimated gyro bias [rad/s] (IMU frame) or None.
        accel_bias: Estimated accelerometer bias [m/s^2] (IMU frame) or None.

    """

    t: float
    position: np.ndarray
    quaternion: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray
    contacts: dict[str, bool] = field(default_factory=dict)
    gyro_bias: np.ndarray | None = None
    accel_bias: np.ndarray | None = None


@dataclass
class UpdateInfo:
    """What one measurement update did, for diagnostics.

    Attributes:
        group: Measurement group name (e.g. 'kinematics', 'gyro').
        innovation: Innovation vector.
        covariance: Innovation covariance S.
        nis: Normalised innovation squared, innovation^T S^-1 innovation.
        accepted: False when the chi-square gate rejected the update.

    """

    group: str
    innovation: np.ndarray
    covariance: np.ndarray
    nis: float
    accepted: bool
