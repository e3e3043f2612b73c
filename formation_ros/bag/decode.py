"""Decode a topic's messages into arrays: the one place that reads message fields.

No rclpy. Every supported type has one row: its header stamp (integer nanoseconds, none
for a type without a header) and named float values (SI units, radians):

* PoseStamped, Pose2D, Odometry: ``x``, ``y``, ``z``, ``yaw`` (NaN for a zero quaternion),
  Odometry also ``nu``, ``omega``; Pose2D (mocap_optitrack's ``ground_pose``) has no header;
* Twist (no header), TwistStamped: ``nu``, ``omega``; Imu: ``omega``, ``nu`` (0);
* JointState (a robot's delay): ``tau``, ``s``, ``tau_dot``, ``s_dot`` by joint name, else
  position/velocity [0], [1];
* Vector3Stamped: ``x``, ``y``, ``z``;
* MultiDOFJointTrajectory (the reference): its first point's ``x``, ``y``, ``vx``, ``vy``,
  ``ax``, ``ay`` and ``time_from_start_ns``.

Times stay integer nanoseconds: an epoch stamp (1.7e9 s) as a float keeps only ~0.2 µs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from formation_ros.contract import (
    IMU,
    JOINT_STATE,
    MULTI_DOF_TRAJECTORY,
    ODOMETRY,
    POSE_2D,
    POSE_STAMPED,
    POSE_TYPES,
    TWIST,
    TWIST_STAMPED,
    VECTOR3_STAMPED,
)
from formation_ros.convert import quaternion_yaw, stamp_ns, yaw_quaternion

from .errors import BagError, reason
from .open import Bag


def _yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw of a quaternion of any non-zero norm; NaN for a zero (absent) one."""
    if not qx * qx + qy * qy + qz * qz + qw * qw > 1e-12:
        return math.nan
    return quaternion_yaw(qx, qy, qz, qw)


@dataclass(frozen=True)
class PoseSample:
    """A planar pose as the convoy uses it, with the full 3-D pose kept for replay."""

    stamp_ns: int  # header stamp, or receive time when the message has no header
    frame_id: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w; zeros when absent
    has_header: bool

    @property
    def yaw(self) -> float:
        return _yaw(*self.orientation)


def pose_sample(msgtype: str, msg: Any, t_receive_ns: int, frame_id: str = 'world') -> PoseSample:
    """PoseStamped, Pose2D (no header: stamped with the receive time) or Odometry -> PoseSample."""
    if msgtype in (POSE_STAMPED, ODOMETRY):
        pose = msg.pose if msgtype == POSE_STAMPED else msg.pose.pose
        p, q = pose.position, pose.orientation
        return PoseSample(stamp_ns(msg.header.stamp), msg.header.frame_id,
                          (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), True)
    if msgtype == POSE_2D:
        return PoseSample(t_receive_ns, frame_id, (float(msg.x), float(msg.y), 0.0),
                          yaw_quaternion(float(msg.theta)), False)
    raise BagError(f'unsupported pose type {msgtype}; supported: {", ".join(POSE_TYPES)}')


# --------------------------------------------------------------------------- rows

Row = Callable[[Any, int], tuple[int | None, tuple[float | None, ...]]]
"""(message, receive time [ns]) -> (header stamp [ns] or None, values; None: field absent)."""


def _joint(msg: Any, name: str, index: int, attr: str) -> float | None:
    values = list(getattr(msg, attr))
    names = list(msg.name)
    i = names.index(name) if name in names else index
    return float(values[i]) if i < len(values) else None


def _pose_row(typ: str, frame: str) -> Row:
    def row(msg: Any, t: int) -> tuple[int | None, tuple[float | None, ...]]:
        s = pose_sample(typ, msg, t, frame)
        vals = (*s.position, s.yaw)
        if typ == ODOMETRY:
            vals += (float(msg.twist.twist.linear.x), float(msg.twist.twist.angular.z))
        return (s.stamp_ns if s.has_header else None), vals
    return row


def _reference(m: Any, t: int) -> tuple[int | None, tuple[float | None, ...]]:
    if not m.points:
        return stamp_ns(m.header.stamp), (None,) * 7
    pt = m.points[0]
    tr = pt.transforms[0].translation
    vel = pt.velocities[0].linear if len(pt.velocities) else None
    acc = pt.accelerations[0].linear if len(pt.accelerations) else None
    nan = math.nan
    return stamp_ns(m.header.stamp), (
        tr.x, tr.y, vel.x if vel else nan, vel.y if vel else nan,
        acc.x if acc else nan, acc.y if acc else nan, float(stamp_ns(pt.time_from_start)))


_POSE = ('x', 'y', 'z', 'yaw')
COLUMNS: dict[str, tuple[str, ...]] = {
    POSE_STAMPED: _POSE, POSE_2D: _POSE, ODOMETRY: (*_POSE, 'nu', 'omega'),
    TWIST: ('nu', 'omega'), TWIST_STAMPED: ('nu', 'omega'), IMU: ('omega', 'nu'),
    JOINT_STATE: ('tau', 's', 'tau_dot', 's_dot'), VECTOR3_STAMPED: ('x', 'y', 'z'),
    MULTI_DOF_TRAJECTORY: ('x', 'y', 'vx', 'vy', 'ax', 'ay', 'time_from_start_ns'),
}
"""The decoded types and the values of each, in row order."""


def _row(typ: str, frame: str) -> Row:
    if typ in POSE_TYPES:
        return _pose_row(typ, frame)
    if typ == TWIST:
        return lambda m, t: (None, (m.linear.x, m.angular.z))
    if typ == TWIST_STAMPED:
        return lambda m, t: (stamp_ns(m.header.stamp), (m.twist.linear.x, m.twist.angular.z))
    if typ == IMU:
        return lambda m, t: (stamp_ns(m.header.stamp), (m.angular_velocity.z, 0.0))
    if typ == JOINT_STATE:
        return lambda m, t: (stamp_ns(m.header.stamp), (
            _joint(m, 'tau', 0, 'position'), _joint(m, 's', 1, 'position'),
            _joint(m, 'tau', 0, 'velocity'), _joint(m, 's', 1, 'velocity')))
    if typ == VECTOR3_STAMPED:
        return lambda m, t: (stamp_ns(m.header.stamp), (m.vector.x, m.vector.y, m.vector.z))
    return _reference


# --------------------------------------------------------------------------- topics


@dataclass(frozen=True)
class Timed:
    """A topic's messages as arrays: both times in integer nanoseconds and named values."""

    topic: str
    msgtype: str
    recv_ns: np.ndarray               # bag receive time (the recorder's clock)
    stamp_ns: np.ndarray | None       # header stamp; None for a type without a header
    columns: dict[str, np.ndarray]
    rejected: int                     # messages left out (read_topic)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.recv_ns)

    @property
    def stamps(self) -> np.ndarray:
        """Header stamps, or the receive times for a type without a header."""
        return self.recv_ns if self.stamp_ns is None else self.stamp_ns


def read_topic(bag: Bag, topic: str, types: Sequence[str] | None = None, columns: Sequence[str] | None = None,
               *, frame: str = 'world', finite: bool = False) -> Timed:
    """Decode ``topic`` (of one of ``types``, default every type of :data:`COLUMNS`).

    ``columns`` picks the values (default all of the type's). A message without one of them
    (a JointState without that joint, a reference without a point) is left out and counted
    in ``rejected``; with ``finite``, so is one with a NaN or inf among them. ``frame`` is
    the frame of a Pose2D, which has none.
    """
    typ = bag.require(topic, tuple(COLUMNS) if types is None else types)
    if typ not in COLUMNS:
        raise BagError(f'topic {topic} has unsupported type {typ}; supported here: {", ".join(COLUMNS)}')
    names = tuple(COLUMNS[typ] if columns is None else columns)
    pick = [COLUMNS[typ].index(n) for n in names]
    row = _row(typ, frame)
    recv: list[int] = []
    stamps: list[int] = []
    vals: list[tuple[float, ...]] = []
    rejected = 0
    for m in bag.messages([topic]):
        try:
            st, v = row(m.msg, m.t_ns)
        except (AttributeError, IndexError) as err:
            raise BagError(f'a {typ} message on {topic} lacks a field the convoy needs ({reason(err)})') from None
        v = tuple(v[i] for i in pick)
        if any(a is None for a in v) or (finite and not all(math.isfinite(a) for a in v)):
            rejected += 1
            continue
        recv.append(m.t_ns)
        stamps.append(m.t_ns if st is None else st)
        vals.append(v)
    arr = np.array(vals, dtype=float).reshape(-1, len(names))
    headerless = typ in (TWIST, POSE_2D)
    return Timed(topic, typ, np.array(recv, dtype=np.int64),
                 None if headerless else np.array(stamps, dtype=np.int64),
                 {k: arr[:, c] for c, k in enumerate(names)}, rejected)
