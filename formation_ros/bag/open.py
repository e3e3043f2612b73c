"""Open the bags labs have: rosbag2 (MCAP or sqlite3), bare MCAP files, ROS 1 ``.bag``.

No rclpy here. Everything goes through :func:`open_bag`, which tells the format from the
path and the first bytes and returns a :class:`Bag`:

* complete bags are read with ``rosbags``' ``AnyReader``;
* an MCAP file whose summary and footer are missing (a recording that was killed) is
  salvaged (:mod:`.salvage`) and its messages are served like any other bag's, with a
  warning in :attr:`Bag.warnings`.

:mod:`.decode` turns a topic's messages into arrays. Bad input raises
:class:`~formation_ros.bag.errors.BagError` with a one-line message.
"""

from __future__ import annotations

import heapq
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

from .errors import BagError, reason
from .salvage import MCAP_MAGIC, SalvagedSource, has_mcap_footer

ROS1_MAGIC = b'#ROSBAG V2.0\n'
SQLITE_MAGIC = b'SQLite format 3\x00'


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
            raise BagError(f'cannot read {label}: {reason(err)}') from None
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
            raise BagError(f'cannot read {self.label}: {reason(err)}') from None

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:  # closing a reader that failed half-way must not mask the error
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
        return any(isinstance(s, SalvagedSource) for s in self._sources)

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
            src = SalvagedSource(f)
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
