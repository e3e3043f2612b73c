"""The few fixed CDR layouts the nodes read without deserializing a message.

A serialized ROS 2 message (``raw=True`` subscriptions, bags) is 4 bytes of encapsulation
(byte 1 odd: little endian) followed by the fields in order, each aligned to its size
relative to the end of the encapsulation. Tested against rclpy's own serialization
(``test/test_cdr.py``).
"""
from __future__ import annotations

import struct

from ..convert import NS

_ORIGIN = 4          # the encapsulation header
_STAMP = {'<': struct.Struct('<iI'), '>': struct.Struct('>iI')}
_LEN = {'<': struct.Struct('<I'), '>': struct.Struct('>I')}
_POSE = {'<': struct.Struct('<7d'), '>': struct.Struct('>7d')}


def _endian(raw: bytes) -> str:
    return '<' if raw[1] & 1 else '>'


def header_stamp_ns(raw: bytes) -> int | None:
    """The ``header.stamp`` [ns] of a message whose first field is a ``std_msgs/Header``
    (or of a ``std_msgs/Header`` itself); None if ``raw`` is too short to hold one."""
    if len(raw) < _ORIGIN + 8:
        return None
    sec, nanosec = _STAMP[_endian(raw)].unpack_from(raw, _ORIGIN)
    return sec * NS + nanosec


def pose_stamped(raw: bytes) -> tuple[int, int, str, tuple[float, ...]]:
    """A ``geometry_msgs/PoseStamped``: (stamp sec, stamp nanosec, frame_id,
    (x, y, z, qx, qy, qz, qw)). ``ValueError`` if ``raw`` is not one (too short, a bad
    string)."""
    e = _endian(raw)
    try:
        sec, nanosec = _STAMP[e].unpack_from(raw, _ORIGIN)
        (n,) = _LEN[e].unpack_from(raw, _ORIGIN + 8)
        start = _ORIGIN + 12
        frame = raw[start:start + n - 1].decode() if n else ''
        at = start + n
        at += -(at - _ORIGIN) % 8          # doubles align to 8
        pose = _POSE[e].unpack_from(raw, at)
    except (struct.error, UnicodeDecodeError) as err:
        raise ValueError(f'not a serialized PoseStamped: {err}') from None
    return sec, nanosec, frame, pose
