"""Conversions every layer shares: planar yaw <-> quaternion, header stamps <-> seconds.

No rclpy: stamps are anything with ``sec`` and ``nanosec`` (``builtin_interfaces/Time`` or
a rosbags message), and :func:`sec_to_stamp` imports the message type only when it must
build one.
"""

from __future__ import annotations

import math

import numpy as np

NS = 1_000_000_000   # nanoseconds per second


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """The unit quaternion ``(x, y, z, w)`` of a rotation by ``theta`` about +z (REP 103)."""
    half = 0.5 * theta
    return 0.0, 0.0, math.sin(half), math.cos(half)


def quaternion_yaw(qx, qy, qz, qw):
    """The yaw (rotation about +z, radians in (-π, π]) of a quaternion.

    Floats give a float; numpy arrays (one sample per element) give an array.
    """
    if isinstance(qx, np.ndarray) or isinstance(qw, np.ndarray):
        qx, qy, qz, qw = (np.asarray(a, dtype=float) for a in (qx, qy, qz, qw))
        return np.arctan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)
    return math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)


def set_yaw(q, theta: float):
    """Write the yaw ``theta`` into a quaternion message ``q`` (in place; returns it)."""
    q.x, q.y, q.z, q.w = yaw_quaternion(theta)
    return q


def stamp_ns(stamp) -> int:
    """A header stamp as integer nanoseconds."""
    return stamp.sec * NS + stamp.nanosec


def stamp_to_sec(stamp) -> float:
    """A header stamp as float seconds (nanoseconds · 1e-9)."""
    return stamp_ns(stamp) * 1e-9


def sec_to_stamp(t: float, out=None):
    """Float seconds as a ``builtin_interfaces/Time``, written into ``out`` if given."""
    if out is None:
        from builtin_interfaces.msg import Time
        out = Time()
    out.sec, out.nanosec = divmod(int(round(t * 1e9)), NS)
    return out
