"""Write rosbag2 bags (a folder: ``metadata.yaml`` + one ``.mcap``, CDR) that survive a kill.

No rclpy here (rclpy messages are serialized through a lazy import only when given one).

Why this design (docs/bags.md; test/test_bag_kill.py checks it):

* ``rosbags``' MCAP writer keeps the open chunk in memory until it reaches 1 MiB, and only
  writes the summary, footer and ``metadata.yaml`` at ``close()``. A SIGKILL would lose the
  open chunk and leave a folder no tool recognises.
* So :class:`BagWriter` closes the open chunk itself every ``flush_period`` seconds (and
  whenever it passes ``chunk_bytes``), flushes the file and ``fsync``s it, then rewrites
  ``metadata.yaml`` atomically (write temp, ``os.replace``). ``metadata.yaml`` is written at
  open, too. After a SIGKILL the folder holds a valid metadata.yaml and an MCAP file made of
  complete chunks up to the last flush (plus, at worst, one partial record after it).
* :func:`formation_ros.bag.open.open_bag` reads such a file record by record up to its
  truncation point, and :func:`recover` rewrites it into a complete MCAP (summary, footer,
  indexes) with a matching ``metadata.yaml``, so ``ros2 bag info`` / ``play`` and Foxglove
  open it. The original file is kept as ``<name>.mcap.truncated`` unless told otherwise.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from dataclasses import dataclass
from io import StringIO
from pathlib import Path
from typing import Any, Sequence

from .errors import BagError

DEFAULT_FLUSH_PERIOD_S = 0.5
DEFAULT_CHUNK_BYTES = 256 * 1024


def _default_typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _dump_yaml(obj: Any) -> str:
    from ruamel.yaml import YAML

    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    out = StringIO()
    yaml.dump(obj, out)
    return out.getvalue()


def _atomic_write(path: Path, text: str, fsync: bool) -> None:
    tmp = path.with_name(path.name + '.tmp')
    with tmp.open('w', encoding='utf8') as fh:
        fh.write(text)
        fh.flush()
        if fsync:
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def metadata_dict(
    *,
    mcap_name: str,
    topics: Sequence[tuple[str, str, str, list[Any]]],  # name, type, rihs01, qos list
    counts: Sequence[int],
    start_ns: int,
    end_ns: int,
    custom_data: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The rosbag2 version-9 ``metadata.yaml`` content, laid out as rosbags writes it."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    count = int(sum(counts))
    start = int(start_ns) if count else 0
    duration = max(0, int(end_ns) - int(start_ns)) if count else 0
    return {
        'rosbag2_bagfile_information': {
            'version': 9,
            'storage_identifier': 'mcap',
            'relative_file_paths': [mcap_name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': name,
                        'type': typ,
                        'serialization_format': 'cdr',
                        'offered_qos_profiles': dump_qos_v9(list(qos)),
                        'type_description_hash': rihs,
                    },
                    'message_count': int(n),
                }
                for (name, typ, rihs, qos), n in zip(topics, counts)
            ],
            'compression_format': '',
            'compression_mode': '',
            'files': [
                {
                    'path': mcap_name,
                    'starting_time': {'nanoseconds_since_epoch': start},
                    'duration': {'nanoseconds': duration},
                    'message_count': count,
                }
            ],
            'custom_data': dict(custom_data) if custom_data else None,
            'ros_distro': 'rosbags',
        }
    }


class BagWriter:
    """A rosbag2 MCAP bag that is readable after a kill up to its last flush.

    ``write()`` accepts raw CDR bytes (what an rclpy ``raw=True`` subscription gives), a
    rosbags message object, or an rclpy message. Thread safe. Use as a context manager or
    call :meth:`close`; ``close`` is idempotent.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_period: float = DEFAULT_FLUSH_PERIOD_S,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        fsync: bool = True,
        typestore: Any = None,
        custom_data: dict[str, str] | None = None,
        compression: str = 'zstd',
    ) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already: a bag is never overwritten')
        if not self.path.parent.is_dir():
            raise BagError(f'cannot create {self.path}: folder {self.path.parent} does not exist')
        self.flush_period = float(flush_period)
        self.chunk_bytes = int(chunk_bytes)
        self.fsync = bool(fsync)
        self.typestore = typestore or _default_typestore()
        self.custom_data = dict(custom_data or {})
        self._lock = threading.RLock()
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        # MCAP chunk compression ('zstd', the default, or '' for none): transparent to every
        # MCAP reader (ros2 bag, Foxglove, rosbags, mcap); metadata.yaml says no
        # compression, as rosbag2 does for storage-level compression. A 20 s convoy run:
        # 2.6 MB uncompressed (many small chunks: one per flush).
        if compression not in ('', 'zstd'):
            raise BagError(f'compression {compression!r}: want zstd or none')
        if compression:
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for k, v in self.custom_data.items():
            self._w.set_custom_data(k, v)
        try:
            self._w.open()
        except Exception as err:
            raise BagError(f'cannot create {self.path}: {err}') from None
        self._conns: dict[str, Any] = {}
        self._pending = 0
        self._flushed_count = 0
        self._closed = False
        self._last_flush = time.monotonic()
        self._write_metadata()

    # ---------------------------------------------------------------- properties

    @property
    def mcap_path(self) -> Path:
        return self.path / f'{self.path.name}.mcap'

    @property
    def flushed_count(self) -> int:
        """Messages that are on disk (fsynced) and in metadata.yaml."""
        return self._flushed_count

    @property
    def topics(self) -> dict[str, str]:
        return {name: c.msgtype for name, c in self._conns.items()}

    # ---------------------------------------------------------------- writing

    def add_topic(self, name: str, msgtype: str, *, qos: Sequence[Any] = ()) -> None:
        """Register a topic (once); ``msgtype`` like ``geometry_msgs/msg/PoseStamped``."""
        with self._lock:
            self._check_open()
            if name in self._conns:
                if self._conns[name].msgtype != msgtype:
                    raise BagError(f'topic {name} is already in the bag as {self._conns[name].msgtype}, not {msgtype}')
                return
            if msgtype not in self.typestore.types:
                raise BagError(f'unknown message type {msgtype} for topic {name}')
            self._conns[name] = self._w.add_connection(
                name, msgtype, typestore=self.typestore, offered_qos_profiles=list(qos)
            )

    def _serialize(self, conn: Any, msg: Any) -> bytes | memoryview:
        if isinstance(msg, (bytes, bytearray, memoryview)):
            return msg
        if hasattr(msg, '__msgtype__'):  # a rosbags message object
            if msg.__msgtype__ != conn.msgtype:
                raise BagError(f'topic {conn.topic} takes {conn.msgtype}, got a {msg.__msgtype__}')
            return self.typestore.serialize_cdr(msg, conn.msgtype)
        if hasattr(type(msg), 'get_fields_and_field_types'):  # an rclpy message
            import importlib

            serialize_message = importlib.import_module('rclpy.serialization').serialize_message
            return serialize_message(msg)
        raise BagError(f'cannot write a {type(msg).__name__} to {conn.topic}: give bytes, a rosbags or an rclpy message')

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Write one message with receive time ``t_ns`` [ns]; flushes when one is due."""
        with self._lock:
            self._check_open()
            conn = self._conns.get(topic)
            if conn is None:
                raise BagError(f'topic {topic} was not added to {self.path}; added: {", ".join(sorted(self._conns)) or "none"}')
            self._w.write(conn, int(t_ns), self._serialize(conn, msg))
            self._pending += 1
            if self._due() or self._w.storage.chunk.bio.tell() >= self.chunk_bytes:
                self._flush_locked()

    def _due(self) -> bool:
        return time.monotonic() - self._last_flush >= self.flush_period

    def flush_if_due(self) -> bool:
        """Flush if ``flush_period`` has passed since the last flush (for a timer)."""
        with self._lock:
            if self._closed or not self._due():
                return False
            self._flush_locked()
            return True

    def flush(self) -> None:
        """Put every message written so far on disk, readable after a kill."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def _flush_locked(self) -> None:
        storage = self._w.storage
        if storage.chunk.msgs:  # only chunks holding messages (schemas ride along)
            storage.close_chunk()
        storage.bio.flush()
        if self.fsync:
            os.fsync(storage.bio.fileno())
        self._flushed_count += self._pending
        self._pending = 0
        self._write_metadata()
        self._last_flush = time.monotonic()

    def _write_metadata(self) -> None:
        w = self._w
        conns = list(self._conns.values())
        meta = metadata_dict(
            mcap_name=f'{self.path.name}.mcap',
            topics=[(c.topic, c.msgtype, c.digest, c.ext.offered_qos_profiles) for c in conns],
            counts=[w.counts[c.id] for c in conns],
            start_ns=w.min_timestamp,
            end_ns=w.max_timestamp,
            custom_data=self.custom_data,
        )
        _atomic_write(w.metapath, _dump_yaml(meta), self.fsync)

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.path} is closed')

    def close(self) -> None:
        """Write the MCAP summary and footer and the final metadata.yaml."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._w.close()
            self._flushed_count += self._pending
            self._pending = 0

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # even on an exception: what was written is kept


# --------------------------------------------------------------------------- recover


@dataclass(frozen=True)
class RecoverResult:
    """What :func:`recover` did."""

    path: Path
    action: str  # 'complete' (nothing to do), 'metadata' (rebuilt metadata.yaml), 'rewritten'
    message_count: int
    kept: Path | None  # the original truncated file, if kept


def recover(path: str | os.PathLike[str], *, keep_original: bool = True) -> RecoverResult:
    """Make a killed recording a complete rosbag2 bag.

    The truncated MCAP is read up to its last complete record and written again, with
    rosbags' writer, as a complete MCAP (same messages, times, types and QoS) under the
    same file name, and ``metadata.yaml`` is rebuilt to match. A bag that is already
    complete is left as it is (only a missing ``metadata.yaml`` is rebuilt).
    """
    from .salvage import has_mcap_footer, salvage_mcap, typestore_from_schemas

    folder = Path(path)
    if folder.is_file() and folder.suffix == '.mcap':
        folder = folder.parent
    if not folder.is_dir():
        raise BagError(f'{folder} is not a bag folder')
    mcaps = sorted(folder.glob('*.mcap'))
    if len(mcaps) != 1:
        raise BagError(f'{folder}: recover handles a folder with exactly one .mcap file, found {len(mcaps)}')
    mcap = mcaps[0]
    if has_mcap_footer(mcap):
        if (folder / 'metadata.yaml').exists():
            from .open import open_bag

            with open_bag(folder) as bag:
                n = sum(bag.counts.values())
            return RecoverResult(folder, 'complete', n, None)
        salvage = salvage_mcap(mcap)
        _write_meta_from_salvage(folder, mcap.name, salvage)
        return RecoverResult(folder, 'metadata', len(salvage.messages), None)

    salvage = salvage_mcap(mcap)
    if not salvage.messages:
        raise BagError(f'{mcap} holds no complete message: nothing to recover')
    store = typestore_from_schemas(salvage.schemas.values())
    from rosbags.rosbag2 import StoragePlugin, Writer
    work = folder.parent / f'.{folder.name}.recover'
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    try:
        inner = work / mcap.stem  # rosbags names the file <folder>.mcap: keep the original name
        with Writer(inner, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {}
            for cid, ch in sorted(salvage.channels.items()):
                schema = salvage.schemas[ch.schema_id]
                conns[cid] = w.add_connection(
                    ch.topic,
                    schema.name,
                    msgdef=bytes(schema.data).decode('utf-8'),
                    rihs01=store.hash_rihs01(schema.name),
                    offered_qos_profiles=_channel_qos(ch.metadata),
                )
            for t_ns, _, cid, data in salvage.messages:
                w.write(conns[cid], t_ns, data)
        new_mcap = inner / f'{mcap.stem}.mcap'
        kept = None
        if keep_original:
            kept = mcap.with_name(mcap.name + '.truncated')
            os.replace(mcap, kept)
        os.replace(new_mcap, mcap)
        os.replace(inner / 'metadata.yaml', folder / 'metadata.yaml')
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return RecoverResult(folder, 'rewritten', len(salvage.messages), kept)


def _channel_qos(meta: dict[str, str]) -> list[Any]:
    """The offered QoS profiles stored in an MCAP channel's metadata (rosbag2 convention)."""
    from rosbags.rosbag2.metadata import parse_qos

    text = meta.get('offered_qos_profiles', '')
    return parse_qos(text) if text.strip() else []


def _write_meta_from_salvage(folder: Path, mcap_name: str, salvage: Any) -> None:
    from .salvage import typestore_from_schemas

    store = typestore_from_schemas(salvage.schemas.values())
    order = sorted(salvage.channels)
    counts = {cid: 0 for cid in order}
    for _, _, cid, _ in salvage.messages:
        counts[cid] += 1
    topics = []
    for cid in order:
        ch = salvage.channels[cid]
        typ = salvage.schemas[ch.schema_id].name
        topics.append((ch.topic, typ, store.hash_rihs01(typ), _channel_qos(ch.metadata)))
    times = [m[0] for m in salvage.messages]
    meta = metadata_dict(
        mcap_name=mcap_name,
        topics=topics,
        counts=[counts[c] for c in order],
        start_ns=min(times) if times else 0,
        end_ns=max(times) if times else 0,
    )
    _atomic_write(folder / 'metadata.yaml', _dump_yaml(meta), True)
