"""Write a bag directory as ``ros2 bag record -s mcap`` does on Jazzy.

``<bag>/metadata.yaml`` (rosbag2_bagfile_information version 9) and
``<bag>/<bag name>_0.mcap`` (profile ros2, ros2msg schemas with the full definition,
cdr messages, channel metadata offered_qos_profiles and topic_type_hash, and the
'rosbag2' metadata record with the serialized metadata).

Data reaches the operating system at least every ``flush_interval`` seconds
(default 0.5 s; a background thread closes a chunk that has been open that long
even when no message arrives, checking every tenth of the interval), so a process
killed with SIGKILL loses at most the last 0.55 s;
:func:`walkassist_ros.bag.recover` completes what it left.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from walkassist_ros import __version__

from .cdr import length_function
from .errors import BagError, WriterError
from .metadata import BagMetadata, TopicInfo, dump_metadata, qos_dicts, qos_string
from .msgdefs import message_definition, normalize_type, type_hash
from .storage_mcap import McapWriter

__all__ = ['LIBRARY', 'Topic', 'Writer', 'bag_file_name', 'prepare_directory', 'write_metadata_file']

#: The MCAP header's library string.
LIBRARY = f'walkassist_ros {__version__} (rosbag2-compatible MCAP writer)'
_BAG_FILES = ('metadata.yaml',)


def bag_file_name(path: Path) -> str:
    """The storage file name rosbag2 uses in bag directory ``path``: ``<name>_0.mcap``."""
    return f'{path.name}_0.mcap'


def prepare_directory(path: Path, overwrite: bool) -> None:
    """Create the bag directory; refuse an existing one unless ``overwrite`` (then remove its bag files only)."""
    if path.exists() or path.is_symlink():
        if not overwrite:
            msg = f'{path} exists; pass overwrite=True (walkassist: --overwrite) to replace it'
            raise WriterError(msg)
        if not path.is_dir():
            msg = f'{path} exists and is not a bag directory; not replacing it'
            raise WriterError(msg)
        entries = list(path.iterdir())
        strangers = [e.name for e in entries
                     if not (e.is_file() and (e.name in _BAG_FILES or '.mcap' in e.name or e.name.startswith('.')))]
        if strangers:
            msg = f'{path} is not a bag directory (it holds {", ".join(sorted(strangers)[:3])}); not replacing it'
            raise WriterError(msg)
        for entry in entries:
            entry.unlink()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        msg = f'cannot create bag directory {path}: {err.strerror}'
        raise WriterError(msg) from None


def write_metadata_file(path: Path, meta: BagMetadata) -> None:
    """Write ``path/metadata.yaml`` atomically (temporary file, fsync, rename)."""
    target = path / 'metadata.yaml'
    tmp = path / '.metadata.yaml.tmp'
    try:
        with tmp.open('w', encoding='utf-8') as fh:
            fh.write(dump_metadata(meta))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except OSError as err:
        msg = f'cannot write {target}: {err.strerror}'
        raise WriterError(msg) from None


@dataclass
class Topic:
    """A topic of the bag being written."""

    name: str
    type: str
    channel_id: int
    offered_qos_profiles: list[dict[str, Any]]
    type_description_hash: str
    serialization_format: str = 'cdr'
    message_count: int = 0


class Writer:
    """A rosbag2 (MCAP) bag writer.

    ``Writer(path)`` then :meth:`open` (or use it as a context manager), :meth:`add_topic`,
    :meth:`write` serialized CDR (or :meth:`write_message` an rclpy message), :meth:`close`.
    Never replaces an existing path unless ``overwrite``. Thread-safe.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False, compression: str = 'zstd',
                 chunk_size: int = 1 << 20, flush_interval: float = 0.5, fsync: bool = False,
                 trim: bool = True, custom_data: Mapping[str, str] | None = None, autoflush: bool = True) -> None:
        """Configure a bag at ``path`` (a directory, created by :meth:`open`)."""
        if flush_interval <= 0:
            msg = f'flush_interval must be > 0 s, got {flush_interval}'
            raise WriterError(msg)
        self.path = Path(path)
        self.file = self.path / bag_file_name(self.path)
        self.overwrite = overwrite
        self.compression = compression
        self.chunk_size = chunk_size
        self.flush_interval = flush_interval
        self.fsync = fsync
        self.trim = trim
        self.custom_data = dict(custom_data or {})
        self.autoflush = autoflush
        self.topics: dict[str, Topic] = {}
        #: Messages cut to their exact CDR length (they had trailing padding).
        self.trimmed = 0
        self._schemas: dict[str, int] = {}
        self._lengths: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._fh: BinaryIO | None = None
        self._mcap: McapWriter | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._final_count = 0

    # -- life cycle ---------------------------------------------------------------------------

    def open(self) -> Writer:
        """Create the directory and the MCAP file; start the periodic flush."""
        if self._mcap is not None or self._closed:
            msg = f'bag {self.path} is already open or closed'
            raise WriterError(msg)
        prepare_directory(self.path, self.overwrite)
        try:
            self._fh = self.file.open('xb')
        except OSError as err:
            msg = f'cannot create {self.file}: {err.strerror}'
            raise WriterError(msg) from None
        self._mcap = McapWriter(self._fh, library=LIBRARY, compression=self.compression, chunk_size=self.chunk_size,
                                flush_interval=self.flush_interval, fsync=self.fsync)
        if self.autoflush:
            self._thread = threading.Thread(target=self._flusher, name=f'bag-flush-{self.path.name}', daemon=True)
            self._thread.start()
        return self

    def __enter__(self) -> Writer:
        """Open (if not yet) and return the writer."""
        if self._mcap is None:
            self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close the bag (also after an exception: what was written is kept)."""
        self.close()

    def _flusher(self) -> None:
        period = min(max(self.flush_interval / 10.0, 0.01), 1.0)
        while not self._stop.wait(period):
            with self._lock:
                if self._mcap is not None and self._mcap.due():
                    self._mcap.flush()

    def _writer(self) -> McapWriter:
        if self._mcap is None:
            msg = f'bag {self.path} is not open' if not self._closed else f'bag {self.path} is closed'
            raise WriterError(msg)
        return self._mcap

    # -- content ------------------------------------------------------------------------------

    def add_topic(self, name: str, msgtype: str, qos: Iterable[Any] = (), *, serialization_format: str = 'cdr',
                  type_description_hash: str | None = None) -> Topic:
        """Register a topic (``pkg/msg/Type``, offered QoS profiles as rclpy QoSProfile or dicts)."""
        with self._lock:
            mcap = self._writer()
            if name in self.topics:
                topic = self.topics[name]
                if topic.type != normalize_type(msgtype):
                    msg = f'topic {name} is already in the bag with type {topic.type}, not {msgtype}'
                    raise WriterError(msg)
                return topic
            try:
                full = normalize_type(msgtype)
                hash_ = type_hash(full) if type_description_hash is None else type_description_hash
                schema_id = self._schemas.get(full)
                if schema_id is None:
                    text = message_definition(full)
                    schema_id = mcap.add_schema(full, 'ros2msg', text.encode('utf-8'))
                    self._schemas[full] = schema_id
            except BagError as err:
                msg = f'topic {name}: {err}'
                raise WriterError(msg) from None
            profiles = qos_dicts(qos)
            channel_id = mcap.add_channel(name, serialization_format, schema_id,
                                          {'offered_qos_profiles': qos_string(profiles), 'topic_type_hash': hash_})
            topic = Topic(name, full, channel_id, profiles, hash_, serialization_format)
            self.topics[name] = topic
            if self.trim and serialization_format == 'cdr':
                try:
                    self._lengths[name] = length_function(full)
                except (BagError, KeyError, ValueError):
                    self._lengths[name] = None  # no type description: stored unchanged
            return topic

    def _topic(self, topic: str) -> Topic:
        try:
            return self.topics[topic]
        except KeyError:
            msg = f'topic {topic} was not added to bag {self.path} (add_topic first)'
            raise WriterError(msg) from None

    @staticmethod
    def _negative(topic: str, log_time_ns: int) -> WriterError:
        msg = f'{topic}: negative log time {log_time_ns} ns'
        return WriterError(msg)

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None) -> None:
        """Append one serialized message (cut to its exact CDR length if it has trailing padding)."""
        length = self._lengths.get(topic)
        if length is not None:
            try:
                end = length(data)
            except BagError:
                end = len(data)  # malformed CDR: stored as received
            if end < len(data):
                data = data[:end]
                self.trimmed += 1
        with self._lock:
            mcap = self._writer()
            entry = self._topic(topic)
            if log_time_ns < 0:
                raise self._negative(topic, log_time_ns)
            entry.message_count += 1
            mcap.add_message(entry.channel_id, log_time_ns, data,
                             log_time_ns if publish_time_ns is None else publish_time_ns)

    def appender(self, topic: str, *, locked: bool = True) -> Callable[[int, bytes], None]:
        """``append(log_time_ns, data)``: :meth:`write` for one topic, its lookups done once (data stored as given).

        For a hot loop (replay writes every input it hands over). A topic whose data
        :meth:`write` would trim gets :meth:`write` itself. ``locked=False``: the caller's one
        thread is the only one writing, so no lock is taken (a writer with ``autoflush``
        locks all the same: its flush thread writes too).
        """
        with self._lock:
            mcap = self._writer()
            entry = self._topic(topic)
        if self._lengths.get(topic) is not None:
            return lambda log_time_ns, data: self.write(topic, log_time_ns, data)
        lock, add, channel_id = self._lock, mcap.add_message, entry.channel_id

        def append(log_time_ns: int, data: bytes) -> None:
            if log_time_ns < 0:
                raise self._negative(topic, log_time_ns)
            with lock:
                if self._mcap is not mcap:
                    msg = f'bag {self.path} is closed'
                    raise WriterError(msg)
                entry.message_count += 1
                add(channel_id, log_time_ns, data, log_time_ns)

        def append_unlocked(log_time_ns: int, data: bytes) -> None:
            if log_time_ns < 0:
                raise self._negative(topic, log_time_ns)
            if self._mcap is not mcap:
                msg = f'bag {self.path} is closed'
                raise WriterError(msg)
            entry.message_count += 1
            add(channel_id, log_time_ns, data, log_time_ns)
        return append if locked or self.autoflush else append_unlocked

    def batch_appender(self, topics: Sequence[str], *, locked: bool = True) -> Callable[[int, Sequence[bytes]], None]:
        """``append(log_time_ns, datas)``: ``datas[i]`` to ``topics[i]``, all at that log time (:meth:`appender` each).

        For messages of one instant, written together (replay). ``locked`` as for
        :meth:`appender`; a topic :meth:`write` would trim makes it :meth:`write` each.
        """
        topics = list(topics)
        with self._lock:
            mcap = self._writer()
            entries = [self._topic(t) for t in topics]
        if any(self._lengths.get(t) is not None for t in topics):
            def write_each(log_time_ns: int, datas: Sequence[bytes]) -> None:
                for topic, data in zip(topics, datas, strict=True):
                    self.write(topic, log_time_ns, data)
            return write_each
        lock, add, channel_ids = self._lock, mcap.add_messages, [e.channel_id for e in entries]
        bumps = list({id(e): (e, topics.count(e.name)) for e in entries}.values())  # (topic entry, its messages)

        def add_all(log_time_ns: int, datas: Sequence[bytes]) -> None:
            if log_time_ns < 0 and topics:
                raise self._negative(topics[0], log_time_ns)
            if self._mcap is not mcap:
                msg = f'bag {self.path} is closed'
                raise WriterError(msg)
            add(channel_ids, log_time_ns, datas)  # (WriterError unless one data a topic)
            for entry, n in bumps:
                entry.message_count += n

        def append(log_time_ns: int, datas: Sequence[bytes]) -> None:
            with lock:
                add_all(log_time_ns, datas)
        return append if locked or self.autoflush else add_all

    def write_message(self, topic: str, message: Any, log_time_ns: int) -> None:
        """Serialize an rclpy message and append it."""
        from rclpy.serialization import serialize_message

        self.write(topic, log_time_ns, serialize_message(message))

    def flush(self) -> None:
        """Close the open chunk now and hand it to the operating system."""
        with self._lock:
            self._writer().flush()

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._mcap.message_count if self._mcap is not None else self._final_count

    def metadata(self) -> BagMetadata:
        """The bag's metadata as it stands."""
        return self._metadata(self._mcap)

    def _metadata(self, mcap: McapWriter | None) -> BagMetadata:
        count = mcap.message_count if mcap is not None else 0
        start, end = mcap.time_range() if mcap is not None else (0, 0)
        return build_metadata(self.path, list(self.topics.values()), count, start, end, self.custom_data)

    def close(self) -> None:
        """Write the 'rosbag2' metadata record, the summary and footer, then metadata.yaml."""
        if self._closed:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            self._closed = True
            mcap, self._mcap = self._mcap, None
            if mcap is None:
                return
            meta = self._metadata(mcap)
            self._final_count = mcap.message_count
            try:
                mcap.add_metadata('rosbag2', {'serialized_metadata': dump_metadata(meta, wrapped=False)})
                mcap.finish()
            finally:
                assert self._fh is not None
                self._fh.close()
            write_metadata_file(self.path, meta)


def build_metadata(path: Path, topics: Iterable[Topic | TopicInfo], count: int, start: int, end: int,
                   custom_data: Mapping[str, str] | None = None, file_name: str | None = None) -> BagMetadata:
    """metadata.yaml content of a one-file bag at ``path`` (storage file ``file_name``, default ``<name>_0.mcap``)."""
    infos = [TopicInfo(name=t.name, type=t.type, serialization_format=t.serialization_format,
                       offered_qos_profiles=list(t.offered_qos_profiles),
                       type_description_hash=t.type_description_hash, message_count=t.message_count)
             for t in topics]
    name = file_name or bag_file_name(path)
    duration = max(end - start, 0)
    return BagMetadata(starting_time_ns=start, duration_ns=duration, message_count=count, topics=infos,
                       relative_file_paths=[name],
                       files=[{'path': name, 'starting_time_ns': start, 'duration_ns': duration,
                               'message_count': count}],
                       custom_data=dict(custom_data or {}))
