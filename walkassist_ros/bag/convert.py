"""Convert a sqlite3 bag (rosbag2's ``.db3``, Humble's default storage) to an MCAP bag.

Every message is copied byte for byte with its timestamp (as log and publish time), in
timestamp order; each topic keeps its name, type, serialization format, offered QoS
(the stored YAML text) and type_description_hash. Schemas come from the bag's own
``message_definitions`` table (Iron and later) or, where it has none (Humble), from the
installed ``.msg`` files as rosbag2_storage_mcap builds them; a type whose definition
is in neither is written without a schema (its bytes are still kept). metadata.yaml
keeps what the original said (version, ros_distro, custom_data, ...), with the storage,
file names, counts and times of the new bag.

The sqlite3 file is read with Python's ``sqlite3`` module (the tables ``topics``,
``messages`` and, if present, ``message_definitions``), opened read-only: the original
is never written. docs/bags.md says why walkassist converts rather than reading sqlite3
everywhere.
"""

from __future__ import annotations

import heapq
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import BagError, ReaderError, WriterError
from .metadata import dump_yaml, safe_load
from .msgdefs import message_definition, normalize_type
from .recover import _merged, _metadata_text, _shape_ok, _Topic, _write_text
from .storage_mcap import McapWriter
from .writer import LIBRARY, bag_file_name, prepare_directory

__all__ = ['ConvertResult', 'convert', 'sqlite_files']


@dataclass
class ConvertResult:
    """What :func:`convert` wrote."""

    source: Path
    out: Path
    file: Path
    messages: int
    topics: int
    #: Types written without a schema (no definition in the bag or installed).
    without_schema: list[str]

    def summary(self) -> str:
        """One line (two if some types have no schema)."""
        line = f'{self.source}: converted {self.messages} messages on {self.topics} topics to {self.file}'
        if self.without_schema:
            line += f'\n  written without a schema (no definition found): {", ".join(self.without_schema)}'
        return line


def sqlite_files(path: Path) -> tuple[Path, list[Path], dict[str, Any] | None]:
    """(bag directory, its .db3 files, its metadata mapping or None); ReaderError if it is no sqlite3 bag."""
    if not path.exists():
        msg = f'{path}: no such bag (the path does not exist)'
        raise ReaderError(msg)
    if path.is_file():
        if path.suffix != '.db3':
            msg = f'{path}: not a sqlite3 bag file (expected .db3)'
            raise ReaderError(msg)
        return path.parent, [path], None
    meta: dict[str, Any] | None = None
    meta_file = path / 'metadata.yaml'
    if meta_file.is_file():
        try:
            data = safe_load(meta_file.read_text(encoding='utf-8'))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
            msg = f'{meta_file}: unreadable ({type(err).__name__})'
            raise ReaderError(msg) from None
        info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
        if isinstance(info, dict):
            meta = info
            if meta.get('storage_identifier') not in (None, 'sqlite3'):
                msg = f'{path}: storage {meta.get("storage_identifier")!r}, not a sqlite3 bag'
                raise ReaderError(msg)
            if meta.get('compression_mode'):
                msg = f'{path}: rosbag2 file compression ({meta.get("compression_format")}) is not supported'
                raise ReaderError(msg)
            rel = meta.get('relative_file_paths')
            if isinstance(rel, list) and rel:
                files = [path / str(r) for r in rel]
                missing = [f.name for f in files if not f.is_file()]
                if missing:
                    msg = f'{path}: storage file {missing[0]} named in metadata.yaml is missing'
                    raise ReaderError(msg)
                return path, files, meta
    files = sorted(path.glob('*.db3'))
    if not files:
        msg = f'{path}: not a sqlite3 bag (no .db3 file)'
        raise ReaderError(msg)
    return path, files, meta


def _connect(file: Path) -> sqlite3.Connection:
    try:
        db = sqlite3.connect(f'{file.resolve().as_uri()}?mode=ro', uri=True)
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    except sqlite3.Error as err:
        msg = f'{file}: not a readable sqlite3 database ({err})'
        raise ReaderError(msg) from None
    if not {'topics', 'messages'} <= tables:
        db.close()
        msg = f'{file}: not a rosbag2 sqlite3 file (no topics and messages tables)'
        raise ReaderError(msg)
    return db


def _definitions(db: sqlite3.Connection) -> dict[str, tuple[str, str]]:
    """Map each type to (encoding, definition text) of the bag's message_definitions table (empty before Iron)."""
    tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    if 'message_definitions' not in tables:
        return {}
    out: dict[str, tuple[str, str]] = {}
    for msgtype, encoding, text in db.execute(
            'SELECT topic_type, encoding, encoded_message_definition FROM message_definitions ORDER BY id'):
        if text:
            out[str(msgtype)] = (str(encoding), str(text))
    return out


def convert(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *,
            overwrite: bool = False) -> ConvertResult:
    """Write the sqlite3 bag at ``path`` as an MCAP bag ``out`` (default ``<bag>_mcap``); see the module docstring."""
    source = Path(path)
    bag, files, meta = sqlite_files(source)
    out_dir = Path(out) if out is not None else (
        bag.with_name(f'{bag.name}_mcap') if source.is_dir() else source.with_name(f'{source.stem}_mcap'))
    if out_dir.resolve() == bag.resolve():
        msg = f'{out_dir}: the MCAP bag cannot be written into the sqlite3 bag'
        raise WriterError(msg)
    dbs = [_connect(f) for f in files]
    try:
        topics, rows, definitions = _read_topics(dbs)
        prepare_directory(out_dir, overwrite)
        target = out_dir / bag_file_name(out_dir)
        tmp = target.with_name(f'.{target.name}.converting')
        try:
            with tmp.open('wb') as fh:
                writer = McapWriter(fh, library=LIBRARY, flush_interval=float('inf'))
                channel_ids, without = _channels(writer, topics, definitions)
                count, start, end = _copy_messages(writer, dbs, rows, topics, channel_ids)
                merged_meta = _merged(_sqlite_meta(meta), list(topics.values()), count, start, end, target.name,
                                      out_dir)
                writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(merged_meta)})
                writer.finish()
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, target)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            msg = f'cannot write {target}: {err.strerror or err}'
            raise WriterError(msg) from None
        except sqlite3.Error as err:
            tmp.unlink(missing_ok=True)
            msg = f'{files[0]}: damaged sqlite3 data ({err})'
            raise ReaderError(msg) from None
    finally:
        for db in dbs:
            db.close()
    _write_text(out_dir / 'metadata.yaml', _metadata_text(merged_meta))
    return ConvertResult(source, out_dir, target, count, len(topics), without)


def _read_topics(dbs: list[sqlite3.Connection]) -> tuple[dict[str, _Topic], dict[tuple[int, int], str],
                                                         dict[str, tuple[str, str]]]:
    """The topics of every file (first definition of a name wins), (file, topic id) -> name, the definitions."""
    topics: dict[str, _Topic] = {}
    definitions: dict[str, tuple[str, str]] = {}
    rows: dict[tuple[int, int], str] = {}
    for k, db in enumerate(dbs):
        definitions.update(_definitions(db))
        cols = [r[1] for r in db.execute('PRAGMA table_info(topics)')]
        has_hash = 'type_description_hash' in cols
        query = ('SELECT id, name, type, serialization_format, offered_qos_profiles'
                 + (', type_description_hash' if has_hash else '') + ' FROM topics ORDER BY id')
        for row in db.execute(query):
            tid, name, msgtype, fmt, qos = row[:5]
            digest = str(row[5] or '') if has_hash else ''
            rows[(k, tid)] = str(name)
            if name not in topics:
                topics[name] = _Topic(str(name), str(msgtype), str(fmt), str(qos or ''), digest)
    return topics, rows, definitions


def _channels(writer: McapWriter, topics: dict[str, _Topic],
              definitions: dict[str, tuple[str, str]]) -> tuple[dict[str, int], list[str]]:
    """A schema per type (the bag's definition, else the installed one) and a channel per topic; types without."""
    schema_ids: dict[str, int] = {}
    channel_ids: dict[str, int] = {}
    without: list[str] = []
    for name, t in topics.items():
        if t.type not in schema_ids:
            encoding, text = definitions.get(t.type, ('ros2msg', ''))
            if not text:
                try:
                    text = message_definition(normalize_type(t.type))
                except BagError:
                    text = ''
            if text:
                schema_ids[t.type] = writer.add_schema(t.type, encoding or 'ros2msg', text.encode())
            else:
                schema_ids[t.type] = 0
                without.append(t.type)
        channel_ids[name] = writer.add_channel(name, t.encoding, schema_ids[t.type],
                                               {'offered_qos_profiles': t.qos, 'topic_type_hash': t.hash})
    return channel_ids, without


def _copy_messages(writer: McapWriter, dbs: list[sqlite3.Connection], rows: dict[tuple[int, int], str],
                   topics: dict[str, _Topic], channel_ids: dict[str, int]) -> tuple[int, int, int]:
    """Every message of every file in timestamp order; (count, first and last log time [ns])."""
    streams = [db.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id') for db in dbs]
    merged = heapq.merge(*[((ts, k, tid, data) for tid, ts, data in cur) for k, cur in enumerate(streams)],
                         key=lambda r: r[0])
    count, start, end = 0, 0, 0
    for ts, k, tid, data in merged:
        name = rows.get((k, tid))
        if name is None:
            continue  # a message of no topic: rosbag2 could not read it either
        ts = int(ts)
        writer.add_message(channel_ids[name], ts, bytes(data), ts)
        topics[name].count += 1
        if count == 0:
            start = ts
        end = max(end, ts)
        count += 1
    return count, start, end


def _sqlite_meta(meta: dict[str, Any] | None) -> dict[str, Any] | None:
    """The original metadata with the storage changed to mcap (None stays None: rebuilt)."""
    if meta is None or not _shape_ok(meta):
        return None
    out = dict(meta)
    out['storage_identifier'] = 'mcap'
    return out
