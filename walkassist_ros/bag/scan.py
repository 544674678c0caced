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
from dataclasses import dataclass, field
from pathlib import Path

from walkassist_ros.bag.records import (
    _FOOTER_LEN,
    _KNOWN_OPS,
    _MSG_BODY,
    _REC,
    _SUMMARY_OPS,
    _U32,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    ChunkInfo,
    _Bad,
    _candidates,
    _channel,
    _chunk_index,
    _ChunkRead,
    _Cur,
    _message_index,
    _metadata,
    _metadata_index,
    _read_chunk,
    _record_at,
    _schema,
    _statistics,
    _valid_body,
)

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

__all__ = ['FileScan', 'Problem', 'SummaryInfo', 'scan_file']


@dataclass
class Problem:
    """One finding: the byte offset in the file (-1 when it concerns no one place) and what is wrong."""

    offset: int
    what: str

    def __str__(self) -> str:
        """``byte N: what`` (or just ``what``)."""
        return f'byte {self.offset}: {self.what}' if self.offset >= 0 else self.what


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


# -------------------------------------------------------------------------------------------------
# Chunks
# -------------------------------------------------------------------------------------------------


# -------------------------------------------------------------------------------------------------
# Resynchronisation
# -------------------------------------------------------------------------------------------------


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
