"""MCAP records as the tolerant scan reads them: field readers that refuse what does not fit, chunks, resync."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field

from walkassist_ros.bag.storage_mcap import (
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

__all__ = ['OP_ATTACHMENT', 'OP_ATTACHMENT_INDEX', 'ChunkInfo']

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


class _Bad(Exception):
    """A record's fields do not fit its body (internal)."""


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
