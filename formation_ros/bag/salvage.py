"""MCAP salvage: read a killed recording's file (no summary, no footer) record by record.

A recording killed mid-write leaves an MCAP file that ends inside a record, or between
records with no summary and no footer. Every outer record declares its length, so the
last complete one is found without trusting anything after it, and only complete records
are parsed (with the ``mcap`` library's record classes): a half-written message is never
served. ``writer.recover`` turns such a file into a complete bag.
"""

from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

from .errors import BagError, reason

MCAP_MAGIC = b'\x89MCAP0\r\n'

# MCAP opcodes (https://mcap.dev/spec): the records a data section may hold.
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_LAST_DEFINED = 0x0F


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

    Raises BagError for a file that is not MCAP, or whose records are corrupt (an
    undefined opcode, a chunk that does not decode).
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
        body = ReadDataStream(io.BytesIO(data[pos + 9:end]))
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
                f'{path} is corrupt: MCAP record {opcode:#04x} at byte {pos} does not decode ({reason(err)})'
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


class SalvagedSource:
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
            raise BagError(f'{path} is corrupt: its message definitions do not parse ({reason(err)})') from None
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
                raise BagError(f'{self.label} is corrupt: a {msgtype} message on {topic} does not decode ({reason(err)})') from None
            yield t_ns, topic, msgtype, msg

    def close(self) -> None:
        pass
