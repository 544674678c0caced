"""Read every record of a bag's MCAP file, say what is damaged: the engine of ``bag check`` and ``bag recover``.

:func:`scan_file` walks the data section record by record from the header and does
not trust any one field:

- A chunk is intact when its records decompress, their CRC (the chunk's
  ``uncompressed_crc``) matches and they parse to the end. Its two redundant
  lengths (the record length and the chunk's ``compressed_size``) are both tried:
  when one of them is damaged, the other one that yields an intact chunk is used.
- A damaged chunk whose lengths agree is skipped whole (its extent is known); the
  message index records that follow it say which messages it held (channel, count,
  log times).
- Any other damaged record (a length that runs past the file, an unknown opcode,
  fields that do not fit) starts a resynchronisation: the next byte offset at which
  a record parses whole *and* is followed by a plausible record header (or the end
  of the data) is where reading goes on. The chunk indexes of the summary, when it
  survives, are candidates too, so every chunk the summary lists is tried.
- The summary (after DataEnd, located by the footer) is checked against what the
  data section holds: its CRC, the schemas and channels, the statistics, every
  chunk index (offset, length, times, sizes, compression, message index offsets).

Every finding is a :class:`Problem` (byte offset and what is wrong). Offsets are
bytes from the start of the file; times are log times in integer nanoseconds.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ReaderError
from .storage_mcap import (
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_STATISTICS,
    OP_SUMMARY_OFFSET,
    Channel,
    Schema,
)

__all__ = ['ChunkInfo', 'FileScan', 'Problem', 'SummaryInfo', 'scan_file']

OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x09, 0x0A
_SUMMARY_OPS = frozenset({OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA_INDEX,
                          OP_SUMMARY_OFFSET, OP_FOOTER})
_KNOWN_OPS = frozenset(range(0x01, 0x10))
_COMPRESSIONS = ('', 'zstd', 'lz4')
_REC = struct.Struct('<BQ')
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_MSG_BODY = struct.Struct('<HIQQ')
_FOOTER_LEN = 9 + 20  # op, length, summary start, summary offset start, crc
#: A chunk's fields before its compression name: start, end, uncompressed size, crc, name length.
_CHUNK_FIELDS = struct.Struct('<QQQII')
#: At most this many bytes are decompressed from one chunk (a damaged size field cannot exhaust memory).
_MAX_CHUNK = 1 << 31


class _Bad(Exception):
    """A record's fields do not fit its body (internal)."""


@dataclass
class Problem:
    """One finding: the byte offset in the file (-1 when it concerns no one place) and what is wrong."""

    offset: int
    what: str

    def __str__(self) -> str:
        """``byte N: what`` (or just ``what``)."""
        return f'byte {self.offset}: {self.what}' if self.offset >= 0 else self.what


@dataclass
class ChunkInfo:
    """A chunk (or an unreadable stretch where one was) of the data section."""

    offset: int
    #: Offset just past the record (-1 if unknown).
    end: int
    start_ns: int = 0
    end_ns: int = 0
    compression: str = ''
    intact: bool = False
    #: Messages read from it (intact chunks).
    messages: int = 0
    problem: str = ''
    #: (log time, offset in the decompressed records) of each message, by channel id, as read (intact chunks).
    read: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    #: The same from the message index records that follow the chunk (those that survived), by channel id.
    indexed: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    #: Offsets of those message index records, by channel id.
    index_offsets: dict[int, int] = field(default_factory=dict)
    #: Bytes of the message index records that follow it.
    index_length: int = 0
    #: The chunk's own fields as stored (for the comparison with its chunk index).
    compressed_size: int = 0
    uncompressed_size: int = 0
    #: True when the times above come from the chunk's fields or its chunk index (False: not known).
    times_known: bool = False
    #: False for an unreadable stretch that, by the summary's chunk indexes, held no chunk.
    maybe_chunk: bool = True


@dataclass
class SummaryInfo:
    """The summary section as found (each part None or empty when missing or unreadable)."""

    start: int
    crc_ok: bool
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    #: (message count, schema count, channel count, attachment count, metadata count, chunk count,
    #: start ns, end ns, {channel id: count}) of the statistics record.
    statistics: tuple[int, int, int, int, int, int, int, int, dict[int, int]] | None = None
    #: (start ns, end ns, offset, length, {channel: message index offset}, message index length,
    #: compression, compressed size, uncompressed size) of each chunk index.
    chunk_indexes: list[tuple[int, int, int, int, dict[int, int], int, str, int, int]] = field(default_factory=list)
    #: (offset, length, name) of each metadata index.
    metadata_indexes: list[tuple[int, int, str]] = field(default_factory=list)


@dataclass
class FileScan:
    """Everything :func:`scan_file` found in one MCAP file."""

    path: Path
    size: int = 0
    profile: str = ''
    library: str = ''
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    #: (channel id, sequence, log time, publish time, data) of every message read, in file order.
    messages: list[tuple[int, int, int, int, bytes]] = field(default_factory=list)
    #: (name, values) of each metadata record read.
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    chunks: list[ChunkInfo] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    #: Offset of the DataEnd record (-1: none found), and its data section CRC.
    data_end: int = -1
    data_crc: int = 0
    #: True if the file ends with a footer and the closing magic.
    footer: bool = False
    summary: SummaryInfo | None = None
    #: Attachments seen (not copied by recover).
    attachments: int = 0
    #: (start, end) byte ranges that could not be read.
    unreadable: list[tuple[int, int]] = field(default_factory=list)
    #: True when the file ends inside a record or without DataEnd (a writer that did not finish).
    unfinished: bool = False

    @property
    def healthy(self) -> bool:
        """No problem found."""
        return not self.problems

    def channel_counts(self) -> dict[int, int]:
        """Messages read per channel id."""
        out: dict[int, int] = {}
        for cid, *_ in self.messages:
            out[cid] = out.get(cid, 0) + 1
        return out


# -------------------------------------------------------------------------------------------------
# Field readers that raise _Bad
# -------------------------------------------------------------------------------------------------

class _Cur:
    __slots__ = ('data', 'end', 'pos')

    def __init__(self, data: memoryview, pos: int, end: int) -> None:
        self.data, self.pos, self.end = data, pos, end

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > self.end:
            raise _Bad
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int(_U16.unpack(self.take(2))[0])

    def u32(self) -> int:
        return int(_U32.unpack(self.take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack(self.take(8))[0])

    def string(self) -> str:
        try:
            return str(self.take(self.u32()), 'utf-8')
        except UnicodeDecodeError:
            raise _Bad from None

    def mapping(self) -> dict[str, str]:
        n = self.u32()
        stop = self.pos + n
        if stop > self.end:
            raise _Bad
        out: dict[str, str] = {}
        while self.pos < stop:
            key = self.string()
            out[key] = self.string()
        if self.pos != stop:
            raise _Bad
        return out

    def done(self) -> None:
        if self.pos != self.end:
            raise _Bad


def _schema(c: _Cur) -> Schema:
    sid = c.u16()
    name, enc = c.string(), c.string()
    data = bytes(c.take(c.u32()))
    c.done()
    if sid == 0:
        raise _Bad
    return Schema(sid, name, enc, data)


def _channel(c: _Cur) -> Channel:
    cid, sid = c.u16(), c.u16()
    topic, enc = c.string(), c.string()
    meta = c.mapping()
    c.done()
    return Channel(cid, topic, enc, sid, meta)


def _message_index(c: _Cur) -> tuple[int, list[tuple[int, int]]]:
    cid = c.u16()
    n = c.u32()
    if n % 16:
        raise _Bad
    raw = c.take(n)
    c.done()
    return cid, [(int(a), int(b)) for a, b in struct.iter_unpack('<QQ', raw)]


def _metadata(c: _Cur) -> tuple[str, dict[str, str]]:
    name = c.string()
    values = c.mapping()
    c.done()
    return name, values


def _attachment(c: _Cur) -> None:
    c.u64(), c.u64()
    c.string(), c.string()
    c.take(c.u64())
    c.u32()
    c.done()


def _chunk_index(c: _Cur) -> tuple[int, int, int, int, dict[int, int], int, str, int, int]:
    start, end, offset, length = c.u64(), c.u64(), c.u64(), c.u64()
    n = c.u32()
    if n % 10:
        raise _Bad
    raw = c.take(n)
    offsets = {int(k): int(v) for k, v in struct.iter_unpack('<HQ', raw)}
    mlen = c.u64()
    comp = c.string()
    csize, usize = c.u64(), c.u64()
    c.done()
    return start, end, offset, length, offsets, mlen, comp, csize, usize


def _statistics(c: _Cur) -> tuple[int, int, int, int, int, int, int, int, dict[int, int]]:
    count, schemas, channels = c.u64(), c.u16(), c.u32()
    attachments, metadata, chunks = c.u32(), c.u32(), c.u32()
    start, end = c.u64(), c.u64()
    n = c.u32()
    if n % 10:
        raise _Bad
    counts = {int(k): int(v) for k, v in struct.iter_unpack('<HQ', c.take(n))}
    c.done()
    return count, schemas, channels, attachments, metadata, chunks, start, end, counts


def _metadata_index(c: _Cur) -> tuple[int, int, str]:
    offset, length = c.u64(), c.u64()
    name = c.string()
    c.done()
    return offset, length, name


def _valid_body(op: int, c: _Cur) -> bool:
    """Whether a record body of opcode ``op`` parses whole (chunks are checked by their own reader)."""
    try:
        if op == OP_HEADER:
            c.string(), c.string()
            c.done()
        elif op == 0x03:
            _schema(c)
        elif op == OP_CHANNEL:
            _channel(c)
        elif op == OP_MESSAGE:
            return c.end - c.pos >= 22
        elif op == OP_MESSAGE_INDEX:
            _message_index(c)
        elif op == OP_METADATA:
            _metadata(c)
        elif op == OP_ATTACHMENT:
            _attachment(c)
        elif op == OP_DATA_END:
            c.u32()
            c.done()
        elif op == OP_CHUNK_INDEX:
            _chunk_index(c)
        elif op == OP_STATISTICS:
            _statistics(c)
        elif op == OP_METADATA_INDEX:
            _metadata_index(c)
        elif op == OP_SUMMARY_OFFSET:
            return c.end - c.pos == 17
        elif op == OP_ATTACHMENT_INDEX:
            c.u64(), c.u64(), c.u64(), c.u64(), c.u64()
            c.string(), c.string()
            c.done()
        elif op == OP_FOOTER:
            return c.end - c.pos == 20
        else:
            return False
    except _Bad:
        return False
    return True


# -------------------------------------------------------------------------------------------------
# Chunks
# -------------------------------------------------------------------------------------------------

def _decompress(name: str, data: bytes | memoryview) -> bytes:
    """The chunk's records; raises ValueError (or the codec's error) when the data is damaged."""
    if name == '':
        return bytes(data)
    if name == 'zstd':
        import zstandard

        obj = zstandard.ZstdDecompressor().decompressobj()
        out = obj.decompress(bytes(data))
        if not obj.eof:
            msg = 'the zstd frame ends early'
            raise ValueError(msg)
        if obj.unused_data:
            msg = f'{len(obj.unused_data)} bytes after the zstd frame'
            raise ValueError(msg)
        return out
    if name == 'lz4':
        import lz4.frame

        lz = lz4.frame.LZ4FrameDecompressor()
        out = lz.decompress(bytes(data))
        if not lz.eof:
            msg = 'the lz4 frame ends early'
            raise ValueError(msg)
        if lz.unused_data:
            msg = f'{len(lz.unused_data)} bytes after the lz4 frame'
            raise ValueError(msg)
        return out  # type: ignore[no-any-return]
    msg = f'unsupported chunk compression {name!r}'
    raise ValueError(msg)


@dataclass
class _ChunkRead:
    end: int
    info: ChunkInfo
    records: list[tuple[int, memoryview]]
    notes: list[str]


def _inner_records(raw: bytes) -> Iterator[tuple[int, int, memoryview]]:
    """(offset, opcode, body) of the records of a chunk; raises _Bad when one does not fit."""
    view = memoryview(raw)
    pos, n = 0, len(raw)
    while pos < n:
        if pos + 9 > n:
            raise _Bad
        op, length = _REC.unpack_from(view, pos)
        if pos + 9 + length > n:
            raise _Bad
        yield pos, op, view[pos + 9:pos + 9 + length]
        pos += 9 + length


def _read_chunk(view: memoryview, q: int, size: int) -> _ChunkRead | None:
    """The chunk record at ``q``; None when its fields do not even look like a chunk's.

    A returned chunk may be damaged (``info.intact`` False) when its extent is still
    known (both lengths agree); ``end`` is then past it, else -1.
    """
    if q + 9 + _CHUNK_FIELDS.size > size:
        return None
    op, length = _REC.unpack_from(view, q)
    if op != OP_CHUNK:
        return None
    start_ns, end_ns, usize, crc, nlen = _CHUNK_FIELDS.unpack_from(view, q + 9)
    if nlen > 4:
        return None
    head = q + 9 + _CHUNK_FIELDS.size
    if head + nlen + 8 > size:
        return None
    try:
        comp = str(view[head:head + nlen], 'ascii')
    except UnicodeDecodeError:
        return None
    if comp not in _COMPRESSIONS:
        return None
    (csize,) = _U64.unpack_from(view, head + nlen)
    data_at = head + nlen + 8
    fields = data_at - q - 9
    info = ChunkInfo(q, -1, start_ns, end_ns, comp, compressed_size=csize, uncompressed_size=usize, times_known=True)
    notes: list[str] = []
    candidates = []
    if length >= fields and data_at + (length - fields) <= size:
        candidates.append(length - fields)
    if csize not in candidates and data_at + csize <= size:
        candidates.append(csize)
    if not candidates:
        return None
    first_error = ''
    for clen in candidates:
        try:
            raw = _decompress(comp, view[data_at:data_at + clen])
        except Exception as err:  # noqa: BLE001 - zstandard.ZstdError, lz4's RuntimeError, ValueError
            first_error = first_error or f'damaged {comp} data ({err})'
            continue
        if len(raw) > _MAX_CHUNK:
            continue
        if crc and zlib.crc32(raw) != crc:
            first_error = first_error or 'its records fail the CRC'
            continue
        try:
            records = [(op_, body) for _, op_, body in _inner_records(raw)]
        except _Bad:
            first_error = first_error or 'its records do not parse'
            continue
        if clen != length - fields:
            notes.append(f'chunk record length {length} is damaged (its compressed_size {csize} fits)')
        elif clen != csize:
            notes.append(f'chunk compressed_size {csize} is damaged (its record length {length} fits)')
        if len(raw) != usize:
            notes.append(f'chunk uncompressed_size {usize} is damaged (the records are {len(raw)} bytes)')
        info.intact = True
        info.end = data_at + clen
        info.read = _message_offsets(raw)
        return _ChunkRead(info.end, info, records, notes)
    info.problem = first_error
    if len(candidates) == 1 and candidates[0] == csize == length - fields:
        info.end = data_at + csize  # the two lengths agree: the extent is known
    return _ChunkRead(info.end, info, [], notes)


def _message_offsets(raw: bytes) -> dict[int, list[tuple[int, int]]]:
    out: dict[int, list[tuple[int, int]]] = {}
    for offset, op, body in _inner_records(raw):
        if op == OP_MESSAGE and len(body) >= 22:
            cid, _, log_time, _ = _MSG_BODY.unpack_from(body, 0)
            out.setdefault(cid, []).append((log_time, offset))
    return out


# -------------------------------------------------------------------------------------------------
# Resynchronisation
# -------------------------------------------------------------------------------------------------

def _header_ok(view: memoryview, q: int, limit: int) -> bool:
    """A plausible record header at ``q`` (known opcode, length within ``limit``), or ``q`` at ``limit``."""
    if q == limit:
        return True
    if q + 9 > limit:
        return False
    op, length = _REC.unpack_from(view, q)
    return op in _KNOWN_OPS and q + 9 + length <= limit


def _record_at(view: memoryview, q: int, limit: int, allow_messages: bool) -> int:
    """End of a whole, structurally valid record at ``q`` followed by a plausible header; -1 if none."""
    if q + 9 > limit:
        return -1
    op, length = _REC.unpack_from(view, q)
    if op not in _KNOWN_OPS or op == OP_HEADER or (op == OP_MESSAGE and not allow_messages):
        return -1
    end = q + 9 + length
    if end > limit:
        return -1
    if op == OP_CHUNK:
        got = _read_chunk(view, q, limit)
        if got is None or got.end < 0:
            return -1
        end = got.end
    elif not _valid_body(op, _Cur(view, q + 9, end)):
        return -1
    return end if _header_ok(view, end, limit) else -1


def _candidates(view: memoryview, start: int, limit: int) -> Iterator[int]:
    """Offsets in [start, limit) holding a known opcode and a length that fits, in order."""
    import numpy as np

    window = 1 << 22
    pos = start
    while pos < limit - 9:
        stop = min(pos + window, limit - 9)
        arr = np.frombuffer(view[pos:min(stop + 9, limit)], dtype=np.uint8)
        n = stop - pos
        ops = arr[:n]
        idx = np.nonzero((ops >= 0x02) & (ops <= 0x0F))[0]
        if idx.size:
            lens = np.zeros(idx.size, dtype=np.uint64)
            for k in range(8):
                lens |= arr[idx + 1 + k].astype(np.uint64) << np.uint64(8 * k)
            room = (limit - pos - 9 - idx).astype(np.uint64)
            for i in idx[lens <= room]:
                yield pos + int(i)
        pos = stop


# -------------------------------------------------------------------------------------------------
# The scan
# -------------------------------------------------------------------------------------------------

def _read_footer(view: memoryview, size: int, out: FileScan) -> None:
    """Locate and parse the summary through the footer (fills ``out.footer`` and ``out.summary``)."""
    if size < 8 + _FOOTER_LEN + 8 or bytes(view[size - 8:size]) != MAGIC:
        return
    at = size - 8 - _FOOTER_LEN
    op, length = _REC.unpack_from(view, at)
    if op != OP_FOOTER or length != 20:
        out.problems.append(Problem(at, 'damaged footer (bad opcode or length)'))
        return
    summary_start, offsets_start, crc = struct.unpack_from('<QQI', view, at + 9)
    out.footer = True
    if summary_start == 0:
        return
    if not 8 <= summary_start <= at or not (offsets_start == 0 or summary_start <= offsets_start <= at):
        out.problems.append(Problem(at, f'footer points outside the file (summary start {summary_start})'))
        return
    crc_ok = True
    if crc:
        actual = zlib.crc32(view[at:at + 9 + 16], zlib.crc32(view[summary_start:at]))
        crc_ok = actual == crc
        if not crc_ok:
            out.problems.append(Problem(summary_start, 'summary fails its CRC (footer summary_crc)'))
    summary = SummaryInfo(summary_start, crc_ok)
    pos = summary_start
    while pos < at:
        if pos + 9 > at:
            out.problems.append(Problem(pos, 'summary ends inside a record'))
            break
        op, length = _REC.unpack_from(view, pos)
        end = pos + 9 + length
        if end > at:
            out.problems.append(Problem(pos, f'summary record (opcode {op:#04x}) runs past the footer'))
            break
        c = _Cur(view, pos + 9, end)
        try:
            if op == 0x03:
                s = _schema(c)
                summary.schemas[s.id] = s
            elif op == OP_CHANNEL:
                ch = _channel(c)
                summary.channels[ch.id] = ch
            elif op == OP_STATISTICS:
                summary.statistics = _statistics(c)
            elif op == OP_CHUNK_INDEX:
                summary.chunk_indexes.append(_chunk_index(c))
            elif op == OP_METADATA_INDEX:
                summary.metadata_indexes.append(_metadata_index(c))
            elif op not in (OP_SUMMARY_OFFSET, OP_ATTACHMENT_INDEX):
                out.problems.append(Problem(pos, f'unexpected record (opcode {op:#04x}) in the summary'))
        except _Bad:
            out.problems.append(Problem(pos, f'damaged summary record (opcode {op:#04x})'))
        pos = end
    out.summary = summary


def scan_file(path: str | os.PathLike[str]) -> FileScan:
    """Read every record of the MCAP file at ``path``; see the module docstring. Raises ReaderError if unreadable."""
    path = Path(path)
    try:
        with path.open('rb') as fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                return FileScan(path, 0, problems=[Problem(-1, 'the file is empty')], unfinished=True)
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                view = memoryview(mm)
                try:
                    return _scan(path, view, size)
                finally:
                    view.release()
    except OSError as err:
        msg = f'{path}: cannot read ({err.strerror or err})'
        raise ReaderError(msg) from None


def _scan(path: Path, view: memoryview, size: int) -> FileScan:
    out = FileScan(path, size)
    if size < 8 or bytes(view[:8]) != MAGIC:
        if bytes(view[:min(size, 8)]) == MAGIC[:min(size, 8)]:
            out.problems.append(Problem(0, f'truncated MCAP file ({size} bytes)'))
        else:
            out.problems.append(Problem(0, 'not an MCAP file (bad magic)'))
        out.unfinished = True
        return out
    _read_footer(view, size, out)
    hints = sorted({ci[2] for ci in out.summary.chunk_indexes}) if out.summary is not None else []
    footer_at = size - 8 - _FOOTER_LEN if out.footer else size
    limit = out.summary.start if out.summary is not None and out.summary.crc_ok else footer_at
    limit = max(limit, 8)
    chunked = bool(hints)
    current: ChunkInfo | None = None
    last: ChunkInfo | None = None  # the last intact chunk
    pos = 8
    while pos < limit:
        if pos + 9 > limit:
            out.problems.append(Problem(pos, f'the file ends inside a record header ({limit - pos} bytes)'))
            out.unreadable.append((pos, limit))
            out.unfinished = True
            break
        op, length = _REC.unpack_from(view, pos)
        end = pos + 9 + length
        if op == OP_CHUNK:
            got = _read_chunk(view, pos, limit)
            if got is not None and (got.info.intact or got.end >= 0):
                chunked = True
                current = got.info
                out.chunks.append(current)
                if got.info.intact:
                    _take_chunk(out, got)
                    last = got.info
                else:
                    out.problems.append(Problem(pos, f'damaged chunk: {got.info.problem}'))
                out.problems.extend(Problem(pos, note) for note in got.notes)
                pos = got.end
                continue
        elif op in _KNOWN_OPS and end <= limit and _valid_body(op, _Cur(view, pos + 9, end)):
            stop = _record(out, view, pos, op, end, current, last)
            if op != OP_MESSAGE_INDEX:
                current = None
            if stop:
                pos = end if op == OP_DATA_END else limit
                break
            pos = end
            continue
        # a damaged record: resynchronise on the next offset where a whole record starts
        out.problems.append(Problem(pos, _describe(view, pos, limit, size)))
        nxt = _resync(view, pos + 1, limit, chunked, [h for h in hints if h > pos])
        stop = limit if nxt < 0 else nxt
        out.unreadable.append((pos, stop))
        current = ChunkInfo(pos, stop, problem=f'{stop - pos} unreadable bytes')
        if op == OP_CHUNK and pos + 9 + 16 <= limit and out.summary is None:
            start_ns, end_ns = struct.unpack_from('<QQ', view, pos + 9)
            if start_ns <= end_ns:
                current.start_ns, current.end_ns, current.times_known = start_ns, end_ns, True
        out.chunks.append(current)
        if nxt < 0:
            out.unfinished = out.unfinished or out.summary is None
            break
        pos = nxt
    if out.data_end < 0 and not out.unfinished:
        out.unfinished = out.summary is None
        out.problems.append(Problem(pos, 'no DataEnd record: the writer did not finish the file'
                                    if out.summary is None else 'no DataEnd record'))
    if not out.footer:
        out.unfinished = True
        if out.data_end >= 0:
            out.problems.append(Problem(size, 'no footer at the end of the file'))
    _fill_from_summary(out)
    if out.summary is not None:
        _compare_summary(out)
    return out


def _record(out: FileScan, view: memoryview, pos: int, op: int, end: int, current: ChunkInfo | None,
            last: ChunkInfo | None) -> bool:
    """Take a whole record that is not a chunk; True when the data section ends here.

    A message index after an unreadable stretch belongs to the last intact chunk when it
    lists exactly that chunk's messages of its channel (the stretch was one of its indexes).
    """
    c = _Cur(view, pos + 9, end)
    if op == OP_HEADER:
        if pos == 8:
            out.profile, out.library = c.string(), c.string()
        else:
            out.problems.append(Problem(pos, 'a second header record'))
    elif op == 0x03:
        s = _schema(c)
        out.schemas.setdefault(s.id, s)
    elif op == OP_CHANNEL:
        ch = _channel(c)
        out.channels.setdefault(ch.id, ch)
    elif op == OP_MESSAGE:
        cid, seq, log_time, pub = _MSG_BODY.unpack_from(view, pos + 9)
        out.messages.append((cid, seq, log_time, pub, bytes(view[pos + 31:end])))
    elif op == OP_MESSAGE_INDEX:
        cid, entries = _message_index(c)
        if (current is not None and not current.intact and last is not None and cid not in last.index_offsets
                and sorted(entries) == sorted(last.read.get(cid, []))):
            current = last
        if current is not None:
            current.indexed[cid] = entries
            current.index_offsets[cid] = pos
            current.index_length += end - pos
        else:
            out.problems.append(Problem(pos, 'message index record that follows no chunk'))
    elif op == OP_METADATA:
        out.metadata.append(_metadata(c))
    elif op == OP_ATTACHMENT:
        out.attachments += 1
    elif op == OP_DATA_END:
        out.data_end = pos
        (out.data_crc,) = _U32.unpack_from(view, pos + 9)
        if out.data_crc and zlib.crc32(view[:pos]) != out.data_crc:
            out.problems.append(Problem(pos, 'the data section fails its CRC (DataEnd data_section_crc)'))
        return True
    elif op in _SUMMARY_OPS:
        out.problems.append(Problem(pos, f'a summary record (opcode {op:#04x}) before DataEnd: DataEnd is lost'))
        return True
    return False


def _describe(view: memoryview, q: int, limit: int, size: int) -> str:
    op, length = _REC.unpack_from(view, q)
    if op not in _KNOWN_OPS:
        return f'damaged record: unknown opcode {op:#04x}'
    if q + 9 + length > limit:
        if limit == size:
            return (f'the file ends inside a record (opcode {op:#04x}, {limit - q} of {9 + length} bytes): '
                    'unfinished, truncated, or its length is damaged')
        return f'damaged record (opcode {op:#04x}): length {length} runs past the data section'
    if op == OP_CHUNK:
        return 'damaged chunk: neither its record length nor its compressed_size gives records that pass the CRC'
    return f'damaged record (opcode {op:#04x}): its fields do not fit its length {length}'


def _resync(view: memoryview, start: int, limit: int, chunked: bool, hints: list[int]) -> int:
    hint_iter = iter(hints)
    hint = next(hint_iter, -1)
    for q in _candidates(view, start, limit):
        while 0 <= hint < q:
            if _record_at(view, hint, limit, not chunked) >= 0:
                return hint
            hint = next(hint_iter, -1)
        if _record_at(view, q, limit, not chunked) >= 0:
            return q
    while hint >= 0:
        if _record_at(view, hint, limit, not chunked) >= 0:
            return hint
        hint = next(hint_iter, -1)
    return -1


def _take_chunk(out: FileScan, got: _ChunkRead) -> None:
    info = got.info
    n = 0
    for op, body in got.records:
        c = _Cur(body, 0, len(body))
        try:
            if op == OP_MESSAGE:
                if len(body) < 22:
                    raise _Bad
                cid, seq, log_time, pub = _MSG_BODY.unpack_from(body, 0)
                out.messages.append((cid, seq, log_time, pub, bytes(body[22:])))
                n += 1
            elif op == 0x03:
                s = _schema(c)
                out.schemas.setdefault(s.id, s)
            elif op == OP_CHANNEL:
                ch = _channel(c)
                out.channels.setdefault(ch.id, ch)
        except _Bad:
            out.problems.append(Problem(info.offset, f'a record (opcode {op:#04x}) inside the chunk does not parse'))
    info.messages = n


def _fill_from_summary(out: FileScan) -> None:
    """Schemas and channels only the summary still holds; times of unreadable stretches from its chunk indexes."""
    summary = out.summary
    if summary is None:
        return
    for sid, s in summary.schemas.items():
        out.schemas.setdefault(sid, s)
    for cid, ch in summary.channels.items():
        out.channels.setdefault(cid, ch)
    by_offset = {ci[2]: ci for ci in summary.chunk_indexes}
    for chunk in out.chunks:
        if chunk.intact:
            continue
        ci = by_offset.get(chunk.offset)
        inside = [c for c in summary.chunk_indexes if chunk.offset <= c[2] < (chunk.end if chunk.end > 0 else out.size)]
        if summary.crc_ok and ci is None and not inside:
            chunk.maybe_chunk = False
        if ci is not None or inside:
            group = [ci] if ci is not None else inside
            chunk.start_ns = min(c[0] for c in group)
            chunk.end_ns = max(c[1] for c in group)
            chunk.times_known = True


def _compare_summary(out: FileScan) -> None:
    summary = out.summary
    assert summary is not None
    for sid, s in summary.schemas.items():
        mine = out.schemas.get(sid)
        if mine is not None and (mine.name, mine.encoding, mine.data) != (s.name, s.encoding, s.data):
            out.problems.append(Problem(summary.start, f'schema {sid} of the summary differs from the data section'))
    for cid, ch in summary.channels.items():
        mine = out.channels.get(cid)
        if mine is not None and (mine.topic, mine.message_encoding, mine.schema_id, mine.metadata) != (
                ch.topic, ch.message_encoding, ch.schema_id, ch.metadata):
            out.problems.append(Problem(summary.start, f'channel {cid} of the summary differs from the data section'))
    chunks = {c.offset: c for c in out.chunks if c.intact}
    damaged = any(not c.intact for c in out.chunks)
    stats = summary.statistics
    if stats is not None and not damaged:
        counts = out.channel_counts()
        count, n_schemas, n_channels, _, n_meta, n_chunks, start, end, per_channel = stats
        times = [m[2] for m in out.messages]
        if count != len(out.messages):
            out.problems.append(Problem(summary.start, f'statistics count {count} messages, the file holds '
                                        f'{len(out.messages)}'))
        for cid in sorted(set(per_channel) | set(counts)):
            if per_channel.get(cid, 0) != counts.get(cid, 0):
                out.problems.append(Problem(summary.start, f'statistics count {per_channel.get(cid, 0)} messages on '
                                            f'channel {cid}, the file holds {counts.get(cid, 0)}'))
        if n_chunks != len(chunks):
            out.problems.append(Problem(summary.start, f'statistics count {n_chunks} chunks, the file holds '
                                        f'{len(chunks)}'))
        if times and (start, end) != (min(times), max(times)):
            out.problems.append(Problem(summary.start, f'statistics time range {start}..{end} ns, the messages '
                                        f'span {min(times)}..{max(times)} ns'))
        if n_schemas < len(out.schemas) or n_channels < len(out.channels) or n_meta != len(out.metadata):
            out.problems.append(Problem(summary.start, 'statistics count of schemas, channels or metadata differs '
                                        'from the file'))
    listed = set()
    for start, end, offset, length, mi_offsets, mi_length, comp, csize, usize in summary.chunk_indexes:
        listed.add(offset)
        chunk = chunks.get(offset)
        if chunk is None:
            if not any(c.offset == offset for c in out.chunks):
                out.problems.append(Problem(offset, 'the summary lists a chunk here, there is none'))
            continue
        if (chunk.end - offset, chunk.start_ns, chunk.end_ns, chunk.compression, chunk.compressed_size,
                chunk.uncompressed_size) != (length, start, end, comp, csize, usize):
            out.problems.append(Problem(offset, 'the chunk index differs from the chunk (length, times, '
                                        'compression or sizes)'))
        if mi_offsets != chunk.index_offsets or mi_length != chunk.index_length:
            out.problems.append(Problem(offset, "the chunk index's message index offsets differ from the file"))
    for chunk in out.chunks:
        if chunk.intact and chunk.offset not in listed:
            out.problems.append(Problem(chunk.offset, 'a chunk the summary does not list'))
        if chunk.intact and chunk.index_offsets and (
                sorted(chunk.indexed) != sorted(chunk.read)
                or any(sorted(chunk.indexed[k]) != sorted(chunk.read[k]) for k in chunk.read)):
            out.problems.append(Problem(chunk.offset, 'the message index records do not match the chunk'))
    metas = {off for off, _, _ in summary.metadata_indexes}
    if len(metas) != len(out.metadata):
        out.problems.append(Problem(summary.start, f'the summary indexes {len(metas)} metadata records, the file '
                                    f'holds {len(out.metadata)}'))


# -------------------------------------------------------------------------------------------------
# A whole bag
# -------------------------------------------------------------------------------------------------

@dataclass
class BagCheck:
    """What :func:`check_bag` found: each file's scan and the problems of metadata.yaml."""

    path: Path
    scans: list[FileScan] = field(default_factory=list)
    metadata_problems: list[Problem] = field(default_factory=list)

    @property
    def healthy(self) -> bool:
        """No problem in any file or in metadata.yaml."""
        return not self.metadata_problems and all(s.healthy for s in self.scans)

    def problems(self) -> list[str]:
        """Every problem as a line naming its file."""
        lines = [f'{s.path}: {p}' for s in self.scans for p in s.problems]
        lines += [str(p) for p in self.metadata_problems]
        return lines

    def format(self) -> str:
        """The problems (one a line), then a closing line."""
        messages = sum(len(s.messages) for s in self.scans)
        chunks = sum(len(s.chunks) for s in self.scans)
        topics = {ch.topic for s in self.scans for ch in s.channels.values()}
        what = (f'{len(self.scans)} file{"s" if len(self.scans) != 1 else ""}, {chunks} chunks, {messages} messages '
                f'on {len(topics)} topics')
        if self.healthy:
            return f'{self.path}: healthy ({what}; every chunk, CRC, size and index checked)'
        problems = self.problems()
        lost = sum(1 for s in self.scans for c in s.chunks if not c.intact)
        tail = (f'{self.path}: damaged: {len(problems)} problem{"s" if len(problems) != 1 else ""}'
                + (f', {lost} damaged or unreadable chunk{"s" if lost != 1 else ""}' if lost else '')
                + f' ({what} readable); `walkassist bag recover {self.path}` keeps every intact chunk')
        return '\n'.join([*problems, tail])


def _bag_files(path: Path) -> tuple[Path, list[Path], Path | None]:
    """(bag directory, its MCAP files, its metadata.yaml or None)."""
    if not path.exists():
        msg = f'{path}: no such bag (the path does not exist)'
        raise ReaderError(msg)
    if path.is_file():
        if path.name == 'metadata.yaml':
            return _bag_files(path.parent)
        if path.suffix != '.mcap':
            msg = f'{path}: not a bag (expected a bag directory or an .mcap file)'
            raise ReaderError(msg)
        return path.parent, [path], None
    meta = path / 'metadata.yaml'
    mcaps = sorted(path.glob('*.mcap'))
    if not mcaps and not meta.is_file():
        msg = f'{path}: not a bag (no metadata.yaml and no .mcap file)'
        raise ReaderError(msg)
    return path, mcaps, meta if meta.is_file() else None


def check_bag(path: str | os.PathLike[str]) -> BagCheck:
    """Read every chunk and message of the bag at ``path``, check CRCs, sizes, indexes and metadata.yaml."""
    from .metadata import parse_metadata

    bag, mcaps, meta_file = _bag_files(Path(path))
    out = BagCheck(Path(path))
    meta = None
    files = mcaps
    if meta_file is not None:
        try:
            meta = parse_metadata(meta_file.read_text(encoding='utf-8'), str(meta_file))
        except (OSError, UnicodeDecodeError) as err:
            out.metadata_problems.append(Problem(-1, f'{meta_file}: unreadable ({type(err).__name__}: {err})'))
        except ReaderError as err:
            out.metadata_problems.append(Problem(-1, str(err)))
        if meta is not None:
            if meta.storage_identifier != 'mcap':
                msg = f'{bag}: storage {meta.storage_identifier!r}: bag check reads MCAP bags only'
                raise ReaderError(msg)
            files = [bag / rel for rel in meta.relative_file_paths]
            for f in files:
                if not f.is_file():
                    out.metadata_problems.append(Problem(-1, f'{meta_file}: names {f.name}, which is missing'))
            files = [f for f in files if f.is_file()]
            for extra in mcaps:
                if extra not in files:
                    out.metadata_problems.append(Problem(-1, f'{meta_file}: does not name {extra.name}'))
    elif Path(path).is_dir():
        out.metadata_problems.append(Problem(-1, f'{bag / "metadata.yaml"}: missing'))
    out.scans = [scan_file(f) for f in files]
    for scan in out.scans:
        if scan.size < 8 or (scan.problems and scan.problems[0].offset == 0 and 'bad magic' in scan.problems[0].what):
            what = scan.problems[0].what if scan.problems else 'not an MCAP file'
            msg = f'{scan.path}: {what}'
            raise ReaderError(msg)
    if meta is not None and meta_file is not None:
        if any(s.unfinished or any(not c.intact for c in s.chunks) for s in out.scans):
            readable = sum(len(s.messages) for s in out.scans)
            if readable != meta.message_count:
                out.metadata_problems.append(Problem(-1, f'{meta_file}: lists {meta.message_count} messages, '
                                                     f'{readable} are readable'))
        else:
            out.metadata_problems.extend(metadata_problems(meta, meta_file, out.scans))
    return out


def metadata_problems(meta: object, meta_file: Path, scans: list[FileScan]) -> list[Problem]:
    """Where parsed metadata.yaml (a BagMetadata) disagrees with the scanned MCAP files of its bag."""
    out: list[Problem] = []
    counts: dict[str, int] = {}
    times: list[int] = []
    for s in scans:
        for cid, n in s.channel_counts().items():
            name = s.channels[cid].topic if cid in s.channels else f'channel {cid}'
            counts[name] = counts.get(name, 0) + n
        if s.messages:
            times += [min(m[2] for m in s.messages), max(m[2] for m in s.messages)]
    total = sum(len(s.messages) for s in scans)
    message_count = getattr(meta, 'message_count', 0)
    if message_count != total:
        out.append(Problem(-1, f'{meta_file}: message_count {message_count}, the files hold {total}'))
    listed = {t.name: t.message_count for t in getattr(meta, 'topics', [])}
    for name in sorted(set(listed) | set(counts)):
        if listed.get(name, 0) != counts.get(name, 0):
            out.append(Problem(-1, f'{meta_file}: topic {name} has message_count {listed.get(name, 0)}, the files '
                               f'hold {counts.get(name, 0)}'))
    start, duration = getattr(meta, 'starting_time_ns', 0), getattr(meta, 'duration_ns', 0)
    if times and (start, duration) != (min(times), max(times) - min(times)):
        out.append(Problem(-1, f'{meta_file}: starting_time {start} ns and duration {duration} ns, the messages '
                           f'span {min(times)} .. {max(times)} ns'))
    return out
