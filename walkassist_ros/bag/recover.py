"""Complete a bag that a recorder left unfinished (killed: MCAP without summary or footer, no metadata.yaml).

:func:`recover` reads every whole record of the bag's MCAP file(s) from the start
(schemas, channels, messages inside complete chunks) up to the first truncated or
damaged one, writes them into a new, complete MCAP file (summary, footer and the
'rosbag2' metadata record) beside the old one, fsyncs it, puts it in the old one's
place, and writes metadata.yaml. A bag that is already complete is left as it is
(only a missing metadata.yaml is written).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .errors import ReaderError
from .metadata import dump_metadata, qos_from_string
from .reader import Reader
from .storage_mcap import McapWriter, Scan, scan
from .writer import LIBRARY, Topic, bag_file_name, build_metadata, write_metadata_file

__all__ = ['RecoverResult', 'recover']


@dataclass
class RecoverResult:
    """What :func:`recover` did."""

    path: Path
    file: Path
    #: True if the MCAP file was rewritten, False if it was complete already.
    rewritten: bool
    messages: int
    topics: int
    #: Bytes at the end of the old file that could not be used (the unfinished chunk), and why.
    lost_bytes: int
    problem: str

    def summary(self) -> str:
        """One line for the command line."""
        if not self.rewritten:
            return f'{self.path}: complete already ({self.messages} messages, {self.topics} topics); metadata.yaml written'
        lost = f'; {self.lost_bytes} bytes at the end were unusable ({self.problem})' if self.lost_bytes else ''
        return f'{self.path}: recovered {self.messages} messages on {self.topics} topics into {self.file.name}{lost}'


def _find_file(path: Path) -> tuple[Path, Path]:
    """(bag directory, its MCAP file)."""
    if not path.exists():
        msg = f'{path}: no such bag (the path does not exist)'
        raise ReaderError(msg)
    if path.is_file():
        if path.suffix != '.mcap':
            msg = f'{path}: not a bag (expected a bag directory or an .mcap file)'
            raise ReaderError(msg)
        return path.parent, path
    expected = path / bag_file_name(path)
    if expected.is_file():
        return path, expected
    mcaps = sorted(path.glob('*.mcap'))
    if not mcaps:
        msg = f'{path}: not a bag (no .mcap file to recover)'
        raise ReaderError(msg)
    if len(mcaps) > 1:
        msg = f'{path}: several .mcap files ({", ".join(m.name for m in mcaps)}); recover one of them by its path'
        raise ReaderError(msg)
    return path, mcaps[0]


def _rewrite(found: Scan, target: Path, progress: Callable[[int, int], None] | None,
             compression: str) -> tuple[list[Topic], int, int, int]:
    tmp = target.with_name(f'.{target.name}.recovering')
    topics: dict[int, Topic] = {}
    start = end = 0
    with tmp.open('wb') as fh:
        writer = McapWriter(fh, library=LIBRARY, compression=compression, flush_interval=1e9)
        schema_ids: dict[int, int] = {}
        for sid, schema in found.schemas.items():
            schema_ids[sid] = writer.add_schema(schema.name, schema.encoding, schema.data)
        for cid, channel in found.channels.items():
            schema = found.schemas.get(channel.schema_id)
            new = writer.add_channel(channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0),
                                     channel.metadata)
            topics[cid] = Topic(channel.topic, schema.name if schema is not None else '', new,
                                qos_from_string(channel.metadata.get('offered_qos_profiles', '')),
                                channel.metadata.get('topic_type_hash', ''), channel.message_encoding)
        total = len(found.messages)
        count = 0
        for i, (cid, seq, log_time, pub_time, data) in enumerate(found.messages):
            topic = topics.get(cid)
            if topic is None:
                continue  # a message whose channel record was lost
            writer.add_message(topic.channel_id, log_time, data, pub_time, seq)
            topic.message_count += 1
            count += 1
            if progress is not None and i % 10000 == 0:
                progress(i, total)
        start, end = writer.time_range()
        meta = build_metadata(target.parent, topics.values(), count, start, end, file_name=target.name)
        meta_text = dump_metadata(meta, wrapped=False)
        writer.add_metadata('rosbag2', {'serialized_metadata': meta_text})
        writer.finish()
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, target)
    if progress is not None:
        progress(total, total)
    return list(topics.values()), count, start, end


def recover(path: str | os.PathLike[str], *, progress: Callable[[int, int], None] | None = None,
            compression: str = 'zstd', keep_original: bool = False) -> RecoverResult:
    """Turn an unfinished bag at ``path`` into a complete one; see the module docstring."""
    bag, file = _find_file(Path(path))
    try:
        with file.open('rb') as fh:
            found = scan(fh)
    except OSError as err:
        msg = f'{file}: cannot read ({err.strerror})'
        raise ReaderError(msg) from None
    if found.size == 0 or (found.problem and found.stopped_at == 0):
        msg = f'{file}: nothing to recover ({found.problem})'
        raise ReaderError(msg)
    if found.profile and found.profile != 'ros2':
        msg = f'{file}: MCAP profile {found.profile!r} is not a ROS 2 bag'
        raise ReaderError(msg)
    if found.complete:
        try:
            with Reader(file) as reader:
                topics = [Topic(t.name, t.type, 0, t.offered_qos_profiles, t.type_description_hash,
                                t.serialization_format, t.message_count) for t in reader.topics.values()]
                meta = build_metadata(bag, topics, reader.message_count, reader.start_ns, reader.end_ns,
                                      file_name=file.name)
        except ReaderError as err:
            found.problem = f'data section complete, summary unusable: {err}'  # rewrite below
        else:
            write_metadata_file(bag, meta)
            return RecoverResult(bag, file, False, meta.message_count, len(topics), 0, '')
    if not found.channels:
        msg = f'{file}: nothing to recover (no channel record survived; {found.problem})'
        raise ReaderError(msg)
    if keep_original:
        backup = file.with_name(file.name + '.orig')
        backup.write_bytes(file.read_bytes())
    topics, count, start, end = _rewrite(found, file, progress, compression)
    meta = build_metadata(bag, topics, count, start, end, file_name=file.name)
    write_metadata_file(bag, meta)
    lost = found.size - found.stopped_at if not found.complete else 0
    return RecoverResult(bag, file, True, count, len(topics), lost, found.problem)
