"""Canonical CDR: rclpy's serialization with its alignment padding set to zero and no trailing bytes.

rclpy's ``serialize_message`` (Fast CDR) leaves the alignment padding between fields
uninitialised: the same message serializes to different bytes from one call to the
next (e.g. the three bytes after an empty ``frame_id``). A replay must give
byte-identical bags, so :func:`canonical_function` walks the serialized data along the
type description (rosidl's ``.json``, as :mod:`walkassist_ros.bag.cdr` does), zeroes every
padding byte and cuts the data at its exact end. The walker is generated Python code per
type, a few microseconds per walker message.
"""

from __future__ import annotations

import itertools
import struct
from collections.abc import Callable
from functools import cache
from typing import Any

from .errors import BagError
from .msgdefs import normalize_type, type_description

__all__ = ['canonical', 'canonical_function']

_SIZES = {2: 1, 3: 1, 4: 2, 5: 2, 6: 4, 7: 4, 8: 8, 9: 8, 10: 4, 11: 8, 13: 1, 15: 1, 16: 1}
_NESTED = 1
_STRINGS = frozenset({17, 19, 21})

CanonicalFunction = Callable[[bytes], bytes]


class _Gen:
    """Generates one zeroing walker function per nested type: ``f(b, p, u) -> p`` (p: offset after the header)."""

    def __init__(self, types: dict[str, list[dict[str, Any]]]) -> None:
        self.types = types
        self.funcs: dict[str, str] = {}
        self.sources: list[str] = []
        self.names = itertools.count()

    def func(self, typename: str) -> str:
        if typename not in self.funcs:
            name = f'_z{len(self.funcs)}'
            self.funcs[typename] = name
            lines: list[str] = []
            try:
                fields = self.types[typename]
            except KeyError:
                msg = f'type description of {typename} is missing'
                raise BagError(msg) from None
            for f in fields:
                self.field(f['type'], lines, '    ')
            body = '\n'.join(lines) if lines else '    pass'
            self.sources.append(f'def {name}(b, p, u):\n{body}\n    return p\n')
        return self.funcs[typename]

    @staticmethod
    def align(a: int, lines: list[str], ind: str) -> None:
        if a > 1:
            lines.append(f'{ind}q = (p + {a - 1}) & -{a}')
            lines.append(f'{ind}if q != p:')
            lines.append(f'{ind}    b[p + 4:q + 4] = Z[:q - p]')
            lines.append(f'{ind}    p = q')

    def element(self, base: int, ftype: dict[str, Any], lines: list[str], ind: str) -> None:
        if base in _SIZES:
            self.align(_SIZES[base], lines, ind)
            lines.append(f'{ind}p += {_SIZES[base]}')
        elif base in _STRINGS:
            self.align(4, lines, ind)
            lines.append(f'{ind}p += 4 + u(b, p + 4)[0]')
        elif base == _NESTED:
            lines.append(f'{ind}p = {self.func(str(ftype["nested_type_name"]))}(b, p, u)')
        else:
            msg = f'field type id {base} is not supported'
            raise BagError(msg)

    def field(self, ftype: dict[str, Any], lines: list[str], ind: str) -> None:
        tid = int(ftype['type_id'])
        base, kind = tid % 48, tid // 48  # kind 0 scalar, 1 array, 2 bounded seq, 3 seq
        if kind == 0:
            self.element(base, ftype, lines, ind)
            return
        if kind > 3:
            msg = f'field type id {tid} is not supported'
            raise BagError(msg)
        if kind == 1:
            count = str(int(ftype.get('capacity', 0)))
        else:
            count = f'n{next(self.names)}'
            self.align(4, lines, ind)
            lines.append(f'{ind}{count}, = u(b, p + 4)')
            lines.append(f'{ind}p += 4')
        if base in _SIZES:
            lines.append(f'{ind}if {count}:')
            self.align(_SIZES[base], lines, ind + '    ')
            lines.append(f'{ind}    p += {count} * {_SIZES[base]}')
        else:
            lines.append(f'{ind}for _ in range({count}):')
            self.element(base, ftype, lines, ind + '    ')


@cache
def canonical_function(typename: str) -> CanonicalFunction:
    """A function ``f(data) -> bytes``: CDR ``data`` of ``typename`` with zero padding, cut at its exact end."""
    full = normalize_type(typename)
    gen = _Gen(type_description(full))
    top = gen.func(full)
    namespace: dict[str, Any] = {'Z': bytes(8)}
    exec('\n'.join(gen.sources), namespace)  # noqa: S102 - code generated from type descriptions
    walker = namespace[top]
    le = struct.Struct('<I').unpack_from
    be = struct.Struct('>I').unpack_from

    def canon(data: bytes) -> bytes:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            msg = f'{full}: not CDR data (encapsulation {bytes(data[:2]).hex()})'
            raise BagError(msg)
        b = bytearray(data)
        try:
            end = walker(b, 0, le if data[1] else be) + 4
        except struct.error as err:
            msg = f'{full}: CDR data truncated ({len(data)} bytes)'
            raise BagError(msg) from err
        if end > len(data):
            msg = f'{full}: CDR data truncated ({len(data)} bytes, needs {end})'
            raise BagError(msg)
        del b[end:]
        return bytes(b)

    return canon


def canonical(data: bytes, typename: str) -> bytes:
    """``data`` (CDR of ``typename``) with zero padding, cut at its exact end."""
    return canonical_function(typename)(data)
