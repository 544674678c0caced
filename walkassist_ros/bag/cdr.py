"""Walks over serialized CDR along a type description: the exact length, and canonical CDR.

rclpy's ``serialize_message`` can return a buffer longer than the CDR data (the
typesupport's size estimate, with uninitialised bytes at the end); independent bag
readers (rosbags) refuse a record with more than 3 trailing bytes. :func:`cdr_length`
walks the serialized data along the type description (rosidl's ``.json``) without
decoding values and returns where the last field ends; :func:`trim` cuts there.

rclpy (Fast CDR) also leaves the alignment padding between fields uninitialised: the
same message serializes to different bytes from one call to the next (e.g. the three
bytes after an empty ``frame_id``). A replay must give byte-identical bags, so
:func:`canonical` walks the same way, zeroes every padding byte and cuts the data at
its exact end.

Both walkers come from one generator (:class:`_Gen`): generated Python code per type (one
function per nested type that appears in a sequence or array), tracking the alignment
known at code-generation time, a few microseconds per walker message.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import cache
from typing import Any

from .errors import BagError
from .msgdefs import normalize_type, type_description

__all__ = ['canonical', 'canonical_function', 'cdr_length', 'length_function', 'trim']

# rosidl type_description_interfaces/FieldType ids: base + 48 (array), 96 (bounded sequence),
# 144 (unbounded sequence).
_SIZES = {2: 1, 3: 1, 4: 2, 5: 2, 6: 4, 7: 4, 8: 8, 9: 8, 10: 4, 11: 8, 13: 1, 15: 1, 16: 1}
_NESTED = 1
_STRINGS = frozenset({17, 19, 21})
_UNSUPPORTED = frozenset({12, 14, 18, 20, 22})  # long double and wide characters

LengthFunction = Callable[[bytes | bytearray | memoryview], int]
CanonicalFunction = Callable[[bytes], bytes]


class _Gen:
    """Generates the walker functions ``f(b, p, u) -> p`` (p: offset after the 4-byte header).

    Tracks the alignment known at code-generation time; with ``zero`` the walker also sets
    every padding byte of the bytearray ``b`` to zero (canonical CDR).
    """

    def __init__(self, types: dict[str, list[dict[str, Any]]], *, zero: bool = False) -> None:
        self.types = types
        self.zero = zero
        self.funcs: dict[str, str] = {}
        self.sources: list[str] = []

    def func(self, typename: str) -> str:
        if typename not in self.funcs:
            name = ('_z_' if self.zero else '_w_') + typename.replace('/', '_')
            self.funcs[typename] = name
            lines: list[str] = []
            # Inside a function the position's alignment is unknown.
            self.fields(typename, lines, '    ', (1, 0))
            body = '\n'.join(lines) if lines else '    pass'
            self.sources.append(f'def {name}(b, p, u):\n{body}\n    return p\n')
        return self.funcs[typename]

    def align(self, a: int, lines: list[str], ind: str, state: tuple[int, int]) -> tuple[int, int]:
        known, rest = state
        if a <= known:
            pad = (-rest) % a
            if pad:
                if self.zero:
                    lines.append(f'{ind}b[p + 4:p + {4 + pad}] = Z[:{pad}]')
                lines.append(f'{ind}p += {pad}')
            return known, (rest + pad) % known
        if self.zero:
            lines.append(f'{ind}q = (p + {a - 1}) & -{a}')
            lines.append(f'{ind}if q != p:')
            lines.append(f'{ind}    b[p + 4:q + 4] = Z[:q - p]')
            lines.append(f'{ind}    p = q')
        else:
            lines.append(f'{ind}p = (p + {a - 1}) & -{a}')
        return a, 0

    @staticmethod
    def add(n: int, state: tuple[int, int]) -> tuple[int, int]:
        known, rest = state
        return known, (rest + n) % known

    def fields(self, typename: str, lines: list[str], ind: str, state: tuple[int, int]) -> tuple[int, int]:
        try:
            fields = self.types[typename]
        except KeyError:
            msg = f'type description of {typename} is missing'
            raise BagError(msg) from None
        for field in fields:
            state = self.field(field['type'], lines, ind, state)
        return state

    def field(self, ftype: dict[str, Any], lines: list[str], ind: str, state: tuple[int, int]) -> tuple[int, int]:
        tid = int(ftype['type_id'])
        base, kind = tid % 48, tid // 48  # kind 0 scalar, 1 array, 2 bounded seq, 3 seq
        if base in _UNSUPPORTED or base == 0 or kind > 3:
            msg = f'field type id {tid} is not supported'
            raise BagError(msg)
        count = int(ftype.get('capacity', 0))
        if kind == 0:
            return self.one(base, ftype, lines, ind, state)
        if kind == 1:
            return self.many(base, ftype, str(count), lines, ind, state, static=count)
        state = self.align(4, lines, ind, state)
        lines.append(f'{ind}n, = u(b, p + 4)')
        lines.append(f'{ind}p += 4')
        state = self.add(4, state)
        return self.many(base, ftype, 'n', lines, ind, state, static=None)

    def one(self, base: int, ftype: dict[str, Any], lines: list[str], ind: str,
            state: tuple[int, int]) -> tuple[int, int]:
        if base in _SIZES:
            size = _SIZES[base]
            state = self.align(size, lines, ind, state)
            lines.append(f'{ind}p += {size}')
            return self.add(size, state)
        if base in _STRINGS:
            self.align(4, lines, ind, state)
            lines.append(f'{ind}p += 4 + u(b, p + 4)[0]')
            return 1, 0
        # nested: inline
        return self.fields(str(ftype['nested_type_name']), lines, ind, state)

    def many(self, base: int, ftype: dict[str, Any], count: str, lines: list[str], ind: str,
             state: tuple[int, int], static: int | None) -> tuple[int, int]:
        if base in _SIZES:
            size = _SIZES[base]
            if static is not None:
                if static == 0:
                    return state
                state = self.align(size, lines, ind, state)
                lines.append(f'{ind}p += {static * size}')
                return self.add(static * size, state)
            lines.append(f'{ind}if {count}:')
            self.align(size, lines, ind + '    ', (1, 0))
            lines.append(f'{ind}    p += {count} * {size}')
            return 1, 0
        # every element takes at least one byte: a count beyond the data is damage, not a loop of 4e9 turns
        # (a nested type of fixed-size fields reads nothing while it walks)
        lines.append(f'{ind}if {count} > len(b) - 4 - p:')
        lines.append(f'{ind}    raise E("a sequence of " + str({count}) + " elements beyond the data")')
        lines.append(f'{ind}for _ in range({count}):')
        if base in _STRINGS:
            self.align(4, lines, ind + '    ', (1, 0))
            lines.append(f'{ind}    p += 4 + u(b, p + 4)[0]')
        else:
            name = self.func(str(ftype['nested_type_name']))
            lines.append(f'{ind}    p = {name}(b, p, u)')
        return 1, 0


_LE = struct.Struct('<I').unpack_from
_BE = struct.Struct('>I').unpack_from


def _walker(full: str, *, zero: bool) -> Callable[[Any, int, Any], int]:
    gen = _Gen(type_description(full), zero=zero)
    top = gen.func(full)
    namespace: dict[str, Any] = {'Z': bytes(8), 'E': struct.error}
    exec('\n'.join(gen.sources), namespace)  # noqa: S102 - code generated from type descriptions
    return namespace[top]  # type: ignore[no-any-return]


@cache
def length_function(typename: str) -> LengthFunction:
    """A function ``f(data) -> int``: the exact length of CDR ``data`` of ``typename`` (header included)."""
    full = normalize_type(typename)
    walker = _walker(full, zero=False)
    le, be = _LE, _BE

    def length(data: bytes | bytearray | memoryview) -> int:
        if len(data) < 4:
            msg = f'{full}: {len(data)} bytes is too short for CDR data'
            raise BagError(msg)
        if data[0] != 0 or data[1] not in (0, 1):
            msg = f'{full}: unsupported CDR encapsulation {bytes(data[:2]).hex()}'
            raise BagError(msg)
        try:
            end: int = walker(data, 0, le if data[1] else be) + 4
        except struct.error as err:
            msg = f'{full}: CDR data truncated ({len(data)} bytes)'
            raise BagError(msg) from err
        if end > len(data):
            msg = f'{full}: CDR data truncated ({len(data)} bytes, needs {end})'
            raise BagError(msg)
        return end

    return length


def cdr_length(data: bytes | bytearray | memoryview, typename: str) -> int:
    """The exact length of CDR ``data`` of ``typename`` (the 4-byte header included)."""
    return length_function(typename)(data)


def trim(data: bytes, typename: str) -> bytes:
    """``data`` cut to its exact CDR length (unchanged if it has no trailing bytes)."""
    end = length_function(typename)(data)
    return data if end == len(data) else data[:end]


@cache
def canonical_function(typename: str) -> CanonicalFunction:
    """A function ``f(data) -> bytes``: CDR ``data`` of ``typename`` with zero padding, cut at its exact end."""
    full = normalize_type(typename)
    walker = _walker(full, zero=True)
    le, be = _LE, _BE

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
