"""A small MCAP writer for rosbag2 bags, with the record layout and chunk (de)compression.

Writing: Header (profile ``ros2``), Schema and Channel records in the data section,
messages in chunks (zstd, lz4 or uncompressed) followed by their MessageIndex
records, Metadata records, DataEnd, then the summary (schemas, channels,
statistics, chunk indexes, metadata indexes, summary offsets) and the Footer, with
CRCs of every chunk and of the summary. A chunk is closed when it reaches
``chunk_size`` bytes or has been open ``flush_interval`` seconds, and the file is
flushed to the operating system then, so a killed process loses at most the open
chunk.

Reading is :mod:`walkassist_ros.bag.chunks` (the messages of a finished file);
scanning a damaged or unfinished file record by record, past the damage, is
:mod:`walkassist_ros.bag.scan` (:mod:`walkassist_ros.bag.check` for a whole bag), and repairing
it :mod:`walkassist_ros.bag.recover`.
"""

from __future__ import annotations

import math
import os
import struct
import time
import zlib
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import BinaryIO

from .errors import ReaderError, WriterError

__all__ = ['MAGIC', 'Channel', 'McapWriter', 'Schema', 'compressor', 'decompress']

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA = 0x07, 0x08, 0x0B, 0x0C
OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0D, 0x0E, 0x0F

_REC = struct.Struct('<BQ')
_MSG = struct.Struct('<BQHIQQ')
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')


def _str(text: str) -> bytes:
    raw = text.encode('utf-8')
    return _U32.pack(len(raw)) + raw


def _map(items: Mapping[str, str]) -> bytes:
    body = b''.join(_str(k) + _str(v) for k, v in items.items())
    return _U32.pack(len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


def compressor(name: str) -> Callable[[bytes], bytes]:
    """The chunk compressor for ``name`` ('zstd', 'lz4' or '' for none)."""
    if name == 'zstd':
        import zstandard

        return zstandard.ZstdCompressor(level=1).compress
    if name == 'lz4':
        import lz4.frame

        return lz4.frame.compress  # type: ignore[no-any-return]
    if name == '':
        return bytes
    msg = f"unknown chunk compression {name!r} (use 'zstd', 'lz4' or '')"
    raise WriterError(msg)


def decompress(name: str, data: bytes, size: int) -> bytes:
    """Decompress a chunk's records; raise ReaderError when the data is damaged."""
    try:
        if name == '':
            return data
        if name == 'zstd':
            import zstandard

            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if name == 'lz4':
            import lz4.frame

            return lz4.frame.decompress(data)  # type: ignore[no-any-return]
    except Exception as err:  # zstandard.ZstdError, RuntimeError of lz4
        msg = f'damaged {name} chunk ({err})'
        raise ReaderError(msg) from None
    msg = f'unsupported chunk compression {name!r}'
    raise ReaderError(msg)


@dataclass
class Schema:
    """An MCAP schema: id, name (the ROS type), encoding (ros2msg) and the definition text."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class Channel:
    """An MCAP channel: id, topic, message encoding (cdr), schema id and metadata."""

    id: int
    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict[str, str] = field(default_factory=dict)


class McapWriter:
    """Writes one MCAP file (not thread-safe; the bag Writer serialises calls)."""

    def __init__(self, fh: BinaryIO, *, library: str, profile: str = 'ros2', compression: str = 'zstd',
                 chunk_size: int = 1 << 20, flush_interval: float = 1.0, fsync: bool = False) -> None:
        """Start the file on ``fh`` (binary, positioned at 0) with the header."""
        self._fh = fh
        self._compress = compressor(compression)
        self._compression = compression
        self._chunk_size = int(chunk_size)
        self._flush_interval = float(flush_interval)
        self._timed = math.isfinite(self._flush_interval)  # inf: chunks closed by size only
        self._fsync = fsync
        self._pos = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self.schema_count = 0
        self.channel_count = 0
        self.chunk_count = 0
        self.metadata_count = 0
        self.message_count = 0
        #: Messages per channel id in the closed chunks (all of them after :meth:`finish`).
        self.channel_counts: dict[int, int] = defaultdict(int)
        self.start_time = 0
        self.end_time = 0
        self._buf = bytearray()
        #: The open chunk's message index: channel id -> [log time, offset, log time, offset, ...].
        self._index: dict[int, list[int]] = defaultdict(list)
        self._chunk_start = 0
        self._chunk_end = 0
        self._opened = 0.0
        self._finished = False
        self._write(MAGIC + _record(OP_HEADER, _str(profile) + _str(library)))
        self._flush_os()

    def _write(self, data: bytes | bytearray) -> None:
        self._fh.write(data)
        self._pos += len(data)

    def _flush_os(self) -> None:
        self._fh.flush()
        if self._fsync:
            os.fsync(self._fh.fileno())

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a schema record (closing the open chunk first); return its id (from 1)."""
        self.flush()
        self.schema_count += 1
        rec = _record(OP_SCHEMA, _U16.pack(self.schema_count) + _str(name) + _str(encoding) + _U32.pack(len(data))
                      + data)
        self._schemas.append(rec)
        self._write(rec)
        self._flush_os()
        return self.schema_count

    def add_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str]) -> int:
        """Write a channel record (closing the open chunk first); return its id (from 1)."""
        self.flush()
        self.channel_count += 1
        rec = _record(OP_CHANNEL, _U16.pack(self.channel_count) + _U16.pack(schema_id) + _str(topic)
                      + _str(message_encoding) + _map(metadata))
        self._channels.append(rec)
        self._write(rec)
        self._flush_os()
        return self.channel_count

    def _span(self, log_time: int) -> bytearray:
        """The open chunk's buffer, its time span widened to ``log_time`` [ns] (opened now if empty)."""
        buf = self._buf
        if not buf:
            self._opened = time.monotonic()
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        return buf

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """Add a message to the open chunk; close the chunk when it is full or old enough."""
        buf = self._span(log_time)
        index = self._index[channel_id]
        index.append(log_time)
        index.append(len(buf))
        buf += _MSG.pack(OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        self.message_count += 1
        if len(buf) >= self._chunk_size or (self._timed and time.monotonic() - self._opened >= self._flush_interval):
            self.flush()

    def add_messages(self, channel_ids: Sequence[int], log_time: int, datas: Sequence[bytes]) -> None:
        """Messages of one log time (their publish time too), ``datas[i]`` on ``channel_ids[i]``.

        The records :meth:`add_message` would write for each in turn (the chunk closed where it
        would close it), with the lookups done once.
        """
        if len(datas) != len(channel_ids):
            msg = f'{len(datas)} messages for {len(channel_ids)} channels'
            raise WriterError(msg)
        if self._timed:
            for channel_id, data in zip(channel_ids, datas):
                self.add_message(channel_id, log_time, data, log_time)
            return
        buf, index = self._span(log_time), self._index
        head, size = _MSG.pack, self._chunk_size
        self.message_count += len(datas)
        for channel_id, data in zip(channel_ids, datas):
            pairs = index[channel_id]
            pairs.append(log_time)
            pairs.append(len(buf))
            buf += head(OP_MESSAGE, 22 + len(data), channel_id, 0, log_time, log_time)
            buf += data
            if len(buf) >= size:
                self.flush()
                buf, index = self._buf, self._index
                # the next chunk opens here (set again by the next message if none of these follows)
                self._opened = time.monotonic()
                self._chunk_start = self._chunk_end = log_time

    def time_range(self) -> tuple[int, int]:
        """(first, last) log time written so far, the open chunk included; (0, 0) before any message."""
        if not self.message_count:
            return 0, 0
        if not self._buf:
            return self.start_time, self.end_time
        if not self.chunk_count:
            return self._chunk_start, self._chunk_end
        return min(self.start_time, self._chunk_start), max(self.end_time, self._chunk_end)

    def due(self) -> bool:
        """True if the open chunk has been open for ``flush_interval`` or more."""
        return bool(self._buf) and time.monotonic() - self._opened >= self._flush_interval

    def flush(self) -> None:
        """Close the open chunk (if any): write it and its message indexes, flush to the OS."""
        if not self._buf:
            return
        raw = self._buf  # (compressed and checked as it is: no copy)
        self._buf = bytearray()
        data = self._compress(raw)
        comp = _str(self._compression)
        body = (_U64.pack(self._chunk_start) + _U64.pack(self._chunk_end) + _U64.pack(len(raw))
                + _U32.pack(zlib.crc32(raw)) + comp + _U64.pack(len(data)))
        chunk_offset = self._pos
        head = _REC.pack(OP_CHUNK, len(body) + len(data))
        self._write(head + body)
        self._write(data)
        chunk_length = self._pos - chunk_offset
        offsets = bytearray()
        index_start = self._pos
        out = bytearray()
        for channel_id in sorted(self._index):
            pairs = self._index[channel_id]
            offsets += _U16.pack(channel_id) + _U64.pack(index_start + len(out))
            out += _record(OP_MESSAGE_INDEX, _U16.pack(channel_id) + _U32.pack(8 * len(pairs))
                           + struct.pack(f'<{len(pairs)}Q', *pairs))
            self.channel_counts[channel_id] += len(pairs) // 2
        self._write(out)
        self._index = defaultdict(list)
        if self.chunk_count == 0:
            self.start_time, self.end_time = self._chunk_start, self._chunk_end
        else:
            self.start_time = min(self.start_time, self._chunk_start)
            self.end_time = max(self.end_time, self._chunk_end)
        self.chunk_count += 1
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, (
            _U64.pack(self._chunk_start) + _U64.pack(self._chunk_end) + _U64.pack(chunk_offset)
            + _U64.pack(chunk_length) + _U32.pack(len(offsets)) + bytes(offsets) + _U64.pack(len(out))
            + comp + _U64.pack(len(data)) + _U64.pack(len(raw)))))
        self._flush_os()

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Write a metadata record (closing the open chunk first)."""
        self.flush()
        offset = self._pos
        rec = _record(OP_METADATA, _str(name) + _map(values))
        self._write(rec)
        self.metadata_count += 1
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, _U64.pack(offset) + _U64.pack(len(rec)) + _str(name)))
        self._flush_os()

    def finish(self) -> None:
        """Close the open chunk, write DataEnd, the summary and the footer; flush (the caller closes ``fh``)."""
        if self._finished:
            return
        self.flush()
        self._write(_record(OP_DATA_END, _U32.pack(0)))
        summary_start = self._pos
        summary = bytearray()
        offsets = bytearray()

        def group(op: int, records: list[bytes]) -> None:
            if not records:
                return
            start = summary_start + len(summary)
            for rec in records:
                summary.extend(rec)
            offsets.extend(_record(OP_SUMMARY_OFFSET, bytes([op]) + _U64.pack(start)
                                   + _U64.pack(summary_start + len(summary) - start)))

        counts = b''.join(_U16.pack(k) + _U64.pack(v) for k, v in sorted(self.channel_counts.items()))
        stats = _record(OP_STATISTICS, (
            _U64.pack(self.message_count) + _U16.pack(self.schema_count) + _U32.pack(self.channel_count)
            + _U32.pack(0) + _U32.pack(self.metadata_count) + _U32.pack(self.chunk_count)
            + _U64.pack(self.start_time if self.message_count else 0)
            + _U64.pack(self.end_time if self.message_count else 0) + _U32.pack(len(counts)) + counts))
        group(OP_SCHEMA, self._schemas)
        group(OP_CHANNEL, self._channels)
        group(OP_STATISTICS, [stats])
        group(OP_CHUNK_INDEX, self._chunk_indexes)
        group(OP_METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = _REC.pack(OP_FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(bytes(summary) + footer_head + _U32.pack(crc) + MAGIC)
        self._finished = True
        self._flush_os()
