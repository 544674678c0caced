"""Decode CDR into rclpy message objects without rclpy's per-field Python setters (the replay's hot path).

``rclpy.serialization.deserialize_message`` builds a message by calling the class (whose
``__init__`` builds every nested default first) and then setting each field through its
Python property; for the walker's 200 Hz inputs that is 20-30 us a message, the largest
single cost of a replay. :func:`message_decoder` generates, per message class, one Python
function that reads the little-endian CDR with ``struct`` and fills the classes' slots
directly (``object.__new__``, then ``_field = value``): the same objects (the same classes,
``float``/``int``/``str`` fields, ``array.array`` for sequences of numbers, ``numpy`` arrays
for fixed arrays of numbers, lists for the rest) at a fraction of the cost. Tests hold its
result equal to rclpy's, field by field, for every walker type and for random values.

What it does not decode (big-endian data, and field types the walker does not use:
wide strings, ``char``) goes to rclpy's own deserializer.
Truncated or malformed data raises :class:`~walkassist_ros.bag.errors.ReaderError`.
"""

from __future__ import annotations

import array
import itertools
import struct
import sys
from collections.abc import Callable
from functools import cache
from typing import Any

from .errors import ReaderError

__all__ = ['MessageDecoder', 'fast_decoder', 'message_decoder']

MessageDecoder = Callable[[bytes], Any]

#: rosidl basic type -> (struct code, size in bytes, array.array typecode, numpy dtype name).
_NUMERIC: dict[str, tuple[str, int, str, str]] = {
    'float': ('f', 4, 'f', 'float32'), 'double': ('d', 8, 'd', 'float64'),
    'int8': ('b', 1, 'b', 'int8'), 'uint8': ('B', 1, 'B', 'uint8'),
    'int16': ('h', 2, 'h', 'int16'), 'uint16': ('H', 2, 'H', 'uint16'),
    'int32': ('i', 4, 'i', 'int32'), 'uint32': ('I', 4, 'I', 'uint32'),
    'int64': ('q', 8, 'q', 'int64'), 'uint64': ('Q', 8, 'Q', 'uint64'),
}


class _Unsupported(Exception):
    """A field type this decoder leaves to rclpy."""


def numeric_run(fields: list[tuple[str, Any]]) -> list[tuple[str, Any]]:
    """The leading fields that are numeric scalars of non-increasing size."""
    from rosidl_parser import definition as d

    run: list[tuple[str, Any]] = []
    for field, t in fields:
        if not (isinstance(t, d.BasicType) and t.typename in _NUMERIC):
            break
        if run and _NUMERIC[t.typename][1] > _NUMERIC[run[-1][1].typename][1]:
            break
        run.append((field, t))
    return run


def message_class(t: Any) -> type:
    """The Python class of a rosidl NamespacedType (messages only)."""
    import importlib

    if len(t.namespaces) != 2 or t.namespaces[1] != 'msg':
        msg = f'nested type {"/".join([*t.namespaces, t.name])}'
        raise _Unsupported(msg)
    return getattr(importlib.import_module('.'.join(t.namespaces)), t.name)


class CodeGen:
    """What the generated decoder and encoder share: the namespace, the sources, one function per class.

    A subclass implements :meth:`func` (the name of the function for a class, its source
    appended to :attr:`sources`); :meth:`compile` runs the sources and returns the
    top-level function, or None if a field type is not supported.
    """

    def __init__(self, ns: dict[str, Any]) -> None:
        self.ns = ns
        self.sources: list[str] = []
        self.funcs: dict[type, str] = {}
        self.ids = itertools.count()

    def struct_fn(self, prefix: str, code: str, attr: str) -> str:
        """The namespace name of ``struct.Struct('<' + code).<attr>`` (pack, unpack_from)."""
        name = f'{prefix}_{code}'
        if name not in self.ns:
            self.ns[name] = getattr(struct.Struct('<' + code), attr)
        return name

    def func(self, cls: type) -> str:
        raise NotImplementedError

    def compile(self, cls: type) -> Callable[..., Any] | None:
        """The generated function of ``cls`` (little-endian hosts only), or None."""
        if sys.byteorder != 'little':
            return None
        try:
            top = self.func(cls)
        except _Unsupported:
            return None
        exec('\n'.join(self.sources), self.ns)  # noqa: S102 - code generated from the message classes
        return self.ns[top]  # type: ignore[no-any-return]


class _Gen(CodeGen):
    """Generates the decoding functions of one message class and the classes it nests."""

    def __init__(self) -> None:
        super().__init__({'NEW': object.__new__, 'ARR': array.array, 'U': struct.Struct('<I').unpack_from})

    def const(self, prefix: str, value: Any) -> str:
        for name, v in self.ns.items():
            if v is value and name.startswith(prefix):
                return name
        name = f'{prefix}{next(self.ids)}'
        self.ns[name] = value
        return name

    def unpack(self, code: str) -> str:
        return self.struct_fn('S', code, 'unpack_from')

    @staticmethod
    def align(n: int, lines: list[str], ind: str) -> None:
        if n > 1:
            lines.append(f'{ind}p += (4 - p) & {n - 1}')

    def func(self, cls: type) -> str:
        """Name of ``f(b, p) -> (message, p)`` decoding ``cls`` at offset ``p`` of ``b``."""
        if cls not in self.funcs:
            name = f'_d{len(self.funcs)}'
            self.funcs[cls] = name
            lines: list[str] = []
            var = self.obj(cls, lines, '    ')
            self.sources.append(f'def {name}(b, p):\n' + '\n'.join(lines) + f'\n    return {var}, p\n')
        return self.funcs[cls]

    def obj(self, cls: type, lines: list[str], ind: str) -> str:
        """Lines that build one ``cls`` object inline; returns its variable name."""
        var = f'o{next(self.ids)}'
        c = self.const('C', cls)
        lines.append(f'{ind}{var} = NEW({c})')
        lines.append(f'{ind}{var}._check_fields = {bool(cls()._check_fields)!r}')
        names = list(cls.get_fields_and_field_types())
        slot_types = cls.SLOT_TYPES
        if len(names) != len(slot_types):
            msg = f'{cls.__name__}: {len(names)} fields, {len(slot_types)} slot types'
            raise _Unsupported(msg)
        fields = list(zip(names, slot_types))
        k = 0
        while k < len(fields):
            run = numeric_run(fields[k:])
            if len(run) > 1:
                # non-increasing sizes: aligned once, every later field is aligned already
                self.align(_NUMERIC[run[0][1].typename][1], lines, ind)
                code = ''.join(_NUMERIC[t.typename][0] for _, t in run)
                targets = ', '.join(f'{var}._{f}' for f, _ in run)
                lines.append(f'{ind}{targets}, = {self.unpack(code)}(b, p)')
                lines.append(f'{ind}p += {struct.calcsize("<" + code)}')
                k += len(run)
                continue
            field, t = fields[k]
            lines.append(f'{ind}{var}._{field} = {self.value(t, lines, ind)}')
            k += 1
        return var

    def value(self, t: Any, lines: list[str], ind: str) -> str:
        """Lines that decode one value of rosidl type ``t``; returns the expression of the value."""
        from rosidl_parser import definition as d

        v = f'v{next(self.ids)}'
        if isinstance(t, d.BasicType) and t.typename in _NUMERIC:
            code, size, _, _ = _NUMERIC[t.typename]
            self.align(size, lines, ind)
            lines.append(f'{ind}{v}, = {self.unpack(code)}(b, p)')
            lines.append(f'{ind}p += {size}')
        elif isinstance(t, d.BasicType) and t.typename == 'boolean':
            lines.append(f'{ind}{v} = b[p] != 0')
            lines.append(f'{ind}p += 1')
        elif isinstance(t, d.BasicType) and t.typename == 'octet':
            lines.append(f'{ind}{v} = bytes(b[p:p + 1])')
            lines.append(f'{ind}p += 1')
        elif isinstance(t, (d.UnboundedString, d.BoundedString)):
            self.align(4, lines, ind)
            lines.append(f'{ind}n, = U(b, p)')
            lines.append(f'{ind}{v} = str(b[p + 4:p + 3 + n], "utf-8") if n else ""')
            lines.append(f'{ind}p += 4 + n')
        elif isinstance(t, d.NamespacedType):
            return self.obj(message_class(t), lines, ind)
        elif isinstance(t, d.Array):
            self.sequence(t.value_type, str(t.size), v, lines, ind, fixed=True)
        elif isinstance(t, (d.UnboundedSequence, d.BoundedSequence)):
            self.align(4, lines, ind)
            lines.append(f'{ind}n, = U(b, p)')
            lines.append(f'{ind}p += 4')
            if isinstance(t, d.BoundedSequence):
                lines.append(f'{ind}if n > {int(t.maximum_size)}:')
                lines.append(f'{ind}    raise ValueError("sequence of " + str(n) + " beyond its bound")')
            self.sequence(t.value_type, 'n', v, lines, ind, fixed=False)
        else:
            msg = f'field type {t!r}'
            raise _Unsupported(msg)
        return v

    def sequence(self, t: Any, count: str, v: str, lines: list[str], ind: str, *, fixed: bool) -> None:
        from rosidl_parser import definition as d

        if isinstance(t, d.BasicType) and t.typename in _NUMERIC:
            _, size, typecode, dtype = _NUMERIC[t.typename]
            if fixed:
                self.align(size, lines, ind)
                import numpy

                fb = self.const('FB', numpy.frombuffer)
                dt = self.const('DT', numpy.dtype(dtype))
                lines.append(f'{ind}{v} = {fb}(b, {dt}, {count}, p).copy()')
            else:
                if size > 1:  # no alignment after an empty sequence's length (as Fast CDR writes it)
                    lines.append(f'{ind}if {count}:')
                    self.align(size, lines, ind + '    ')
                lines.append(f'{ind}{v} = ARR({typecode!r}, b[p:p + {count} * {size}])')  # (frombytes)
            lines.append(f'{ind}p += {count} * {size}')
        elif isinstance(t, d.BasicType) and t.typename == 'boolean':
            lines.append(f'{ind}{v} = [x != 0 for x in b[p:p + {count}]]')
            lines.append(f'{ind}p += {count}')
        elif isinstance(t, d.BasicType) and t.typename == 'octet':
            lines.append(f'{ind}{v} = [bytes((x,)) for x in b[p:p + {count}]]')
            lines.append(f'{ind}p += {count}')
        elif isinstance(t, (d.UnboundedString, d.BoundedString)):
            lines.append(f'{ind}{v} = []')
            lines.append(f'{ind}for _ in range({count}):')
            s = self.value(t, lines, ind + '    ')
            lines.append(f'{ind}    {v}.append({s})')
        elif isinstance(t, d.NamespacedType):
            f = self.func(message_class(t))
            lines.append(f'{ind}{v} = []')
            lines.append(f'{ind}for _ in range({count}):')
            lines.append(f'{ind}    x, p = {f}(b, p)')
            lines.append(f'{ind}    {v}.append(x)')
        else:
            msg = f'sequence of {t!r}'
            raise _Unsupported(msg)


@cache
def fast_decoder(cls: type) -> MessageDecoder | None:
    """The generated decoder of message class ``cls`` (little-endian CDR only), or None if it has none."""
    body = _Gen().compile(cls)
    if body is None:
        return None
    name = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'

    def decode(data: bytes) -> Any:
        try:
            msg, end = body(data, 4)
        except (struct.error, ValueError, IndexError, UnicodeDecodeError) as err:
            msg = f'{name}: corrupt CDR data ({len(data)} bytes: {err})'
            raise ReaderError(msg) from None
        if end > len(data):
            msg = f'{name}: CDR data truncated ({len(data)} bytes, needs {end})'
            raise ReaderError(msg)
        return msg

    return decode


def message_decoder(cls: type) -> MessageDecoder:
    """``f(data) -> message``: CDR ``data`` to an object of ``cls``, equal to rclpy's ``deserialize_message``.

    Little-endian data of a type :func:`fast_decoder` handles takes the generated path;
    anything else goes through rclpy. Raises ReaderError on data that is not CDR of ``cls``.
    """
    from rclpy.serialization import deserialize_message

    fast = fast_decoder(cls)
    name = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'

    def slow(data: bytes) -> Any:
        try:
            return deserialize_message(data, cls)
        except Exception as err:  # noqa: BLE001 - rclpy raises several types on bad data
            msg = f'{name}: corrupt CDR data ({len(data)} bytes: {err})'
            raise ReaderError(msg) from None

    if fast is None:
        return slow

    def decode(data: bytes) -> Any:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            msg = f'{name}: not CDR data (encapsulation {bytes(data[:2]).hex()})'
            raise ReaderError(msg)
        return fast(data) if data[1] else slow(data)

    return decode
