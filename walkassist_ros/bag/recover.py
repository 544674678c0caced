"""Repair a bag: keep every intact chunk of a damaged or unfinished MCAP file, say what was lost.

:func:`recover` reads the bag's MCAP file with :func:`walkassist_ros.bag.scan.scan_file`
(every chunk, resynchronising after a damaged record), then:

- a healthy bag (complete file, every CRC, size and index right, metadata.yaml
  present and agreeing) is left as it is: nothing is written;
- a healthy MCAP file without metadata.yaml gets its metadata.yaml back (nothing else
  is touched);
- otherwise every message of every intact chunk (with its sequence number and
  publish time), every schema, channel and metadata record that survived, goes into a
  new, complete MCAP file, in file order: by default a new bag beside the original
  (``<bag>_recovered``, or ``out``), with ``in_place`` in the original's place (the
  new file is written and fsynced first, then renamed over the old one;
  ``keep_original`` keeps the old one as ``*.mcap.orig``).

metadata.yaml keeps what the original said (read from metadata.yaml, or else from
the MCAP file's 'rosbag2' metadata record): version, ros_distro, custom_data, each
topic's QoS and type_description_hash, and any field this code does not know; only
the counts, times and file names are brought up to date. What was lost is reported
per damaged chunk: the topics, their counts and log-time ranges (from the message
index records that survived, else the chunk's own time range with the count
unknown), and in all per topic against the summary's statistics or metadata.yaml.
Times are integer nanoseconds.
"""

from __future__ import annotations

import copy
import os
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .check import metadata_problems
from .errors import BagError, ReaderError, WriterError
from .metadata import dump_yaml, parse_metadata, qos_from_string, safe_load
from .reader import format_ns
from .scan import FileScan, Problem, scan_file
from .storage_mcap import McapWriter
from .writer import LIBRARY, Topic, bag_file_name, build_metadata, prepare_directory

__all__ = ['Loss', 'RecoverResult', 'recover']


@dataclass
class Loss:
    """Messages lost in one place: per topic counts (None: unknown), their log-time range in ns (None: unknown)."""

    where: str
    counts: dict[str, int] | None
    start_ns: int | None = None
    end_ns: int | None = None
    #: Byte offset of the place in the file (-1: none).
    offset: int = -1

    @property
    def count(self) -> int | None:
        """Messages lost here (None: unknown)."""
        return sum(self.counts.values()) if self.counts is not None else None

    def __str__(self) -> str:
        """``N messages, log times A .. B s: /topic n, ...``."""
        what = f'{self.count} messages' if self.counts is not None else 'an unknown number of messages'
        if self.start_ns is not None and self.end_ns is not None:
            what += f', log times {format_ns(self.start_ns)} .. {format_ns(self.end_ns)} s'
        if self.counts:
            what += ': ' + ', '.join(f'{t} {n}' for t, n in sorted(self.counts.items()))
        return what


@dataclass
class RecoverResult:
    """What :func:`recover` did and found."""

    path: Path
    file: Path
    #: 'healthy' (nothing written), 'metadata' (metadata.yaml written) or 'rewritten'.
    action: str
    messages: int
    topics: int
    #: The bag directory written ('healthy': None) and its MCAP file.
    out: Path | None = None
    out_file: Path | None = None
    #: Messages the bag said it held (summary statistics or metadata.yaml), None if it says nothing.
    expected: int | None = None
    losses: list[Loss] = field(default_factory=list)
    #: Per topic: (messages recovered, messages the bag said it held).
    totals: dict[str, tuple[int, int]] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    lost_bytes: int = 0
    #: Where the kept metadata came from ('metadata.yaml', "the MCAP 'rosbag2' record", or '' when rebuilt).
    metadata_source: str = ''

    @property
    def rewritten(self) -> bool:
        """True if a new MCAP file was written."""
        return self.action == 'rewritten'

    @property
    def problem(self) -> str:
        """The first problem found ('' if none)."""
        return str(self.problems[0]) if self.problems else ''

    def summary(self) -> str:
        """What was done and lost, as lines for the command line."""
        if self.action == 'healthy':
            return (f'{self.path}: healthy ({self.messages} messages on {self.topics} topics; every chunk, CRC and '
                    'index checked); nothing written')
        if self.action == 'metadata':
            return (f'{self.path}: the MCAP file is healthy ({self.messages} messages on {self.topics} topics); '
                    f'wrote {self.out / "metadata.yaml" if self.out else "metadata.yaml"}')
        of = f' of {self.expected}' if self.expected is not None else ''
        lines = [f'{self.path}: recovered {self.messages}{of} messages on {self.topics} topics into {self.out_file}']
        covered = {loss.offset for loss in self.losses}
        shown = [p for p in self.problems if p.offset < 0 or p.offset not in covered]
        for p in shown[:20]:
            lines.append(f'  found: {p}')
        if len(shown) > 20:
            lines.append(f'  found: ... {len(shown) - 20} more problems')
        for loss in self.losses:
            lines.append(f'  lost in {loss.where}: {loss}')
        short = {t: v for t, v in self.totals.items() if v[0] != v[1]}
        if short:
            lines.append('  lost in all: ' + ', '.join(f'{t} {b - a} of {b}' for t, (a, b) in sorted(short.items())))
        elif self.expected is not None and self.messages == self.expected:
            lines.append('  lost: nothing (every message the bag lists was recovered)')
        if self.lost_bytes:
            lines.append(f'  unreadable: {self.lost_bytes} bytes')
        return '\n'.join(lines)


def _find_file(path: Path) -> tuple[Path, Path, bool]:
    """(bag directory, its MCAP file, whether the directory is the bag's own)."""
    if not path.exists():
        msg = f'{path}: no such bag (the path does not exist)'
        raise ReaderError(msg)
    if path.is_file():
        if path.name == 'metadata.yaml':
            return _find_file(path.parent)
        if path.suffix != '.mcap':
            msg = f'{path}: not a bag (expected a bag directory or an .mcap file)'
            raise ReaderError(msg)
        return path.parent, path, (path.parent / 'metadata.yaml').is_file()
    listed = _listed_files(path)
    if listed:
        if len(listed) > 1:
            msg = f'{path}: a split bag ({", ".join(listed)}); recover each file by its path'
            raise ReaderError(msg)
        file = path / listed[0]
        if file.is_file():
            return path, file, True
    expected = path / bag_file_name(path)
    if expected.is_file():
        return path, expected, True
    mcaps = sorted(path.glob('*.mcap'))
    if not mcaps:
        sqlite = sorted(path.glob('*.db3'))
        if sqlite:
            msg = f'{path}: a sqlite3 bag ({sqlite[0].name}); recover works on MCAP files only'
            raise ReaderError(msg)
        msg = f'{path}: not a bag (no .mcap file to recover)'
        raise ReaderError(msg)
    if len(mcaps) > 1:
        msg = f'{path}: several .mcap files ({", ".join(m.name for m in mcaps)}); recover one of them by its path'
        raise ReaderError(msg)
    return path, mcaps[0], True


def _listed_files(path: Path) -> list[str]:
    """The storage files metadata.yaml names ([] when it is missing or unreadable)."""
    try:
        data = safe_load((path / 'metadata.yaml').read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return []
    info = data.get('rosbag2_bagfile_information') if isinstance(data, Mapping) else None
    files = info.get('relative_file_paths') if isinstance(info, Mapping) else None
    return [str(f) for f in files] if isinstance(files, list) else []


def _raw_metadata(bag: Path, own_dir: bool, scan: FileScan) -> tuple[dict[str, Any] | None, str, str]:
    """(the original metadata mapping, where it came from, why metadata.yaml could not be used)."""
    why = ''
    meta_file = bag / 'metadata.yaml'
    if own_dir and meta_file.is_file():
        try:
            data = safe_load(meta_file.read_text(encoding='utf-8'))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
            why = f'{meta_file}: unreadable ({type(err).__name__})'
        else:
            info = data.get('rosbag2_bagfile_information') if isinstance(data, Mapping) else None
            if isinstance(info, Mapping) and _shape_ok(info):
                return dict(info), 'metadata.yaml', ''
            why = f'{meta_file}: not rosbag2 metadata of the expected shape'
    elif own_dir:
        why = f'{meta_file}: missing'
    for name, values in scan.metadata:
        if name == 'rosbag2' and 'serialized_metadata' in values:
            try:
                data = safe_load(values['serialized_metadata'])
            except yaml.YAMLError:
                continue
            if isinstance(data, Mapping) and 'rosbag2_bagfile_information' in data:
                data = data['rosbag2_bagfile_information']
            if isinstance(data, Mapping) and _shape_ok(data):
                return dict(data), "the MCAP 'rosbag2' record", why
    return None, '', why


def _shape_ok(info: Mapping[str, Any]) -> bool:
    """Whether the fields recover updates have the shapes rosbag2 gives them."""
    if not isinstance(info.get('version'), int):
        return False
    topics = info.get('topics_with_message_count', [])
    if topics is None:
        return True
    if not isinstance(topics, list):
        return False
    for entry in topics:
        if not (isinstance(entry, Mapping) and isinstance(entry.get('topic_metadata'), Mapping)
                and isinstance(entry['topic_metadata'].get('name'), str)):
            return False
    return True


@dataclass
class _Topic:
    name: str
    type: str
    encoding: str
    qos: str
    hash: str
    count: int = 0


def _topics(scan: FileScan) -> dict[int, _Topic]:
    out: dict[int, _Topic] = {}
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        out[cid] = _Topic(ch.topic, schema.name if schema is not None else '', ch.message_encoding,
                          ch.metadata.get('offered_qos_profiles', ''), ch.metadata.get('topic_type_hash', ''))
    return out


def _merged(raw: Mapping[str, Any] | None, topics: list[_Topic], count: int, start: int, end: int,
            file_name: str, bag: Path) -> dict[str, Any]:
    """The unwrapped metadata: the original's fields with counts, times and files brought up to date."""
    duration = max(end - start, 0) if count else 0
    start = start if count else 0
    if raw is None:
        built = build_metadata(bag, [Topic(t.name, t.type, 0, qos_from_string(t.qos), t.hash, t.encoding, t.count)
                                     for t in topics], count, start, end, file_name=file_name)
        return built.as_dict()
    d = copy.deepcopy(dict(raw))
    version = int(d['version'])
    d['message_count'] = count
    d['duration'] = {'nanoseconds': duration}
    d['starting_time'] = {'nanoseconds_since_epoch': start}
    entries = list(d.get('topics_with_message_count') or [])
    by_name = {t.name: t for t in topics}
    counts: dict[str, int] = {}
    for t in topics:
        counts[t.name] = counts.get(t.name, 0) + t.count
    seen = set()
    for entry in entries:
        name = entry['topic_metadata']['name']
        seen.add(name)
        entry['message_count'] = counts.get(name, 0)
    for name, t in by_name.items():
        if name in seen:
            continue
        qos: Any = qos_from_string(t.qos) if version >= 9 else t.qos
        tm: dict[str, Any] = {'name': name, 'type': t.type, 'serialization_format': t.encoding,
                              'offered_qos_profiles': qos}
        if version >= 8 or any('type_description_hash' in e['topic_metadata'] for e in entries):
            tm['type_description_hash'] = t.hash
        entries.append({'topic_metadata': tm, 'message_count': counts.get(name, 0)})
    d['topics_with_message_count'] = entries
    d['relative_file_paths'] = [file_name]
    if 'files' in d or version >= 5:
        d['files'] = [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}]
    return d


def _metadata_text(meta: Mapping[str, Any]) -> str:
    return dump_yaml({'rosbag2_bagfile_information': meta})


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f'.{path.name}.tmp')
    try:
        with tmp.open('w', encoding='utf-8') as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        msg = f'cannot write {path}: {err.strerror or err}'
        raise WriterError(msg) from None


def _losses(scan: FileScan, topics: dict[int, _Topic]) -> tuple[list[Loss], int]:
    losses: list[Loss] = []
    for chunk in scan.chunks:
        if chunk.intact:
            continue
        if chunk.problem.endswith('unreadable bytes'):
            where = f'bytes {chunk.offset} .. {chunk.end}'
        else:
            where = f'the chunk at byte {chunk.offset} ({chunk.problem})'
        if chunk.indexed:
            counts: dict[str, int] = {}
            times = []
            for cid, entries in chunk.indexed.items():
                topic = topics[cid].name if cid in topics else f'channel {cid}'
                counts[topic] = counts.get(topic, 0) + len(entries)
                times.extend(t for t, _ in entries)
            losses.append(Loss(where, counts, min(times, default=None), max(times, default=None), chunk.offset))
        elif chunk.maybe_chunk:
            known = chunk.times_known
            losses.append(Loss(where, None, chunk.start_ns if known else None, chunk.end_ns if known else None,
                               chunk.offset))
    orphans: dict[int, list[int]] = {}
    for cid, _, log_time, _, _ in scan.messages:
        if cid not in topics:
            orphans.setdefault(cid, []).append(log_time)
    for cid, times in sorted(orphans.items()):
        losses.append(Loss(f'channel {cid} (its channel record is lost)', {f'channel {cid}': len(times)},
                           min(times), max(times)))
    return losses, sum(b - a for a, b in scan.unreadable)


def _expected(scan: FileScan, raw: Mapping[str, Any] | None, topics: dict[int, _Topic]) -> dict[str, int] | None:
    """Messages per topic the bag said it held: the summary's statistics, else metadata.yaml."""
    summary = scan.summary
    if summary is not None and summary.statistics is not None:
        out: dict[str, int] = {}
        for cid, n in summary.statistics[8].items():
            name = topics[cid].name if cid in topics else f'channel {cid}'
            out[name] = out.get(name, 0) + n
        if sum(out.values()) == summary.statistics[0]:
            return out
    if raw is not None:
        try:
            return {str(e['topic_metadata']['name']): int(e.get('message_count', 0))
                    for e in raw.get('topics_with_message_count') or []}
        except (TypeError, ValueError, KeyError):
            return None
    return None


def _metadata_agrees(bag: Path, scan: FileScan) -> list[Problem]:
    """What metadata.yaml says that the MCAP file does not hold (empty when they agree)."""
    meta_file = bag / 'metadata.yaml'
    try:
        meta = parse_metadata(meta_file.read_text(encoding='utf-8'), str(meta_file))
    except (OSError, UnicodeDecodeError) as err:
        return [Problem(-1, f'{meta_file}: unreadable ({type(err).__name__})')]
    except BagError as err:
        return [Problem(-1, str(err))]
    out = metadata_problems(meta, meta_file, [scan])
    if meta.storage_identifier != 'mcap':
        out.append(Problem(-1, f'{meta_file}: storage_identifier {meta.storage_identifier!r}, the file is MCAP'))
    if scan.path.name not in meta.relative_file_paths:
        out.append(Problem(-1, f'{meta_file}: relative_file_paths does not name {scan.path.name}'))
    return out


def recover(path: str | os.PathLike[str], *, progress: Callable[[int, int], None] | None = None,
            compression: str | None = None, in_place: bool = False, out: str | os.PathLike[str] | None = None,
            overwrite: bool = False, keep_original: bool = False) -> RecoverResult:
    """Repair the bag at ``path``; see the module docstring.

    ``compression`` of the new chunks: None keeps the original's (zstd when it had
    none or several). ``out``: the new bag directory (default ``<bag>_recovered``),
    refused if it exists unless ``overwrite``. Raises ReaderError when nothing can be
    recovered, WriterError when the result cannot be written.
    """
    bag, file, own_dir = _find_file(Path(path))
    scan = scan_file(file)
    if scan.size == 0 or (scan.problems and scan.problems[0].offset == 0 and not scan.messages):
        msg = f'{file}: nothing to recover ({scan.problems[0].what if scan.problems else "empty"})'
        raise ReaderError(msg)
    if scan.profile and scan.profile != 'ros2':
        msg = f'{file}: MCAP profile {scan.profile!r} is not a ROS 2 bag'
        raise ReaderError(msg)
    topics = _topics(scan)
    for cid, *_ in scan.messages:
        if cid in topics:
            topics[cid].count += 1
    raw, source, why = _raw_metadata(bag, own_dir, scan)
    kept = [m for m in scan.messages if m[0] in topics]
    expected = _expected(scan, raw, topics)
    losses, lost_bytes = _losses(scan, topics)
    start = min((m[2] for m in kept), default=0)
    end = max((m[2] for m in kept), default=0)
    result = RecoverResult(bag, file, 'healthy', len(kept), len({t.name for t in topics.values()}),
                           expected=sum(expected.values()) if expected is not None else None, losses=losses,
                           problems=list(scan.problems), lost_bytes=lost_bytes, metadata_source=source)
    if expected is not None:
        got: dict[str, int] = {}
        for t in topics.values():
            got[t.name] = got.get(t.name, 0) + t.count
        result.totals = {name: (got.get(name, 0), n) for name, n in expected.items()}
    meta_problems = _metadata_agrees(bag, scan) if own_dir and (bag / 'metadata.yaml').is_file() else []
    if scan.healthy:
        if not own_dir:
            return result  # a lone .mcap file: healthy, and no bag directory to complete
        if not (bag / 'metadata.yaml').is_file():
            meta = _merged(raw, list(topics.values()), len(kept), start, end, file.name, bag)
            _write_text(bag / 'metadata.yaml', _metadata_text(meta))
            result.action, result.out, result.out_file = 'metadata', bag, file
            return result
        if not meta_problems:
            return result
    if scan.healthy:
        result.problems.extend(meta_problems)
    if not scan.channels:
        msg = f'{file}: nothing to recover (no channel record survived; {scan.problems[0] if scan.problems else ""})'
        raise ReaderError(msg)
    if not kept and not scan.healthy:
        msg = f'{file}: nothing to recover (no intact chunk; {scan.problems[0] if scan.problems else ""})'
        raise ReaderError(msg)
    if why and source:
        result.problems.append(Problem(-1, f'{why}; kept the metadata of {source}'))
    if in_place:
        target_dir, target = bag, file
    else:
        target_dir = Path(out) if out is not None else (
            bag.with_name(f'{bag.name}_recovered') if own_dir else file.with_name(f'{file.stem}_recovered'))
        prepare_directory(target_dir, overwrite)
        target = target_dir / bag_file_name(target_dir)
    meta = _merged(raw, list(topics.values()), len(kept), start, end, target.name, target_dir)
    if scan.healthy:  # only metadata.yaml disagreed: the MCAP file is copied as it is
        if not in_place:
            try:
                shutil.copyfile(file, target)
            except OSError as err:
                msg = f'cannot write {target}: {err.strerror or err}'
                raise WriterError(msg) from None
    else:
        _rewrite(scan, topics, target, meta, progress, compression, keep_original and in_place)
    _write_text(target_dir / 'metadata.yaml', _metadata_text(meta))
    result.action, result.out, result.out_file = 'rewritten', target_dir, target
    return result


def _chunk_compression(scan: FileScan) -> str:
    names = {c.compression for c in scan.chunks if c.intact}
    return names.pop() if len(names) == 1 else 'zstd'


def _rewrite(scan: FileScan, topics: dict[int, _Topic], target: Path, meta: Mapping[str, Any],
             progress: Callable[[int, int], None] | None, compression: str | None, keep_original: bool) -> None:
    tmp = target.with_name(f'.{target.name}.recovering')
    comp = _chunk_compression(scan) if compression is None else compression
    try:
        with tmp.open('wb') as fh:
            writer = McapWriter(fh, library=LIBRARY, profile=scan.profile or 'ros2', compression=comp,
                                flush_interval=float('inf'))
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for cid in sorted(topics):
                ch = scan.channels[cid]
                if ch.schema_id and ch.schema_id not in schema_ids and ch.schema_id in scan.schemas:
                    s = scan.schemas[ch.schema_id]
                    schema_ids[ch.schema_id] = writer.add_schema(s.name, s.encoding, s.data)
                channel_ids[cid] = writer.add_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                                      ch.metadata)
            total = len(scan.messages)
            for i, (cid, seq, log_time, pub_time, data) in enumerate(scan.messages):
                new = channel_ids.get(cid)
                if new is not None:
                    writer.add_message(new, log_time, data, pub_time, seq)
                if progress is not None and i % 10000 == 0:
                    progress(i, total)
            for name, values in scan.metadata:
                if name != 'rosbag2':
                    writer.add_metadata(name, values)
            writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(meta)})
            writer.finish()
            fh.flush()
            os.fsync(fh.fileno())
        if keep_original and target.exists():
            os.replace(target, target.with_name(target.name + '.orig'))
        os.replace(tmp, target)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        msg = f'cannot write {target}: {err.strerror or err}'
        raise WriterError(msg) from None
    if progress is not None:
        progress(len(scan.messages), len(scan.messages))
