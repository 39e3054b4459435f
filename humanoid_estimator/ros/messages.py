"""rclpy messages from core results: Odometry from a BaseState, DiagnosticArray, type lookup.

The other direction (rclpy messages into core samples) is ``core.convert``, which reads fields by
name and serves the node and the replay harness alike.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Mapping
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry

from humanoid_estimator.core.convert import odometry_values, sec_to_stamp
from humanoid_estimator.core.errors import BagError
from humanoid_estimator.core.measurements import BaseState


def message_class(msgtype: str) -> type:
    """Return the rclpy message class of a type name such as 'sensor_msgs/msg/Imu'.

    Raises:
        BagError: The name is malformed or its package is not installed.

    """
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise BagError(f'message type {msgtype!r} is not of the form pkg/msg/Name')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError) as err:
        raise BagError(f'message type {msgtype!r} is not installed: {err}') from err


class OdometryFiller:
    """Fill one reusable nav_msgs/Odometry from estimates (publish copies it at once).

    Args:
        frame_id: header.frame_id, the odom frame (REP-105).
        child_frame_id: The base frame; the twist is expressed in it.

    """

    def __init__(self, frame_id: str, child_frame_id: str):
        self.msg = Odometry()
        self.msg.header.frame_id = frame_id
        self.msg.child_frame_id = child_frame_id

    def fill(self, state: BaseState) -> Odometry:
        """Return the message holding ``state`` (stamp, pose, twist and both covariances)."""
        v = odometry_values(state)
        msg = self.msg
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = v.sec, v.nanosec
        pose = msg.pose.pose
        p, q = v.position, v.quaternion
        pose.position.x, pose.position.y, pose.position.z = float(p[0]), float(p[1]), float(p[2])
        o = pose.orientation
        o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        msg.pose.covariance = v.pose_covariance
        twist = msg.twist.twist
        lin, ang = v.linear, v.angular
        twist.linear.x, twist.linear.y, twist.linear.z = (float(lin[0]), float(lin[1]),
                                                          float(lin[2]))
        twist.angular.x, twist.angular.y, twist.angular.z = (float(ang[0]), float(ang[1]),
                                                             float(ang[2]))
        msg.twist.covariance = v.twist_covariance
        return msg


def stamp_msg(t: float) -> Time:
    """Return a builtin_interfaces/Time of ``t`` [s]."""
    sec, nanosec = sec_to_stamp(t)
    return Time(sec=sec, nanosec=nanosec)


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def diagnostic_status(name: str, level: int, message: str, hardware_id: str,
                      values: Mapping[str, Any]) -> DiagnosticStatus:
    """Return a DiagnosticStatus; ``values`` become its key/value pairs (floats as %.6g)."""
    return DiagnosticStatus(
        level=bytes([level]), name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()])


def diagnostic_array(stamp: Time, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """Return a DiagnosticArray stamped ``stamp``."""
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = stamp
    return msg


def diagnostic_values(status: Any) -> dict[str, str]:
    """Return the key/value pairs of a DiagnosticStatus (rclpy or rosbags) as a dict."""
    return {kv.key: kv.value for kv in status.values}


def diagnostic_level(status: Any) -> int:
    """Return the level of a DiagnosticStatus (bytes in rclpy, int in rosbags) as an int."""
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)
