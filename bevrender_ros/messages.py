"""Conversions between ROS message fields and the core's types, with validation.

Duck-typed: works with rclpy messages and rosbags dataclasses alike. No rclpy import here.
"""

from __future__ import annotations

import math
from typing import Any

from bevrender_ros.errors import MessageError
from bevrender_ros.geometry import SE2, Tilt, tilt_from_quaternion, yaw_from_quaternion


def pose_to_se2(pose: Any, what: str = 'pose', quaternion_tolerance: float = 0.1) -> SE2:
    """``geometry_msgs/Pose`` -> planar ``SE2`` (x, y, ROS yaw).

    Raises :class:`MessageError` for non-finite values or a quaternion whose norm is off 1 by
    more than ``quaternion_tolerance`` (default 10 %: an uninitialised or corrupt orientation,
    not rounding).
    """
    p, q = pose.position, pose.orientation
    values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    if not all(math.isfinite(float(v)) for v in values):
        raise MessageError(f'{what}: non-finite value in position/orientation {values}')
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if not abs(norm - 1.0) <= quaternion_tolerance:
        raise MessageError(f'{what}: orientation quaternion has norm {norm:.3f}, expected 1')
    return SE2(float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w))


def pose_tilt(pose: Any) -> Tilt:
    """Roll and pitch of a ``geometry_msgs/Pose`` orientation already accepted by
    :func:`pose_to_se2` (of an odometry in a gravity-aligned frame: against gravity)."""
    q = pose.orientation
    return tilt_from_quaternion(float(q.x), float(q.y), float(q.z), float(q.w))
