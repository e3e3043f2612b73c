"""The few fixed CDR layouts the nodes read without deserializing a message, and the
ones they write without building one (the command, the delay chain).

A serialized ROS 2 message (``raw=True`` subscriptions, bags) is 4 bytes of encapsulation
(byte 1 odd: little endian) followed by the fields in order, each aligned to its size
relative to the end of the encapsulation. Tested against rclpy's own serialization
(``test/test_cdr.py``): the writers give rclpy's bytes except in the alignment padding,
which rclpy leaves uninitialised and these zero.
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


class _Reader:
    """A cursor over a serialized message: aligned reads, strings skipped."""

    __slots__ = ('raw', 'e', 'at')

    def __init__(self, raw: bytes):
        self.raw, self.e, self.at = raw, _endian(raw), _ORIGIN + 8     # after header.stamp

    def u32(self) -> int:
        self.at += -(self.at - _ORIGIN) % 4
        (n,) = _LEN[self.e].unpack_from(self.raw, self.at)
        self.at += 4
        return n

    def skip_string(self) -> None:
        n = self.u32()
        self.at += n

    def skip_strings(self) -> None:
        for _ in range(self.u32()):
            self.skip_string()

    def doubles(self, count: int) -> tuple[float, ...]:
        self.at += -(self.at - _ORIGIN) % 8
        out = struct.unpack_from(f'{self.e}{count}d', self.raw, self.at)
        self.at += 8 * count
        return out

    def double_seq(self) -> tuple[float, ...]:
        return self.doubles(self.u32())


_DELAY: list = []       # DelayWriter's struct and constant runs, built on first use


def joint_state(raw: bytes) -> tuple[int, int, tuple[float, ...], tuple[float, ...]]:
    """A ``sensor_msgs/JointState`` (the delay chain): (stamp sec, stamp nanosec,
    position, velocity). ``ValueError`` if ``raw`` is not one. The bytes of
    :class:`DelayWriter` are read with one unpack; any other JointState field by field."""
    if not _DELAY:
        s, consts, _ = joint_state_layout('', DelayWriter.NAMES)
        _DELAY.extend((s, tuple(consts)))
    s, consts = _DELAY
    if len(raw) == s.size:
        v = s.unpack(raw)
        if (v[0], v[3], v[6], v[9]) == consts:
            return v[1], v[2], (v[4], v[5]), (v[7], v[8])
    try:
        sec, nanosec = _STAMP[_endian(raw)].unpack_from(raw, _ORIGIN)
        r = _Reader(raw)
        r.skip_string()               # header.frame_id
        r.skip_strings()              # name
        pos = r.double_seq()
        vel = r.double_seq()
    except (struct.error, IndexError) as err:
        raise ValueError(f'not a serialized JointState: {err}') from None
    return sec, nanosec, pos, vel


def reference_point(raw: bytes) -> tuple[int, int, tuple[float, float] | None,
                                         tuple[float, float] | None, float]:
    """A ``trajectory_msgs/MultiDOFJointTrajectory`` (the reference): (stamp sec, stamp
    nanosec, the first point's first translation (x, y) or None if there is no point or it
    has no transform, that point's first linear velocity (x, y) or None if it has none,
    its ``time_from_start`` in seconds, 0 without a point). ``ValueError`` if ``raw`` is
    not one."""
    try:
        e = _endian(raw)
        sec, nanosec = _STAMP[e].unpack_from(raw, _ORIGIN)
        r = _Reader(raw)
        r.skip_string()               # header.frame_id
        r.skip_strings()              # joint_names
        xy = vxy = None
        since = 0.0
        if r.u32():                   # points
            transforms = r.u32()
            if transforms:
                xy = r.doubles(7 * transforms)[:2]    # translation, rotation
            velocities = r.u32()
            if velocities:
                vxy = r.doubles(6 * velocities)[:2]
            accelerations = r.u32()
            if accelerations:
                r.doubles(6 * accelerations)
            r.at += -(r.at - _ORIGIN) % 4
            s_, ns_ = _STAMP[e].unpack_from(raw, r.at)
            since = s_ + ns_ * 1e-9
    except (struct.error, IndexError) as err:
        raise ValueError(f'not a serialized MultiDOFJointTrajectory: {err}') from None
    return sec, nanosec, xy, vxy, since


def history_points(raw: bytes) -> tuple[int, int, list[tuple[float, float, float, float, float]]]:
    """A ``trajectory_msgs/MultiDOFJointTrajectory`` of many points (the reference history):
    (stamp sec, stamp nanosec, per point with a transform ``(time_from_start, x, y, ẋ, ẏ)``,
    velocity 0 where it has none). ``ValueError`` if ``raw`` is not one. 1-2 ms for 600
    points, where rclpy's deserialization takes 10-35."""
    try:
        e = _endian(raw)
        sec, nanosec = _STAMP[e].unpack_from(raw, _ORIGIN)
        r = _Reader(raw)
        r.skip_string()               # header.frame_id
        r.skip_strings()              # joint_names
        out = []
        for _ in range(r.u32()):
            n = r.u32()
            xy = r.doubles(7 * n)[:2] if n else None
            n = r.u32()
            vxy = r.doubles(6 * n)[:2] if n else (0.0, 0.0)
            n = r.u32()
            if n:
                r.doubles(6 * n)
            r.at += -(r.at - _ORIGIN) % 4
            ts, tn = _STAMP[e].unpack_from(raw, r.at)
            r.at += 8
            if xy is not None:
                out.append((ts + tn * 1e-9, xy[0], xy[1], vxy[0], vxy[1]))
    except (struct.error, IndexError) as err:
        raise ValueError(f'not a serialized MultiDOFJointTrajectory: {err}') from None
    return sec, nanosec, out


# ------------------------------------------------------------------ writing
#: little-endian plain CDR, as rclpy (Fast DDS) writes it
_LE = b'\x00\x01\x00\x00'


class _Layout:
    """A message's CDR layout with its constant fields filled in: a ``struct`` format in
    which every run of constant bytes (string lengths and contents, sequence counts,
    alignment padding) is one ``s`` field and every variable field its own code. ``pads``
    lists the padding byte offsets (rclpy leaves those bytes uninitialised)."""

    def __init__(self):
        self.fmt = ['<']
        self.consts: list[bytes] = []
        self._run = bytearray(_LE)
        self.at = len(_LE)
        self.pads: list[int] = []

    def align(self, size: int) -> None:
        self._pad(-(self.at - _ORIGIN) % size)

    def _pad(self, pad: int) -> None:
        self.pads += range(self.at, self.at + pad)
        self._run += bytes(pad)
        self.at += pad

    def empty_sequence(self) -> None:
        """The count 0 of a sequence: no elements, so no padding after it. (rclpy's
        ``serialize_message`` buffer runs on to its size estimate, which aligns the absent
        elements; what DDS carries, and rosbags reads, ends at the count.)"""
        self.u32(0)

    def u32(self, value: int) -> None:
        self.align(4)
        self._run += struct.pack('<I', value)
        self.at += 4

    def string(self, s: str) -> None:
        b = s.encode() + b'\x00'
        self.u32(len(b))
        self._run += b
        self.at += len(b)

    def var(self, code: str, count: int = 1) -> None:
        size = struct.calcsize('<' + code)
        self.align(size)
        self._flush()
        self.fmt.append(f'{count}{code}' if count > 1 else code)
        self.at += size * count

    def _flush(self) -> None:
        if self._run:
            self.fmt.append(f'{len(self._run)}s')
            self.consts.append(bytes(self._run))
            self._run = bytearray()

    def done(self) -> struct.Struct:
        self._flush()
        s = struct.Struct(''.join(self.fmt))
        assert s.size == self.at, (s.size, self.at)
        return s


#: a layout's ``struct``, its constant runs in order, its padding offsets
_Laid = tuple[struct.Struct, list[bytes], list[int]]


def twist_layout() -> _Laid:
    """``geometry_msgs/Twist``: linear x, y, z, angular x, y, z."""
    lay = _Layout()
    lay.var('d', 6)
    return lay.done(), lay.consts, lay.pads


def twist_stamped_layout(frame_id: str) -> _Laid:
    """``geometry_msgs/TwistStamped`` with a fixed ``frame_id``: stamp sec, nanosec, the
    six doubles of the twist."""
    lay = _Layout()
    lay.var('i')
    lay.var('I')
    lay.string(frame_id)
    lay.var('d', 6)
    return lay.done(), lay.consts, lay.pads


def _named_header(frame_id: str, names: list[str]) -> _Layout:
    """A layout begun with a ``Header`` (stamp sec, nanosec; fixed ``frame_id``) and a
    fixed sequence of names (JointState's ``name``, a trajectory's ``joint_names``)."""
    lay = _Layout()
    lay.var('i')
    lay.var('I')
    lay.string(frame_id)
    lay.u32(len(names))
    for name in names:
        lay.string(name)
    return lay


def joint_state_layout(frame_id: str, names: list[str]) -> _Laid:
    """``sensor_msgs/JointState`` with fixed ``frame_id`` and ``names``, one position and
    one velocity per name, no effort: stamp sec, nanosec, positions, velocities."""
    lay = _named_header(frame_id, names)
    for _ in range(2):
        if names:
            lay.u32(len(names))
            lay.var('d', len(names))
        else:
            lay.empty_sequence()
    lay.empty_sequence()           # effort
    return lay.done(), lay.consts, lay.pads


class TwistWriter:
    """Serialized ``Twist`` (``stamped`` False) or ``TwistStamped`` (with ``frame_id``)
    for ``Publisher.publish(bytes)``: the bytes rclpy would write for the same message
    (padding zeroed), without building a message object. ``encode(sec, nanosec, nu,
    omega)``: linear.x = nu, angular.z = omega, the other components 0 (a plain Twist
    ignores the stamp)."""

    def __init__(self, stamped: bool = False, frame_id: str = ''):
        self.stamped = stamped
        if stamped:
            s, (c0, c1), _ = twist_stamped_layout(frame_id)
            pack = s.pack
            self.encode = lambda sec, nanosec, nu, omega: pack(
                c0, sec, nanosec, c1, nu, 0.0, 0.0, 0.0, 0.0, omega)
        else:
            s, (c0,), _ = twist_layout()
            pack = s.pack
            self.encode = lambda sec, nanosec, nu, omega: pack(c0, nu, 0.0, 0.0, 0.0, 0.0, omega)


class DelayWriter:
    """The serialized delay-chain ``JointState``: names ``tau``, ``s``, positions
    ``(tau, s)``, velocities ``(tau_dot, s_dot)``, empty ``frame_id``, no effort.
    ``encode(sec, nanosec, tau, s, tau_dot, s_dot)``."""

    NAMES = ['tau', 's']

    def __init__(self):
        s, (c0, c1, c2, c3), _ = joint_state_layout('', self.NAMES)
        pack = s.pack
        self.encode = lambda sec, nanosec, tau, s_, tau_dot, s_dot: pack(
            c0, sec, nanosec, c1, tau, s_, c2, tau_dot, s_dot, c3)


def history_layout(frame_id: str, names: list[str], n: int) -> _Laid:
    """``trajectory_msgs/MultiDOFJointTrajectory`` of ``n`` points, each with one transform,
    one velocity, no acceleration: stamp sec, nanosec, then per point the transform's seven
    doubles, the velocity's six, time_from_start sec, nanosec."""
    lay = _named_header(frame_id, names)
    lay.u32(n)
    for _ in range(n):
        lay.u32(1)
        lay.var('d', 7)
        lay.u32(1)
        lay.var('d', 6)
        lay.empty_sequence()
        lay.var('i')
        lay.var('I')
    return lay.done(), lay.consts, lay.pads


class HistoryWriter:
    """The serialized reference history (:func:`history_layout`) for ``Publisher.publish``:
    600 points in about a millisecond, where building the message takes 14 ms and rclpy's
    serialization 10 more. ``encode(sec, nanosec, points)`` with ``points`` a list of
    ``(x, y, ẋ, ẏ, tfs_sec, tfs_nanosec)``; rotation identity, other components zero."""

    def __init__(self, frame_id: str, names: list[str]):
        self.frame_id, self.names = frame_id, list(names)
        self._laid: tuple[int, _Laid] | None = None

    def encode(self, sec: int, nanosec: int, points) -> bytes:
        n = len(points)
        if self._laid is None or self._laid[0] != n:      # the window grows, then stays
            self._laid = (n, history_layout(self.frame_id, self.names, n))
        s, consts, _ = self._laid[1]
        args = [consts[0], sec, nanosec]
        k = 1
        for x, y, vx, vy, ts, tn in points:
            args += (consts[k], x, y, 0.0, 0.0, 0.0, 0.0, 1.0,
                     consts[k + 1], vx, vy, 0.0, 0.0, 0.0, 0.0, consts[k + 2], ts, tn)
            k += 3
        args += consts[k:]            # no point: the count ends the message
        return s.pack(*args)
