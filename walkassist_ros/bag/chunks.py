"""MCAP messages straight from the chunks, in log-time order: the one read path of our bags.

The mcap library's reader parses every record into objects and orders them with a Python
heap; this reads each chunk once (decompressed, its CRC checked), takes the message records
of the wanted channels with one ``struct`` call each and sorts only where a chunk is out of
order. Chunks are taken in order of their first log time; what is older than the next
chunk's first message is final, so overlapping chunks merge correctly. Among equal log
times the order is the file's, as the mcap library gives it (a test holds the two streams
equal). The summary (schemas, channels, chunk indexes, statistics) is read with the mcap
library.
"""

from __future__ import annotations

import bisect
import operator
import struct
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

from .errors import ReaderError
from .storage_mcap import decompress

__all__ = ['BagMessage', 'chunk_batches', 'chunk_messages']

_CHUNK_HEAD = struct.Struct('<QQQII')  # message start, end, uncompressed size, crc, compression name length
_MSG_HEAD = struct.Struct('<BQHIQQ')  # op, record length, channel, sequence, log time, publish time
_OP_LEN = struct.Struct('<BQ')  # op, record length
_OP_MESSAGE = 0x05
_LOG_TIME = operator.attrgetter('log_time_ns')
_HINT = '; `walkassist bag check` names the damage, `walkassist bag recover` keeps every intact chunk'


class BagMessage(NamedTuple):
    """One recorded message: topic, type (pkg/msg/Type), log time (ns), serialized CDR data (a named tuple)."""

    topic: str
    type: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int = 0


def _chunk_records(fh: BinaryIO, path: Path, ci: Any) -> bytes:
    """The decompressed records of the chunk that ``ci`` (an mcap ChunkIndex) indexes, CRC checked."""
    fh.seek(ci.chunk_start_offset + 9)
    raw = fh.read(ci.chunk_length - 9)
    try:
        _, _, size, crc, nlen = _CHUNK_HEAD.unpack_from(raw, 0)
        name = raw[32:32 + nlen].decode()
        (rlen,) = struct.unpack_from('<Q', raw, 32 + nlen)
        body = raw[40 + nlen:40 + nlen + rlen]
    except (struct.error, UnicodeDecodeError):
        msg = f'{path}: corrupt data (a damaged chunk header at offset {ci.chunk_start_offset})' + _HINT
        raise ReaderError(msg) from None
    if len(body) != rlen:
        msg = f'{path}: corrupt data (the chunk at offset {ci.chunk_start_offset} is cut short)' + _HINT
        raise ReaderError(msg)
    try:
        data = decompress(name, body, size)
    except ReaderError as err:
        msg = f'{path}: corrupt data (chunk at offset {ci.chunk_start_offset}: {err})' + _HINT
        raise ReaderError(msg) from None
    if crc and zlib.crc32(data) != crc:
        msg = f'{path}: corrupt data (a chunk fails its CRC, offset {ci.chunk_start_offset})' + _HINT
        raise ReaderError(msg)
    return data


def _past_end(path: Path, ci: Any) -> str:
    return f'{path}: corrupt data (a record runs past the end of the chunk at offset {ci.chunk_start_offset})' + _HINT


def chunk_messages(fh: BinaryIO, path: Path, summary: Any, channels: Mapping[int, tuple[str, str]],
                   start_ns: int | None = None, end_ns: int | None = None) -> Iterator[BagMessage]:
    """Messages of ``channels`` (id -> (topic, type)) with log time in [start_ns, end_ns), in log-time order.

    ``summary`` is the file's mcap Summary. Raises ReaderError on damaged chunks and when the
    file holds messages of these channels outside chunks (the statistics count more than the
    chunks hold, checked when no time range is given): a caller may then read with the mcap
    library instead.
    """
    for batch in chunk_batches(fh, path, summary, channels, start_ns, end_ns):
        yield from batch


def _take(data: bytes, channels: Mapping[int, tuple[str, str]], pending: list[BagMessage], lo: int,
          hi: int) -> tuple[int, bool, int]:
    """Append the messages of ``channels`` with log time in [lo, hi) in chunk records ``data`` to ``pending``.

    Returns (end offset, in order, messages of ``channels`` in the chunk, in the range or not).
    Raises struct.error on a record that runs past the end of ``data``.
    """
    head = _MSG_HEAD.unpack_from
    oplen = _OP_LEN.unpack_from
    new = tuple.__new__  # BagMessage(...) without its Python-level __new__
    append = pending.append
    channel = channels.get
    ordered = True
    last = -1
    counter = 0
    p, end = 0, len(data)
    while p < end:
        if data[p] == 0x05:  # _OP_MESSAGE
            _, length, cid, _, log_time, pub = head(data, p)
            topic = channel(cid)
            if topic is not None:
                counter += 1
                if lo <= log_time < hi:
                    if log_time < last:
                        ordered = False
                    last = log_time
                    append(new(BagMessage, (topic[0], topic[1], log_time, data[p + 31:p + 9 + length], pub)))
        else:
            _, length = oplen(data, p)
        p += 9 + length
    return p, ordered, counter


def chunk_batches(fh: BinaryIO, path: Path, summary: Any, channels: Mapping[int, tuple[str, str]],
                  start_ns: int | None = None, end_ns: int | None = None) -> Iterator[list[BagMessage]]:
    """:func:`chunk_messages` in lists (in order, each non-empty): what is final after each chunk read.

    The same messages and errors at the same points of the stream, for a loop that takes
    them a list at a time (the replay's).
    """
    whole = start_ns is None and end_ns is None
    lo = -1 if start_ns is None else start_ns
    hi = 1 << 64 if end_ns is None else end_ns
    pending: list[BagMessage] = []
    counter = 0
    for ci in sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)):
        if ci.message_end_time < lo or ci.message_start_time >= hi:
            continue
        if not any(cid in ci.message_index_offsets for cid in channels):
            continue
        if pending and pending[0].log_time_ns < ci.message_start_time:
            k = bisect.bisect_left(pending, ci.message_start_time, key=_LOG_TIME)
            yield pending[:k]
            del pending[:k]
        data = _chunk_records(fh, path, ci)
        ordered = not pending or pending[-1].log_time_ns <= ci.message_start_time
        try:
            end, in_order, n = _take(data, channels, pending, lo, hi)
            counter += n
        except struct.error:
            raise ReaderError(_past_end(path, ci)) from None
        if end != len(data):
            raise ReaderError(_past_end(path, ci))
        if not (ordered and in_order):
            pending.sort(key=_LOG_TIME)
    if pending:
        yield pending
    stats = summary.statistics
    if whole and stats is not None:
        expected = sum(stats.channel_message_counts.get(cid, 0) for cid in channels)
        if counter != expected:
            msg = f'{path}: {expected - counter} messages outside chunks or unindexed'
            raise ReaderError(msg)
