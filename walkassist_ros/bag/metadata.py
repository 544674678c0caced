"""rosbag2 metadata (``metadata.yaml``, version 9) and QoS profiles, written as Jazzy's rosbag2 writes them.

The YAML is emitted in yaml-cpp's block style (two-space indents, sequences
indented under their key, ``""`` for empty strings, ``~`` for an empty
custom_data), so that the files look like those of ``ros2 bag record``.
In version 9 ``offered_qos_profiles`` is a YAML list in metadata.yaml and a
YAML string of the same list in the MCAP channel metadata.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml

from .errors import ReaderError

#: libyaml's safe loader where PyYAML was built with it (the pure-Python one is ~10x slower).
_SAFE_LOADER: Any = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def safe_load(text: str) -> Any:
    """``yaml.safe_load`` through libyaml when available."""
    return yaml.load(text, Loader=_SAFE_LOADER)  # noqa: S506 - a safe loader


__all__ = [
    'VERSION', 'BagMetadata', 'TopicInfo', 'dump_metadata', 'dump_yaml', 'parse_metadata', 'qos_dicts',
    'qos_from_string', 'qos_string',
]

#: The metadata version Jazzy writes.
VERSION = 9

QosDict = dict[str, Any]


def _duration(value: Any) -> dict[str, int]:
    if isinstance(value, Mapping):
        return {'sec': int(value.get('sec', 0)), 'nsec': int(value.get('nsec', 0))}
    ns = int(getattr(value, 'nanoseconds', value or 0))
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def _policy(value: Any) -> str:
    name = getattr(value, 'name', value)
    return str(name).lower()


def qos_dicts(profiles: Iterable[Any]) -> list[QosDict]:
    """Convert QoS profiles (rclpy QoSProfile or dicts) to version-9 dicts (policy names in lower case)."""
    out: list[QosDict] = []
    for qos in profiles:
        get = qos.get if isinstance(qos, Mapping) else (lambda key, default=None, q=qos: getattr(q, key, default))
        out.append({
            'history': _policy(get('history', 'unknown')),
            'depth': int(get('depth', 0)),
            'reliability': _policy(get('reliability', 'unknown')),
            'durability': _policy(get('durability', 'unknown')),
            'deadline': _duration(get('deadline', 0)),
            'lifespan': _duration(get('lifespan', 0)),
            'liveliness': _policy(get('liveliness', 'unknown')),
            'liveliness_lease_duration': _duration(get('liveliness_lease_duration', 0)),
            'avoid_ros_namespace_conventions': bool(get('avoid_ros_namespace_conventions', False)),
        })
    return out


_PLAIN = re.compile(r'^[A-Za-z0-9_/.][A-Za-z0-9_/.\-+ ]*$')
_SPECIAL = frozenset({'true', 'false', 'yes', 'no', 'on', 'off', 'null', 'y', 'n', '~'})


def _scalar(value: Any) -> str:
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    if text and _PLAIN.match(text) and not text.endswith(' ') and text.lower() not in _SPECIAL:
        try:
            float(text)
        except ValueError:
            return text
    escaped = text.replace('\\', '\\\\').replace('"', '\\"').replace('\n', '\\n').replace('\t', '\\t')
    return f'"{escaped}"'


def _emit_map(data: Mapping[str, Any], indent: int, lines: list[str]) -> None:
    pad = ' ' * indent
    for key, value in data.items():
        if isinstance(value, Mapping) and value:
            lines.append(f'{pad}{key}:')
            _emit_map(value, indent + 2, lines)
        elif isinstance(value, (list, tuple)) and value:
            lines.append(f'{pad}{key}:')
            for item in value:
                if isinstance(item, Mapping) and item:
                    sub: list[str] = []
                    _emit_map(item, indent + 4, sub)
                    sub[0] = f'{pad}  - {sub[0][indent + 4:]}'
                    lines.extend(sub)
                else:
                    lines.append(f'{pad}  - {_scalar(item)}')
        elif isinstance(value, Mapping):
            lines.append(f'{pad}{key}: {{}}')
        elif isinstance(value, (list, tuple)):
            lines.append(f'{pad}{key}: []')
        else:
            lines.append(f'{pad}{key}: {_scalar(value)}')


def dump_yaml(data: Mapping[str, Any], indent: int = 0) -> str:
    """``data`` as block YAML in yaml-cpp's style (no trailing newline)."""
    lines: list[str] = []
    _emit_map(data, indent, lines)
    return '\n'.join(lines)


def qos_string(profiles: Iterable[Any]) -> str:
    """The YAML string of the profiles, as rosbag2 stores it in the MCAP channel metadata."""
    dicts = qos_dicts(profiles)
    if not dicts:
        return '[]'
    lines: list[str] = []
    for item in dicts:
        sub: list[str] = []
        _emit_map(item, 2, sub)
        sub[0] = '- ' + sub[0][2:]
        lines.extend(sub)
    return '\n'.join(lines)


@dataclass
class TopicInfo:
    """One topic of a bag: name, type, serialization format, offered QoS, type hash, message count."""

    name: str
    type: str
    serialization_format: str = 'cdr'
    offered_qos_profiles: list[QosDict] = field(default_factory=list)
    type_description_hash: str = ''
    message_count: int = 0


@dataclass
class BagMetadata:
    """The content of metadata.yaml (one storage file)."""

    storage_identifier: str = 'mcap'
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0
    topics: list[TopicInfo] = field(default_factory=list)
    compression_format: str = ''
    compression_mode: str = ''
    relative_file_paths: list[str] = field(default_factory=list)
    files: list[dict[str, Any]] = field(default_factory=list)
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = 'jazzy'
    version: int = VERSION

    def as_dict(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping, keys in rosbag2's order."""
        return {
            'version': self.version,
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': self.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': t.name, 'type': t.type, 'serialization_format': t.serialization_format,
                    'offered_qos_profiles': list(t.offered_qos_profiles),
                    'type_description_hash': t.type_description_hash,
                 }, 'message_count': t.message_count}
                for t in self.topics],
            'compression_format': self.compression_format,
            'compression_mode': self.compression_mode,
            'relative_file_paths': list(self.relative_file_paths),
            'files': [{'path': f['path'],
                       'starting_time': {'nanoseconds_since_epoch': int(f['starting_time_ns'])},
                       'duration': {'nanoseconds': int(f['duration_ns'])},
                       'message_count': int(f['message_count'])} for f in self.files],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }


def dump_metadata(meta: BagMetadata, wrapped: bool = True) -> str:
    """metadata.yaml text (``wrapped``) or the serialized_metadata of the MCAP 'rosbag2' record."""
    if wrapped:
        return dump_yaml({'rosbag2_bagfile_information': meta.as_dict()})
    return dump_yaml(meta.as_dict())


class _Shape:
    """Reads metadata fields, raising ReaderError naming the file, the field and what it must be."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, expected: str, value: Any) -> ReaderError:
        shown = repr(value)
        if len(shown) > 60:
            shown = shown[:57] + '...'
        msg = f'{self.source}: {where} must be {expected}, got {shown}'
        return ReaderError(msg)

    def mapping(self, node: Any, where: str, optional: bool = False) -> Mapping[str, Any]:
        if node is None and optional:
            return {}
        if not isinstance(node, Mapping):
            raise self.fail(where, 'a mapping', node)
        return node

    def seq(self, node: Any, where: str) -> list[Any]:
        if node is None:
            return []
        if not isinstance(node, list):
            raise self.fail(where, 'a list', node)
        return node

    def integer(self, node: Mapping[str, Any], key: str, where: str, default: int = 0) -> int:
        value = node.get(key, default)
        if value is None:
            return default
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise self.fail(f'{where}.{key}', 'an integer >= 0', value)
        return value

    def text(self, node: Mapping[str, Any], key: str, where: str, default: str = '') -> str:
        value = node.get(key, default)
        if value is None:
            return default
        if isinstance(value, (Mapping, list)):
            raise self.fail(f'{where}.{key}', 'a string', value)
        return str(value)

    def ns(self, node: Mapping[str, Any], key: str, inner: str, where: str) -> int:
        value = node.get(key)
        if value is None:
            return 0
        if isinstance(value, Mapping):
            return self.integer(value, inner, f'{where}.{key}')
        return self.integer(node, key, where)


def parse_metadata(text: str, source: str = 'metadata.yaml') -> BagMetadata:
    """Parse metadata.yaml text (wrapped or not); raise ReaderError naming ``source`` when it is not one.

    Every field is checked for its shape: a wrong one is one line naming the field and
    what it must be (no Python error text).
    """
    try:
        data = safe_load(text)
    except yaml.YAMLError as err:
        msg = f'{source}: not valid YAML ({str(err).splitlines()[0]})'
        raise ReaderError(msg) from None
    top = 'rosbag2_bagfile_information'
    if isinstance(data, Mapping) and top in data:
        data = data[top]
        if not isinstance(data, Mapping):
            raise _Shape(source).fail(top, 'a mapping of the bag information', data)
    if not isinstance(data, Mapping) or 'version' not in data:
        msg = f'{source}: not rosbag2 metadata (no {top}.version)'
        raise ReaderError(msg)
    sh = _Shape(source)
    where = top
    version = sh.integer(data, 'version', where)
    topics = []
    for i, entry in enumerate(sh.seq(data.get('topics_with_message_count'), f'{where}.topics_with_message_count')):
        at = f'{where}.topics_with_message_count[{i}]'
        entry = sh.mapping(entry, at)
        tm = sh.mapping(entry.get('topic_metadata'), f'{at}.topic_metadata')
        at_tm = f'{at}.topic_metadata'
        for key in ('name', 'type'):
            if not isinstance(tm.get(key), str) or not tm[key]:
                raise sh.fail(f'{at_tm}.{key}', 'a non-empty string', tm.get(key))
        qos = tm.get('offered_qos_profiles') or []
        if isinstance(qos, str):
            try:
                qos = safe_load(qos) or []
            except yaml.YAMLError:
                raise sh.fail(f'{at_tm}.offered_qos_profiles', 'a list of QoS profiles (or its YAML text)',
                              qos) from None
        if not isinstance(qos, list) or not all(isinstance(q, Mapping) for q in qos):
            raise sh.fail(f'{at_tm}.offered_qos_profiles', 'a list of QoS profiles', qos)
        topics.append(TopicInfo(name=tm['name'], type=tm['type'],
                                serialization_format=sh.text(tm, 'serialization_format', at_tm, 'cdr'),
                                offered_qos_profiles=list(qos),
                                type_description_hash=sh.text(tm, 'type_description_hash', at_tm),
                                message_count=sh.integer(entry, 'message_count', at)))
    files = []
    for i, f in enumerate(sh.seq(data.get('files'), f'{where}.files')):
        at = f'{where}.files[{i}]'
        f = sh.mapping(f, at)
        if not isinstance(f.get('path'), str):
            raise sh.fail(f'{at}.path', 'a file name', f.get('path'))
        files.append({'path': f['path'], 'starting_time_ns': sh.ns(f, 'starting_time', 'nanoseconds_since_epoch', at),
                      'duration_ns': sh.ns(f, 'duration', 'nanoseconds', at),
                      'message_count': sh.integer(f, 'message_count', at)})
    paths = sh.seq(data.get('relative_file_paths'), f'{where}.relative_file_paths')
    for i, rel in enumerate(paths):
        if not isinstance(rel, str) or not rel:
            raise sh.fail(f'{where}.relative_file_paths[{i}]', 'a file name', rel)
    custom = sh.mapping(data.get('custom_data'), f'{where}.custom_data', optional=True)
    return BagMetadata(
        storage_identifier=sh.text(data, 'storage_identifier', where),
        starting_time_ns=sh.ns(data, 'starting_time', 'nanoseconds_since_epoch', where),
        duration_ns=sh.ns(data, 'duration', 'nanoseconds', where),
        message_count=sh.integer(data, 'message_count', where),
        topics=topics,
        compression_format=sh.text(data, 'compression_format', where),
        compression_mode=sh.text(data, 'compression_mode', where),
        relative_file_paths=list(paths),
        files=files,
        custom_data={str(k): str(v) for k, v in custom.items()},
        ros_distro=sh.text(data, 'ros_distro', where),
        version=version,
    )


def qos_from_string(text: str) -> list[QosDict]:
    """The profiles of a channel's ``offered_qos_profiles`` string (empty list when unreadable)."""
    try:
        data = safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return list(data) if isinstance(data, Sequence) and not isinstance(data, str) else []
