"""Read bags: a rosbag2 directory (metadata.yaml + MCAP files) or a single ``.mcap`` file.

:class:`Reader` iterates :class:`BagMessage` (topic, type, log time in ns, raw CDR
bytes) in log-time order across the bag's files, which is what a replay needs, and
deserializes with rclpy on request. :func:`info` summarises a bag (topics, types,
counts, duration, rates). Every failure to read is a :class:`ReaderError` with one
line saying what is wrong with which path (missing, empty, not a bag, truncated or
unfinished, corrupt).
"""

from __future__ import annotations

import heapq
import importlib
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from .chunks import BagMessage, chunk_batches
from .errors import BagError, ReaderError
from .metadata import BagMetadata, TopicInfo, parse_metadata, qos_from_string
from .msgdefs import normalize_type
from .storage_mcap import MAGIC, OP_FOOTER

__all__ = ['BagInfo', 'BagMessage', 'Reader', 'TopicSummary', 'format_info', 'format_ns', 'info', 'message_class']

_FOOTER = struct.Struct('<BQQQI')
_TAIL = _FOOTER.size + len(MAGIC)
_RECOVER_HINT = 'walkassist bag recover'


@dataclass
class _File:
    path: Path
    fh: BinaryIO
    reader: Any
    summary: Any


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Type``."""
    full = normalize_type(msgtype)
    package, namespace, name = full.split('/')
    try:
        module = importlib.import_module(f'{package}.{namespace}')
        return getattr(module, name)
    except (ImportError, AttributeError):
        msg = f'message type {full} is not installed (no Python module {package}.{namespace}.{name})'
        raise ReaderError(msg) from None


def _check_mcap(path: Path) -> None:
    """Raise ReaderError unless ``path`` is a finished MCAP file (magic at both ends, footer)."""
    try:
        size = path.stat().st_size
        with path.open('rb') as fh:
            head = fh.read(8)
            if size >= 8 + _TAIL:
                fh.seek(size - _TAIL)
                tail = fh.read(_TAIL)
            else:
                tail = b''
    except OSError as err:
        msg = f'{path}: cannot read ({err.strerror})'
        raise ReaderError(msg) from None
    if size == 0:
        msg = f'{path}: the file is empty'
        raise ReaderError(msg)
    if head != MAGIC[:len(head)] or len(head) < 8:
        if head == MAGIC[:len(head)]:
            msg = f'{path}: truncated MCAP file ({size} bytes)'
        else:
            msg = f'{path}: not an MCAP file (bad magic)'
        raise ReaderError(msg)
    if len(tail) < _TAIL or tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
        msg = (f'{path}: unfinished or truncated (no footer: the recorder did not close it); '
               f'run `{_RECOVER_HINT} {path.parent}` to complete it (a new bag beside it; --in-place replaces it)')
        raise ReaderError(msg)
    _, length, summary_start, _, crc = _FOOTER.unpack(tail[:_FOOTER.size])
    if length != 20 or summary_start > size:
        msg = f'{path}: corrupt footer'
        raise ReaderError(msg)
    if crc and summary_start:
        with path.open('rb') as fh:
            fh.seek(summary_start)
            data = fh.read(size - len(MAGIC) - 4 - summary_start)  # up to the footer's CRC
        if zlib.crc32(data) != crc:
            msg = f'{path}: corrupt summary (CRC mismatch)'
            raise ReaderError(msg)


class Reader:
    """A bag opened for reading (context manager). Messages come in log-time order."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        """Resolve ``path`` (bag directory or .mcap file); :meth:`open` reads the index."""
        self.path = Path(path)
        self.metadata: BagMetadata | None = None
        self.files: list[Path] = []
        self.topics: dict[str, TopicInfo] = {}
        self.definitions: dict[str, str] = {}
        self._files: list[_File] = []
        self._classes: dict[str, Any] = {}

    def __enter__(self) -> Reader:
        """Open and return the reader."""
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close the files."""
        self.close()

    def _resolve(self) -> None:
        path = self.path
        if not path.exists():
            msg = f'{path}: no such bag (the path does not exist)'
            raise ReaderError(msg)
        if path.is_file():
            if path.name == 'metadata.yaml':
                self.path = path = path.parent
            elif path.suffix == '.db3':
                msg = f'{path}: a sqlite3 bag file; convert it to MCAP first: `walkassist bag convert {path}`'
                raise ReaderError(msg)
            else:
                self.files = [path]
                return
        meta_file = path / 'metadata.yaml'
        if meta_file.is_file():
            try:
                text = meta_file.read_text(encoding='utf-8')
            except UnicodeDecodeError as err:
                msg = f'{meta_file}: not UTF-8 text (byte {err.object[err.start]:#04x} at offset {err.start})'
                raise ReaderError(msg) from None
            except OSError as err:
                msg = f'{meta_file}: cannot read ({err.strerror or err})'
                raise ReaderError(msg) from None
            if not text.strip():
                msg = f'{meta_file}: the file is empty; run `{_RECOVER_HINT} {path}` to rebuild it'
                raise ReaderError(msg)
            self.metadata = parse_metadata(text, str(meta_file))
            if self.metadata.storage_identifier == 'sqlite3':
                msg = f'{path}: a sqlite3 bag; convert it to MCAP first: `walkassist bag convert {path}`'
                raise ReaderError(msg)
            if self.metadata.storage_identifier != 'mcap':
                msg = f'{path}: storage {self.metadata.storage_identifier!r} is not supported (only mcap)'
                raise ReaderError(msg)
            if self.metadata.compression_mode:
                msg = f'{path}: rosbag2 file compression ({self.metadata.compression_format}) is not supported'
                raise ReaderError(msg)
            self.files = [path / rel for rel in self.metadata.relative_file_paths]
            missing = [f.name for f in self.files if not f.is_file()]
            if missing:
                msg = f'{path}: storage file {missing[0]} named in metadata.yaml is missing'
                raise ReaderError(msg)
            if not self.files:
                msg = f'{path}: metadata.yaml names no storage file'
                raise ReaderError(msg)
            return
        mcaps = sorted(path.glob('*.mcap'))
        if not mcaps:
            if any(path.glob('*.db3')):
                msg = f'{path}: a sqlite3 bag; convert it to MCAP first: `walkassist bag convert {path}`'
                raise ReaderError(msg)
            msg = f'{path}: not a bag (no metadata.yaml and no .mcap file)'
            raise ReaderError(msg)
        self.files = mcaps

    def open(self) -> None:
        """Check the files and read their summaries (schemas, channels, statistics)."""
        from mcap.reader import make_reader

        self._resolve()
        for path in self.files:
            _check_mcap(path)
        counts: dict[str, int] = {}
        types: dict[str, TopicInfo] = {}
        try:
            for path in self.files:
                fh = path.open('rb')
                try:
                    reader = make_reader(fh, validate_crcs=True)
                    summary = reader.get_summary()
                except Exception as err:
                    fh.close()
                    msg = f'{path}: corrupt MCAP file ({type(err).__name__}: {err})'
                    raise ReaderError(msg) from None
                if summary is None:
                    fh.close()
                    msg = f'{path}: the MCAP file has no summary; run `{_RECOVER_HINT} {path.parent}`'
                    raise ReaderError(msg)
                self._files.append(_File(path, fh, reader, summary))
                stats = summary.statistics
                for cid, channel in summary.channels.items():
                    schema = summary.schemas.get(channel.schema_id)
                    msgtype = schema.name if schema is not None else ''
                    if schema is not None:
                        self.definitions[msgtype] = schema.data.decode('utf-8', 'replace')
                    n = stats.channel_message_counts.get(cid, 0) if stats is not None else 0
                    counts[channel.topic] = counts.get(channel.topic, 0) + n
                    if channel.topic not in types:
                        types[channel.topic] = TopicInfo(
                            name=channel.topic, type=msgtype, serialization_format=channel.message_encoding,
                            offered_qos_profiles=qos_from_string(channel.metadata.get('offered_qos_profiles', '')),
                            type_description_hash=channel.metadata.get('topic_type_hash', ''))
        except BaseException:
            self.close()
            raise
        for name, topic in types.items():
            topic.message_count = counts.get(name, 0)
        self.topics = types

    def close(self) -> None:
        """Close the files."""
        for f in self._files:
            f.fh.close()
        self._files = []

    # -- summary ------------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Messages in the bag (from the MCAP statistics)."""
        return sum(t.message_count for t in self.topics.values())

    @property
    def start_ns(self) -> int:
        """Log time of the first message (0 if none)."""
        times = [f.summary.statistics.message_start_time for f in self._files
                 if f.summary.statistics is not None and f.summary.statistics.message_count]
        return min(times) if times else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message (0 if none)."""
        times = [f.summary.statistics.message_end_time for f in self._files
                 if f.summary.statistics is not None and f.summary.statistics.message_count]
        return max(times) if times else 0

    @property
    def duration_ns(self) -> int:
        """Last minus first log time."""
        return self.end_ns - self.start_ns

    @property
    def compression(self) -> str:
        """The chunk compressions used, comma-separated ('' for none)."""
        names = sorted({ci.compression for f in self._files for ci in f.summary.chunk_indexes})
        return ','.join(names)

    # -- messages -----------------------------------------------------------------------------

    def _file_batches(self, f: _File, topics: list[str] | None, start_ns: int | None,
                      end_ns: int | None) -> Iterator[list[BagMessage]]:
        summary = f.summary
        channels = {cid: (ch.topic, summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else '')
                    for cid, ch in summary.channels.items() if topics is None or ch.topic in topics}
        stats = summary.statistics
        counted = {cid for cid, n in (stats.channel_message_counts.items() if stats is not None else ()) if n}
        indexed = {cid for ci in summary.chunk_indexes for cid in ci.message_index_offsets}
        if counted & set(channels) <= indexed:
            # every wanted channel's messages are in indexed chunks: the fast path (bag/chunks.py)
            yield from chunk_batches(f.fh, f.path, summary, channels, start_ns, end_ns)
            return
        try:  # a file written without chunks or message indexes (another tool's): the mcap library
            for schema, channel, message in f.reader.iter_messages(
                    topics=topics, starting_at=start_ns, ending_before=end_ns, log_time_order=True):
                yield [BagMessage(channel.topic, schema.name if schema is not None else '', message.log_time,
                                  message.data, message.publish_time)]
        except BagError:
            raise
        except Exception as err:
            what = 'a chunk fails its CRC' if type(err).__name__ == 'CRCValidationError' else \
                f'damaged chunk data: {err}'
            msg = (f'{f.path}: corrupt data ({what}); `walkassist bag check` names the damage, '
                   '`walkassist bag recover` keeps every intact chunk')
            raise ReaderError(msg) from None

    def _iter_file(self, f: _File, topics: list[str] | None, start_ns: int | None,
                   end_ns: int | None) -> Iterator[BagMessage]:
        for batch in self._file_batches(f, topics, start_ns, end_ns):
            yield from batch

    def _wanted(self, topics: Iterable[str] | None) -> list[str] | None:
        """``topics`` as a list (None: all), checked: the bag is open and holds each."""
        if not self._files:
            msg = f'{self.path}: the bag is not open'
            raise ReaderError(msg)
        wanted = None if topics is None else list(topics)
        if wanted is not None:
            unknown = [t for t in wanted if t not in self.topics]
            if unknown:
                msg = f'{self.path}: no topic {unknown[0]} in the bag (topics: {", ".join(sorted(self.topics))})'
                raise ReaderError(msg)
        return wanted

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages (of ``topics``, in [start_ns, end_ns)) in log-time order."""
        wanted = self._wanted(topics)
        iters = [self._iter_file(f, wanted, start_ns, end_ns) for f in self._files]
        if len(iters) == 1:
            yield from iters[0]
        else:
            yield from heapq.merge(*iters, key=lambda m: m.log_time_ns)

    def message_batches(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                        end_ns: int | None = None) -> Iterator[list[BagMessage]]:
        """:meth:`messages` a list at a time (a hot loop): the same messages, order and errors, at the same places."""
        wanted = self._wanted(topics)
        if len(self._files) == 1:
            yield from self._file_batches(self._files[0], wanted, start_ns, end_ns)
            return
        iters = [self._iter_file(f, wanted, start_ns, end_ns) for f in self._files]
        for m in heapq.merge(*iters, key=lambda m: m.log_time_ns):
            yield [m]  # several files: merged one message at a time

    def deserialize(self, message: BagMessage) -> Any:
        """The rclpy message object of ``message``."""
        from rclpy.serialization import deserialize_message

        cls = self._classes.get(message.type)
        if cls is None:
            cls = self._classes[message.type] = message_class(message.type)
        try:
            return deserialize_message(message.data, cls)
        except Exception as err:
            msg = f'{message.topic}: cannot deserialize {message.type} at {message.log_time_ns} ns ({err})'
            raise ReaderError(msg) from None


@dataclass
class TopicSummary:
    """One topic in :class:`BagInfo`."""

    name: str
    type: str
    count: int
    rate_hz: float
    serialization_format: str = 'cdr'


@dataclass
class BagInfo:
    """What ``walkassist bag info`` prints."""

    path: Path
    files: list[tuple[str, int]]
    storage: str
    compression: str
    ros_distro: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicSummary] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Duration, s."""
        return (self.end_ns - self.start_ns) * 1e-9


def info(path: str | os.PathLike[str]) -> BagInfo:
    """Topics, types, counts, duration and rates of the bag at ``path``."""
    with Reader(path) as reader:
        duration = reader.duration_ns * 1e-9
        topics = [TopicSummary(t.name, t.type, t.message_count,
                               (t.message_count - 1) / duration if duration > 0 and t.message_count > 1 else 0.0,
                               t.serialization_format)
                  for t in sorted(reader.topics.values(), key=lambda t: t.name)]
        return BagInfo(path=reader.path, files=[(f.name, f.stat().st_size) for f in reader.files], storage='mcap',
                       compression=reader.compression,
                       ros_distro=reader.metadata.ros_distro if reader.metadata is not None else '',
                       start_ns=reader.start_ns, end_ns=reader.end_ns, message_count=reader.message_count,
                       topics=topics)


def format_ns(ns: int) -> str:
    """Integer nanoseconds as seconds with all nine decimals, digit for digit (no float rounding)."""
    sign = '-' if ns < 0 else ''
    ns = abs(int(ns))
    return f'{sign}{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}'


def _size(n: int) -> str:
    value = float(n)
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if value < 1024 or unit == 'GiB':
            return f'{value:.1f} {unit}' if unit != 'B' else f'{n} B'
        value /= 1024
    return f'{n} B'


def format_info(bag: BagInfo) -> str:
    """``bag`` as text in the manner of ``ros2 bag info``."""
    width = max([len(t.name) for t in bag.topics] + [5])
    twidth = max([len(t.type) for t in bag.topics] + [4])
    lines = [
        f'Files:             {", ".join(name for name, _ in bag.files)}',
        f'Bag size:          {_size(sum(size for _, size in bag.files))}',
        f'Storage id:        {bag.storage}' + (f' (chunks: {bag.compression})' if bag.compression else ''),
        f'ROS Distro:        {bag.ros_distro or "-"}',
        f'Duration:          {format_ns(bag.end_ns - bag.start_ns)} s',
        f'Start:             {format_ns(bag.start_ns)} s ({bag.start_ns} ns)',
        f'End:               {format_ns(bag.end_ns)} s ({bag.end_ns} ns)',
        f'Messages:          {bag.message_count}',
        'Topic information:',
    ]
    for t in bag.topics:
        lines.append(f'  {t.name:<{width}}  {t.type:<{twidth}}  {t.count:>8} msgs  {t.rate_hz:>9.2f} Hz  '
                     f'{t.serialization_format}')
    return '\n'.join(lines)
