"""Read the bags labs have: rosbag2 (MCAP or sqlite3), bare MCAP files, ROS 1 ``.bag``.

No rclpy here. Everything goes through :func:`open_bag`, which returns a :class:`Bag`:

* complete bags are read with ``rosbags``' ``AnyReader``;
* an MCAP file whose summary and footer are missing (a recording that was killed) is
  salvaged: its records are read in file order, with ``mcap``'s record parsers, up to the
  last complete record, and the messages in it are served like any other bag's (with a
  warning in :attr:`Bag.warnings`). ``writer.recover`` turns such a bag into a complete one.

Bad input raises :class:`~formation_ros.bag.errors.BagError` with a one-line message.
"""

from __future__ import annotations

import heapq
import io as _io
import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from .errors import BagError
from .topics import (
    BOOL,
    CLOCK,
    IMU,
    JOINT_STATE,
    MULTI_DOF_TRAJECTORY,
    ODOMETRY,
    POSE_2D,
    POSE_STAMPED,
    POSE_TYPES,
    RATE_TYPES,
    TWIST,
    TWIST_STAMPED,
    VECTOR3_STAMPED,
)

MCAP_MAGIC = b'\x89MCAP0\r\n'
ROS1_MAGIC = b'#ROSBAG V2.0\n'
SQLITE_MAGIC = b'SQLite format 3\x00'

# MCAP opcodes (https://mcap.dev/spec): the records a data section may hold.
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_LAST_DEFINED = 0x0F


@dataclass(frozen=True)
class BagMessage:
    """One message: topic, type, receive (log) time [ns], deserialized object."""

    topic: str
    msgtype: str
    t_ns: int
    msg: Any


# --------------------------------------------------------------------------- sources


class _AnyReaderSource:
    """A complete bag, read by rosbags' AnyReader (rosbag2 folder, .mcap, .db3, ROS 1)."""

    def __init__(self, paths: Sequence[Path], label: str) -> None:
        from rosbags.highlevel import AnyReader

        self.label = label
        try:
            self.reader = AnyReader(list(paths))
            self.reader.open()
        except Exception as err:  # rosbags raises several types; all mean "bad bag"
            raise BagError(f'cannot read {label}: {_reason(err)}') from None
        self.topics: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        for name, info in self.reader.topics.items():
            self.topics[name] = info.msgtype or '?'
            self.counts[name] = int(info.msgcount)

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[int, str, str, Any]]:
        wanted = set(topics)
        conns = [c for c in self.reader.connections if c.topic in wanted]
        if not conns:
            return
        try:
            for conn, t_ns, raw in self.reader.messages(connections=conns):
                yield t_ns, conn.topic, conn.msgtype, self.reader.deserialize(raw, conn.msgtype)
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'cannot read {self.label}: {_reason(err)}') from None

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:  # closing a reader that failed half-way must not mask the error
            pass


@dataclass
class SalvagedMcap:
    """What can be read from an MCAP file without relying on its summary."""

    path: Path
    size: int
    good_end: int  # byte offset after the last complete record
    complete: bool  # the file ends with a footer and the closing magic
    schemas: dict[int, Any] = field(default_factory=dict)  # mcap.records.Schema
    channels: dict[int, Any] = field(default_factory=dict)  # mcap.records.Channel
    messages: list[tuple[int, int, int, bytes]] = field(default_factory=list)
    # (log_time, sequence in file, channel id, data)


def has_mcap_footer(path: Path) -> bool:
    """True if the file ends with the MCAP closing magic (it was closed properly)."""
    size = path.stat().st_size
    if size < 2 * len(MCAP_MAGIC):
        return False
    with path.open('rb') as fh:
        fh.seek(-len(MCAP_MAGIC), os.SEEK_END)
        return fh.read() == MCAP_MAGIC


def salvage_mcap(path: Path) -> SalvagedMcap:
    """Read every complete record of an MCAP file in file order, ignoring its summary.

    A recording killed mid-write leaves a file that ends inside a record (or between
    records, with no summary and no footer). Each outer record declares its length, so
    the last complete one is found without trusting anything after it; only complete
    records are parsed (with the ``mcap`` library's record classes), so a half-written
    message is never served. Raises BagError for a file that is not MCAP, or whose
    records are corrupt (an undefined opcode, a chunk that does not decode).
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import breakup_chunk

    data = path.read_bytes()
    size = len(data)
    if size == 0:
        raise BagError(f'{path} is empty')
    if not data.startswith(MCAP_MAGIC):
        raise BagError(f'{path} is not an MCAP file (bad magic at byte 0)')
    out = SalvagedMcap(path=path, size=size, good_end=len(MCAP_MAGIC), complete=False)
    pos = len(MCAP_MAGIC)
    seq = 0

    def take(record: Any) -> None:
        nonlocal seq
        if isinstance(record, Schema):
            out.schemas[record.id] = record
        elif isinstance(record, Channel):
            out.channels[record.id] = record
        elif isinstance(record, Message):
            out.messages.append((record.log_time, seq, record.channel_id, bytes(record.data)))
            seq += 1

    while pos + 9 <= size:
        opcode = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        end = pos + 9 + length
        if end > size:
            break  # truncated inside this record: stop before it
        if opcode == 0 or (opcode > _OP_LAST_DEFINED and opcode < 0x80):
            raise BagError(f'{path} is corrupt: invalid MCAP record opcode {opcode:#04x} at byte {pos}')
        body = ReadDataStream(_io.BytesIO(data[pos + 9:end]))
        try:
            if opcode == _OP_SCHEMA:
                take(Schema.read(body))
            elif opcode == _OP_CHANNEL:
                take(Channel.read(body))
            elif opcode == _OP_MESSAGE:
                take(Message.read(body, length))
            elif opcode == _OP_CHUNK:
                for record in breakup_chunk(Chunk.read(body), validate_crc=True):
                    take(record)
            elif opcode == _OP_FOOTER:
                out.complete = data[end:end + len(MCAP_MAGIC)] == MCAP_MAGIC
                out.good_end = end
                break
        except BagError:
            raise
        except Exception as err:
            raise BagError(
                f'{path} is corrupt: MCAP record {opcode:#04x} at byte {pos} does not decode ({_reason(err)})'
            ) from None
        pos = end
        out.good_end = end
    for _, _, cid, _ in out.messages:
        if cid not in out.channels:
            raise BagError(f'{path} is corrupt: a message refers to unknown channel {cid}')
    out.messages.sort(key=lambda m: (m[0], m[1]))
    return out


def typestore_from_schemas(schemas: Iterable[Any]) -> Any:
    """A rosbags typestore holding the types the MCAP schemas define (ros2msg / ros2idl)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    typs: dict[str, Any] = {}
    sep = '=' * 80 + '\n'
    for schema in schemas:
        text = bytes(schema.data).decode('utf-8')
        if schema.encoding == 'ros2msg':
            typs.update(get_types_from_msg(text, schema.name))
        elif schema.encoding == 'ros2idl':
            parts = text.split(sep)[1:] if text.startswith(f'{sep}IDL: ') else [text]
            for part in parts:
                idl = part.split('\n', 1)[1] if part.startswith('IDL: ') else part
                typs.update(get_types_from_idl(idl))
        else:
            raise BagError(f'unsupported MCAP schema encoding {schema.encoding!r} for {schema.name}')
    store = get_typestore(Stores.EMPTY)
    store.register(typs)
    return store


class _SalvagedSource:
    """A killed recording's MCAP file (no summary, no footer), read record by record."""

    def __init__(self, path: Path) -> None:
        self.label = str(path)
        self.salvage = salvage_mcap(path)
        s = self.salvage
        if not s.messages:
            raise BagError(
                f'{path} is truncated or corrupt: no complete message before byte {s.good_end} of {s.size}'
            )
        try:
            self.store = typestore_from_schemas(s.schemas.values())
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'{path} is corrupt: its message definitions do not parse ({_reason(err)})') from None
        self.topics = {}
        self.counts = {}
        self._type_of: dict[int, tuple[str, str]] = {}
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
            if schema is None:
                raise BagError(f'{path} is corrupt: channel {ch.topic} has no schema')
            if ch.message_encoding != 'cdr':
                raise BagError(f'{path}: unsupported message encoding {ch.message_encoding!r} on {ch.topic}')
            self.topics[ch.topic] = schema.name
            self.counts.setdefault(ch.topic, 0)
            self._type_of[cid] = (ch.topic, schema.name)
        for _, _, cid, _ in s.messages:
            self.counts[self._type_of[cid][0]] += 1

    @property
    def warning(self) -> str:
        s = self.salvage
        return (
            f'{s.path.name} has no MCAP summary/footer (the recording was killed?): read '
            f'{len(s.messages)} messages up to byte {s.good_end} of {s.size}; '
            f'`python -m formation_ros.bag.recover BAG` makes it a complete bag'
        )

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[int, str, str, Any]]:
        wanted = set(topics)
        for t_ns, _, cid, data in self.salvage.messages:
            topic, msgtype = self._type_of[cid]
            if topic not in wanted:
                continue
            try:
                msg = self.store.deserialize_cdr(data, msgtype)
            except Exception as err:
                raise BagError(f'{self.label} is corrupt: a {msgtype} message on {topic} does not decode ({_reason(err)})') from None
            yield t_ns, topic, msgtype, msg

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------- Bag


class Bag:
    """An open bag: its topics and their messages in receive-time order."""

    def __init__(self, path: Path, kind: str, sources: list[Any], warnings: list[str]) -> None:
        self.path = path
        self.kind = kind
        self._sources = sources
        self.warnings = warnings
        self.topics: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        for src in sources:
            for name, typ in src.topics.items():
                if name in self.topics and self.topics[name] != typ:
                    raise BagError(f'{path}: topic {name} has two types, {self.topics[name]} and {typ}')
                self.topics[name] = typ
                self.counts[name] = self.counts.get(name, 0) + src.counts.get(name, 0)

    @property
    def truncated(self) -> bool:
        return any(isinstance(s, _SalvagedSource) for s in self._sources)

    def describe_topics(self) -> str:
        """``/a (type, N msgs), /b (...)`` for error messages."""
        if not self.topics:
            return 'none'
        return ', '.join(f'{n} ({t}, {self.counts.get(n, 0)} msgs)' for n, t in sorted(self.topics.items()))

    def require(self, topic: str, types: Sequence[str] | None = None) -> str:
        """The type of ``topic``; BagError if missing (listing topics) or of another type."""
        if topic not in self.topics:
            raise BagError(f'topic {topic} is not in {self.path}; it has: {self.describe_topics()}')
        typ = self.topics[topic]
        if types is not None and typ not in types:
            raise BagError(
                f'topic {topic} has unsupported type {typ}; supported here: {", ".join(types)}'
            )
        return typ

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages of ``topics`` (all if None) in receive-time order."""
        names = list(self.topics) if topics is None else list(topics)
        for name in names:
            self.require(name)
        gens = [src.messages(names) for src in self._sources]
        for t_ns, topic, msgtype, msg in heapq.merge(*gens, key=lambda m: m[0]):
            yield BagMessage(topic, msgtype, t_ns, msg)

    def close(self) -> None:
        for src in self._sources:
            src.close()

    def __enter__(self) -> 'Bag':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _reason(err: BaseException) -> str:
    text = ' '.join(str(err).split()) or type(err).__name__
    return text if len(text) < 300 else text[:297] + '...'


def _magic(path: Path, n: int = 16) -> bytes:
    with path.open('rb') as fh:
        return fh.read(n)


def _mcap_sources(files: Sequence[Path], label: str) -> tuple[list[Any], list[str]]:
    sources: list[Any] = []
    warnings: list[str] = []
    for f in files:
        if has_mcap_footer(f):
            sources.append(_AnyReaderSource([f], str(f)))
        else:
            src = _SalvagedSource(f)
            sources.append(src)
            warnings.append(src.warning)
    return sources, warnings


def _listed_files(folder: Path) -> list[Path] | None:
    """Files named by metadata.yaml, or None if it is missing or unreadable."""
    meta = folder / 'metadata.yaml'
    if not meta.is_file():
        return None
    try:
        from ruamel.yaml import YAML

        dct = YAML(typ='safe').load(meta.read_text())
        info = dct['rosbag2_bagfile_information']
        return [folder / p for p in info['relative_file_paths']]
    except Exception:
        return None


def open_bag(path: str | os.PathLike[str]) -> Bag:
    """Open a rosbag2 folder (MCAP or sqlite3), a bare ``.mcap`` file or a ROS 1 ``.bag``.

    A folder or file whose MCAP lacks its summary and footer (a killed recording) is read
    up to its truncation point; :attr:`Bag.warnings` says so.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p} does not exist')
    try:
        if p.is_dir():
            return _open_folder(p)
        return _open_file(p)
    except PermissionError as err:
        raise BagError(f'cannot read {p}: {err.strerror}') from None
    except IsADirectoryError as err:
        raise BagError(f'cannot read {p}: {err.strerror}') from None


def _open_folder(p: Path) -> Bag:
    listed = _listed_files(p)
    mcaps = sorted(p.glob('*.mcap'))
    db3s = sorted(p.glob('*.db3'))
    if listed is None and (p / 'metadata.yaml').exists():
        if not mcaps:
            raise BagError(f'{p}/metadata.yaml is not a rosbag2 metadata file')
        listed = None  # unreadable metadata: fall back to the MCAP files themselves
    if listed is None and not mcaps and not db3s:
        raise BagError(f'{p} is not a bag: a folder with no metadata.yaml, .mcap or .db3 file')
    if listed is not None:
        missing = [f.name for f in listed if not f.exists()]
        if missing:
            raise BagError(f'{p} is incomplete: metadata.yaml names missing files {", ".join(missing)}')
        if all(f.suffix == '.mcap' for f in listed) and not all(has_mcap_footer(f) for f in listed):
            sources, warnings = _mcap_sources(listed, str(p))
            return Bag(p, 'rosbag2-mcap (truncated)', sources, warnings)
        storage = 'mcap' if all(f.suffix == '.mcap' for f in listed) else 'sqlite3'
        return Bag(p, f'rosbag2-{storage}', [_AnyReaderSource([p], str(p))], [])
    if mcaps:
        sources, warnings = _mcap_sources(mcaps, str(p))
        warnings.insert(0, f'{p} has no metadata.yaml: reading its .mcap files directly')
        return Bag(p, 'mcap files', sources, warnings)
    raise BagError(f'{p} holds .db3 files but no metadata.yaml: a sqlite3 rosbag2 needs its metadata.yaml')


def _open_file(p: Path) -> Bag:
    if p.stat().st_size == 0:
        raise BagError(f'{p} is empty')
    head = _magic(p)
    if len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
        raise BagError(f'{p} is truncated: {len(head)} bytes, less than the MCAP magic')
    if head.startswith(MCAP_MAGIC) or p.suffix == '.mcap':
        if not head.startswith(MCAP_MAGIC):
            raise BagError(f'{p} is not an MCAP file (bad magic at byte 0)')
        sources, warnings = _mcap_sources([p], str(p))
        return Bag(p, 'mcap', sources, warnings)
    if head.startswith(ROS1_MAGIC) or p.suffix == '.bag':
        if not head.startswith(ROS1_MAGIC):
            raise BagError(f'{p} is not a ROS 1 bag (no "#ROSBAG V2.0" header)')
        if p.suffix != '.bag':
            raise BagError(f'{p} is a ROS 1 bag: give it the .bag suffix to read it')
        return Bag(p, 'ros1', [_AnyReaderSource([p], str(p))], [])
    if head.startswith(SQLITE_MAGIC):
        if (p.parent / 'metadata.yaml').exists():
            return _open_folder(p.parent)
        raise BagError(f'{p} is a sqlite3 file without metadata.yaml beside it: open its rosbag2 folder')
    if p.name == 'metadata.yaml':
        return _open_folder(p.parent)
    raise BagError(f'{p} is not a bag: not MCAP, sqlite3 or ROS 1 (first bytes {head[:8]!r})')


def list_topics(bag: Bag | str | os.PathLike[str]) -> dict[str, str]:
    """Topic name -> message type."""
    if isinstance(bag, Bag):
        return dict(bag.topics)
    with open_bag(bag) as b:
        return dict(b.topics)


# --------------------------------------------------------------------------- values


def _stamp_s(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def stamp_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (rosbags object, ROS 1 or 2) -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def quat_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw (rotation about z) of a quaternion; NaN for a zero (absent) quaternion."""
    n = qx * qx + qy * qy + qz * qz + qw * qw
    if not n > 1e-12:
        return math.nan
    # atan2 of the rotated x axis; valid for a quaternion of any non-zero norm
    return math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)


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
        return quat_yaw(*self.orientation)


def pose_sample(msgtype: str, msg: Any, t_receive_ns: int, frame_id: str = 'world') -> PoseSample:
    """PoseStamped, Pose2D (no header: stamped with the receive time) or Odometry -> PoseSample."""
    if msgtype == POSE_STAMPED:
        p, q = msg.pose.position, msg.pose.orientation
        return PoseSample(stamp_ns(msg.header.stamp), msg.header.frame_id,
                          (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), True)
    if msgtype == ODOMETRY:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        return PoseSample(stamp_ns(msg.header.stamp), msg.header.frame_id,
                          (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), True)
    if msgtype == POSE_2D:
        half = 0.5 * float(msg.theta)
        return PoseSample(t_receive_ns, frame_id, (float(msg.x), float(msg.y), 0.0),
                          (0.0, 0.0, math.sin(half), math.cos(half)), False)
    raise BagError(f'unsupported pose type {msgtype}; supported: {", ".join(POSE_TYPES)}')


@dataclass(frozen=True)
class Poses:
    """A pose topic as arrays (seconds, metres, radians)."""

    topic: str
    msgtype: str
    t_header: np.ndarray
    t_receive: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    yaw: np.ndarray  # NaN where the orientation is absent (zero quaternion)

    def __len__(self) -> int:
        return len(self.t_receive)


def read_poses(bag: Bag, topic: str, *, frame_id: str = 'world') -> Poses:
    """Read a PoseStamped, Pose2D or Odometry topic into arrays.

    Pose2D (mocap_optitrack's ``ground_pose``) has no header: its ``t_header`` is the bag's
    receive time.
    """
    typ = bag.require(topic, POSE_TYPES)
    rows = []
    for m in bag.messages([topic]):
        s = pose_sample(typ, m.msg, m.t_ns, frame_id)
        rows.append((s.stamp_ns * 1e-9, m.t_ns * 1e-9, *s.position, s.yaw))
    arr = np.array(rows, dtype=float).reshape(-1, 6)
    return Poses(topic, typ, arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4], arr[:, 5])


@dataclass(frozen=True)
class Series:
    """A topic as named columns. ``t_header`` is NaN for messages without a header."""

    topic: str
    msgtype: str
    t_header: np.ndarray
    t_receive: np.ndarray
    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.t_receive)


def _joint(msg: Any, name: str, index: int, attr: str) -> float:
    values = list(getattr(msg, attr))
    names = list(msg.name)
    i = names.index(name) if name in names else index
    return float(values[i]) if i < len(values) else math.nan


def _pose_row(typ: str, frame: str) -> Callable[[Any, int], tuple[float | None, dict[str, float]]]:
    def row(msg: Any, t: int) -> tuple[float | None, dict[str, float]]:
        s = pose_sample(typ, msg, t, frame)
        cols = {'x': s.position[0], 'y': s.position[1], 'z': s.position[2], 'yaw': s.yaw}
        if typ == ODOMETRY:
            cols['nu'] = float(msg.twist.twist.linear.x)
            cols['omega'] = float(msg.twist.twist.angular.z)
        return (s.stamp_ns * 1e-9 if s.has_header else None), cols
    return row


def _row_fn(typ: str) -> Callable[[Any, int], tuple[float | None, dict[str, float]]]:
    if typ == TWIST:
        return lambda m, t: (None, {'nu': m.linear.x, 'omega': m.angular.z})
    if typ == TWIST_STAMPED:
        return lambda m, t: (_stamp_s(m.header.stamp), {'nu': m.twist.linear.x, 'omega': m.twist.angular.z})
    if typ == JOINT_STATE:
        return lambda m, t: (_stamp_s(m.header.stamp), {
            'tau': _joint(m, 'tau', 0, 'position'), 's': _joint(m, 's', 1, 'position'),
            'tau_dot': _joint(m, 'tau', 0, 'velocity'), 's_dot': _joint(m, 's', 1, 'velocity')})
    if typ == VECTOR3_STAMPED:
        return lambda m, t: (_stamp_s(m.header.stamp), {'x': m.vector.x, 'y': m.vector.y, 'z': m.vector.z})
    if typ in POSE_TYPES:
        return _pose_row(typ, 'world')
    if typ == MULTI_DOF_TRAJECTORY:
        def ref(m: Any, t: int) -> tuple[float | None, dict[str, float]]:
            pt = m.points[0]
            tr = pt.transforms[0].translation
            vel = pt.velocities[0].linear if len(pt.velocities) else None
            acc = pt.accelerations[0].linear if len(pt.accelerations) else None
            nan = math.nan
            return _stamp_s(m.header.stamp), {
                'x': tr.x, 'y': tr.y,
                'vx': vel.x if vel else nan, 'vy': vel.y if vel else nan,
                'ax': acc.x if acc else nan, 'ay': acc.y if acc else nan,
                'time_from_start': _stamp_s(pt.time_from_start)}
        return ref
    if typ == BOOL:
        return lambda m, t: (None, {'data': float(bool(m.data))})
    if typ == CLOCK:
        return lambda m, t: (None, {'clock': _stamp_s(m.clock)})
    raise KeyError(typ)


SERIES_TYPES = (TWIST, TWIST_STAMPED, JOINT_STATE, VECTOR3_STAMPED, *POSE_TYPES,
                MULTI_DOF_TRAJECTORY, BOOL, CLOCK)


def read_series(bag: Bag, topic: str) -> Series:
    """Read a convoy topic into named columns.

    Twist/TwistStamped -> ``nu``, ``omega``; JointState (delay) -> ``tau``, ``s``,
    ``tau_dot``, ``s_dot`` (by joint name, else position/velocity [0], [1]);
    Vector3Stamped -> ``x``, ``y``, ``z``; PoseStamped/Pose2D/Odometry -> ``x``, ``y``,
    ``z``, ``yaw`` (+ ``nu``, ``omega`` for Odometry); MultiDOFJointTrajectory (reference)
    -> ``x``, ``y``, ``vx``, ``vy``, ``ax``, ``ay``, ``time_from_start``; Bool -> ``data``;
    Clock -> ``clock``.
    """
    typ = bag.require(topic, SERIES_TYPES)
    fn = _row_fn(typ)
    th: list[float] = []
    tr: list[float] = []
    cols: dict[str, list[float]] = {}
    for m in bag.messages([topic]):
        try:
            t_h, row = fn(m.msg, m.t_ns)
        except (AttributeError, IndexError) as err:
            raise BagError(f'a {typ} message on {topic} lacks a field the convoy needs ({_reason(err)})') from None
        th.append(math.nan if t_h is None else t_h)
        tr.append(m.t_ns * 1e-9)
        for k, v in row.items():
            cols.setdefault(k, []).append(float(v))
    if not cols:
        cols = {k: [] for k in fn_columns(typ)}
    return Series(topic, typ, np.array(th, dtype=float), np.array(tr, dtype=float),
                  {k: np.array(v, dtype=float) for k, v in cols.items()})


def fn_columns(typ: str) -> list[str]:
    """Column names ``read_series`` gives for a type (for empty topics)."""
    return {
        TWIST: ['nu', 'omega'], TWIST_STAMPED: ['nu', 'omega'],
        JOINT_STATE: ['tau', 's', 'tau_dot', 's_dot'], VECTOR3_STAMPED: ['x', 'y', 'z'],
        POSE_STAMPED: ['x', 'y', 'z', 'yaw'], POSE_2D: ['x', 'y', 'z', 'yaw'],
        ODOMETRY: ['x', 'y', 'z', 'yaw', 'nu', 'omega'],
        MULTI_DOF_TRAJECTORY: ['x', 'y', 'vx', 'vy', 'ax', 'ay', 'time_from_start'],
        BOOL: ['data'], CLOCK: ['clock'],
    }[typ]


# --------------------------------------------------------------------------- timed topics


@dataclass(frozen=True)
class Timed:
    """A topic with both of its times in integer nanoseconds (epoch stamps as floats keep
    only ~0.2 µs), its non-finite messages left out and counted."""

    topic: str
    msgtype: str
    recv_ns: np.ndarray               # bag receive time (the recorder's clock)
    stamp_ns: np.ndarray | None       # header stamp; None for a type without a header
    columns: dict[str, np.ndarray]
    rejected: int                     # messages with a NaN or inf value, left out

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.recv_ns)


def _timed(bag: Bag, topic: str, typ: str, row: Callable[[Any, int], tuple[int | None, tuple[float, ...]]],
           names: Sequence[str]) -> Timed:
    recv: list[int] = []
    stamps: list[int] = []
    vals: list[tuple[float, ...]] = []
    rejected = 0
    has_header = True
    for m in bag.messages([topic]):
        try:
            st, v = row(m.msg, m.t_ns)
        except (AttributeError, IndexError) as err:
            raise BagError(f'a {typ} message on {topic} lacks a field ({_reason(err)})') from None
        if not all(math.isfinite(a) for a in v):
            rejected += 1
            continue
        has_header = st is not None
        recv.append(m.t_ns)
        stamps.append(m.t_ns if st is None else st)
        vals.append(v)
    arr = np.array(vals, dtype=float).reshape(-1, len(names))
    return Timed(topic, typ, np.array(recv, dtype=np.int64),
                 np.array(stamps, dtype=np.int64) if has_header else None,
                 {k: arr[:, c] for c, k in enumerate(names)}, rejected)


def read_timed_poses(bag: Bag, topic: str, frame_id: str = 'world') -> Timed:
    """x, y, yaw of a PoseStamped, Pose2D (no header: ``stamp_ns`` None) or Odometry topic.
    A sample with a NaN/inf position or yaw, or a zero quaternion, is rejected and counted."""
    typ = bag.require(topic, POSE_TYPES)

    def row(msg: Any, t: int) -> tuple[int | None, tuple[float, ...]]:
        s = pose_sample(typ, msg, t, frame_id)
        return (s.stamp_ns if s.has_header else None), (s.position[0], s.position[1], s.yaw)

    return _timed(bag, topic, typ, row, ('x', 'y', 'yaw'))


def read_rates(bag: Bag, topic: str) -> Timed:
    """``omega`` (and ``nu``, NaN-free 0 for an IMU) of an Odometry, Imu, TwistStamped or
    Twist (no header) topic. Non-finite messages are rejected and counted."""
    typ = bag.require(topic, RATE_TYPES)

    def row(m: Any, t: int) -> tuple[int | None, tuple[float, ...]]:
        if typ == ODOMETRY:
            return stamp_ns(m.header.stamp), (float(m.twist.twist.angular.z), float(m.twist.twist.linear.x))
        if typ == IMU:
            return stamp_ns(m.header.stamp), (float(m.angular_velocity.z), 0.0)
        if typ == TWIST_STAMPED:
            return stamp_ns(m.header.stamp), (float(m.twist.angular.z), float(m.twist.linear.x))
        return None, (float(m.angular.z), float(m.linear.x))

    return _timed(bag, topic, typ, row, ('omega', 'nu'))
