"""Message definitions as rosbag2 stores them: ``ros2msg`` schema text, RIHS01 hash, type description.

Definitions are looked up the way ament does: ``share/<pkg>/msg/<Type>.msg`` (and the
``.json`` that rosidl generates beside it, with the type description and the RIHS01
hash) under each prefix of ``AMENT_PREFIX_PATH``, then under ``sys.prefix``.

The schema text is built as rosbag2_storage_mcap builds it: the type's own ``.msg``
text, then each dependency not yet included (sorted by name, depth first), each
preceded by a blank line, a line of 80 ``=`` and ``MSG: pkg/Type``.
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path
from typing import Any

from .errors import BagError

__all__ = ['find_share', 'message_definition', 'normalize_type', 'type_description', 'type_hash']

_TYPENAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
                         'int32', 'uint32', 'int64', 'uint64', 'string'})
_DELIMITER = '=' * 80 + '\n'


def _prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for extra in (sys.prefix, sys.base_prefix):
        if Path(extra) not in prefixes:
            prefixes.append(Path(extra))
    return prefixes


def find_share(package: str) -> Path:
    """The share directory of ``package`` (``<prefix>/share/<package>``)."""
    for prefix in _prefixes():
        share = prefix / 'share' / package
        if share.is_dir():
            return share
    msg = f'package {package!r} not found under AMENT_PREFIX_PATH or {sys.prefix}'
    raise BagError(msg)


def _split(typename: str) -> tuple[str, str, str]:
    match = _TYPENAME.match(typename)
    if not match:
        msg = f'not a message type name: {typename!r} (expected pkg/msg/Type)'
        raise BagError(msg)
    return match.group(1), match.group(2) or 'msg', match.group(3)


def normalize_type(typename: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` as ``pkg/msg/Type``."""
    package, namespace, name = _split(typename)
    return f'{package}/{namespace}/{name}'


def _interface_file(typename: str, ext: str) -> Path:
    package, namespace, name = _split(typename)
    path = find_share(package) / namespace / f'{name}{ext}'
    if not path.is_file():
        msg = f'no definition of {normalize_type(typename)} ({path} is missing)'
        raise BagError(msg)
    return path


@cache
def _msg_text(typename: str) -> str:
    return _interface_file(typename, '.msg').read_text(encoding='utf-8')


def _dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVES:
            continue
        deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


@cache
def message_definition(typename: str) -> str:
    """The full ``ros2msg`` text of ``typename`` with its dependencies, as rosbag2 writes it."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            msg = f'definition of {typename} nests too deeply'
            raise BagError(msg)
        text = _msg_text(name)
        out = text
        for dep in _dependencies(text, _split(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + _DELIMITER + f'MSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(typename, 50)


@cache
def _json(typename: str) -> dict[str, Any]:
    path = _interface_file(typename, '.json')
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError) as err:
        msg = f'cannot read {path}: {err}'
        raise BagError(msg) from err
    return data


@cache
def type_hash(typename: str) -> str:
    """The RIHS01 type hash of ``typename`` (from rosidl's ``.json``), or '' if there is none."""
    full = normalize_type(typename)
    try:
        data = _json(full)
    except BagError:
        return ''
    for entry in data.get('type_hashes', []):
        if entry.get('type_name') == full:
            return str(entry.get('hash_string', ''))
    return ''


@cache
def type_description(typename: str) -> dict[str, list[dict[str, Any]]]:
    """Fields of ``typename`` and of every type it references, by full type name (from the ``.json``)."""
    full = normalize_type(typename)
    desc = _json(full)['type_description_msg']
    out: dict[str, list[dict[str, Any]]] = {desc['type_description']['type_name']: desc['type_description']['fields']}
    for ref in desc.get('referenced_type_descriptions', []):
        out[ref['type_name']] = ref['fields']
    return out
