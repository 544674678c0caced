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
    """QoS profiles (rclpy QoSProfile or dicts) as version-9 dicts (policy names in lower case)."""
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


def _ns(node: Any, key: str) -> int:
    if isinstance(node, Mapping):
        return int(node.get(key, 0) or 0)
    return int(node or 0)


def parse_metadata(text: str, source: str = 'metadata.yaml') -> BagMetadata:
    """Parse metadata.yaml text (wrapped or not); raise ReaderError naming ``source`` when it is not one."""
    try:
        data = safe_load(text)
    except yaml.YAMLError as err:
        msg = f'{source}: not valid YAML ({str(err).splitlines()[0]})'
        raise ReaderError(msg) from None
    if isinstance(data, Mapping) and 'rosbag2_bagfile_information' in data:
        data = data['rosbag2_bagfile_information']
    if not isinstance(data, Mapping) or 'version' not in data:
        msg = f'{source}: not rosbag2 metadata (no rosbag2_bagfile_information.version)'
        raise ReaderError(msg)
    try:
        topics = []
        for entry in data.get('topics_with_message_count') or []:
            tm = entry['topic_metadata']
            qos = tm.get('offered_qos_profiles') or []
            if isinstance(qos, str):
                qos = safe_load(qos) or []
            topics.append(TopicInfo(name=str(tm['name']), type=str(tm['type']),
                                    serialization_format=str(tm.get('serialization_format', 'cdr')),
                                    offered_qos_profiles=list(qos),
                                    type_description_hash=str(tm.get('type_description_hash', '') or ''),
                                    message_count=int(entry.get('message_count', 0))))
        files = [{'path': str(f['path']), 'starting_time_ns': _ns(f.get('starting_time'), 'nanoseconds_since_epoch'),
                  'duration_ns': _ns(f.get('duration'), 'nanoseconds'),
                  'message_count': int(f.get('message_count', 0))} for f in data.get('files') or []]
        return BagMetadata(
            storage_identifier=str(data.get('storage_identifier', '')),
            starting_time_ns=_ns(data.get('starting_time'), 'nanoseconds_since_epoch'),
            duration_ns=_ns(data.get('duration'), 'nanoseconds'),
            message_count=int(data.get('message_count', 0)),
            topics=topics,
            compression_format=str(data.get('compression_format', '') or ''),
            compression_mode=str(data.get('compression_mode', '') or ''),
            relative_file_paths=[str(p) for p in data.get('relative_file_paths') or []],
            files=files,
            custom_data={str(k): str(v) for k, v in (data.get('custom_data') or {}).items()},
            ros_distro=str(data.get('ros_distro', '') or ''),
            version=int(data['version']),
        )
    except (KeyError, TypeError, ValueError, AttributeError, yaml.YAMLError) as err:
        msg = f'{source}: malformed rosbag2 metadata ({type(err).__name__}: {err})'
        raise ReaderError(msg) from None


def qos_from_string(text: str) -> list[QosDict]:
    """The profiles of a channel's ``offered_qos_profiles`` string (empty list when unreadable)."""
    try:
        data = safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return list(data) if isinstance(data, Sequence) and not isinstance(data, str) else []
