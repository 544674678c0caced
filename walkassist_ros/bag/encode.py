"""Serialize rclpy message objects straight to canonical CDR (the replay's output path).

A replay writes what the controller publishes as canonical CDR (little-endian, zero
padding, cut at the exact end: :func:`walkassist_ros.bag.cdr.canonical`). Through rclpy that is
``serialize_message`` followed by the zeroing walk, 9-140 us a walker message.
:func:`canonical_encoder` generates, per message class, one Python function that packs the
fields with ``struct`` and writes zero padding as it goes: the same bytes (tests hold it to
``canonical(serialize_message(msg))`` for every walker type and for random values) at a
fraction of the cost. Types it does not handle (see :mod:`walkassist_ros.bag.decode`) go
through rclpy and the zeroing walk.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import cache
from typing import Any

from .cdr import canonical_function
from .decode import _NUMERIC, CodeGen, _Unsupported, message_class, numeric_run
from .errors import WriterError

__all__ = ['MessageEncoder', 'canonical_encoder', 'fast_encoder']

MessageEncoder = Callable[[Any], bytes]

_ZEROS = bytes(8)


class _Gen(CodeGen):
    """Generates ``f(m, o, p) -> p``: append the CDR of ``m`` to list ``o`` from offset ``p``.

    The payload starts at offset 4 (after the encapsulation header).
    """

    def __init__(self) -> None:
        super().__init__({'Z': _ZEROS, 'PU': struct.Struct('<I').pack})

    def pack(self, code: str) -> str:
        return self.struct_fn('P', code, 'pack')

    def dtype(self, name: str) -> str:
        import numpy

        const = f'DT_{name}'
        self.ns[const] = numpy.dtype(name)
        return const

    @staticmethod
    def align(n: int, lines: list[str], ind: str) -> None:
        if n > 1:
            lines.append(f'{ind}q = (4 - p) & {n - 1}')
            lines.append(f'{ind}if q:')
            lines.append(f'{ind}    o.append(Z[:q])')
            lines.append(f'{ind}    p += q')

    def func(self, cls: type) -> str:
        if cls not in self.funcs:
            name = f'_e{len(self.funcs)}'
            self.funcs[cls] = name
            lines: list[str] = []
            self.obj(cls, 'm', lines, '    ')
            self.sources.append(f'def {name}(m, o, p):\n' + '\n'.join(lines) + '\n    return p\n')
        return self.funcs[cls]

    def obj(self, cls: type, var: str, lines: list[str], ind: str) -> None:
        names = list(cls.get_fields_and_field_types())
        fields = list(zip(names, cls.SLOT_TYPES))
        if len(names) != len(cls.SLOT_TYPES):
            msg = f'{cls.__name__}: {len(names)} fields, {len(cls.SLOT_TYPES)} slot types'
            raise _Unsupported(msg)
        k = 0
        while k < len(fields):
            run = numeric_run(fields[k:])
            if run:
                self.align(_NUMERIC[run[0][1].typename][1], lines, ind)
                code = ''.join(_NUMERIC[t.typename][0] for _, t in run)
                values = ', '.join(f'{var}._{f}' for f, _ in run)
                lines.append(f'{ind}o.append({self.pack(code)}({values}))')
                lines.append(f'{ind}p += {struct.calcsize("<" + code)}')
                k += len(run)
                continue
            field, t = fields[k]
            self.value(t, f'{var}._{field}', lines, ind)
            k += 1

    def value(self, t: Any, expr: str, lines: list[str], ind: str) -> None:
        from rosidl_parser import definition as d

        if isinstance(t, d.BasicType) and t.typename in _NUMERIC:
            code, size, _, _ = _NUMERIC[t.typename]
            self.align(size, lines, ind)
            lines.append(f'{ind}o.append({self.pack(code)}({expr}))')
            lines.append(f'{ind}p += {size}')
        elif isinstance(t, d.BasicType) and t.typename == 'boolean':
            lines.append(f'{ind}o.append(b"\\x01" if {expr} else b"\\x00")')
            lines.append(f'{ind}p += 1')
        elif isinstance(t, d.BasicType) and t.typename == 'octet':
            lines.append(f'{ind}if len({expr}) != 1:')
            lines.append(f'{ind}    raise ValueError("an octet is one byte")')
            lines.append(f'{ind}o.append(bytes({expr}))')
            lines.append(f'{ind}p += 1')
        elif isinstance(t, (d.UnboundedString, d.BoundedString)):
            s = f's{next(self.ids)}'
            self.align(4, lines, ind)
            lines.append(f'{ind}{s} = {expr}.encode()')
            lines.append(f'{ind}o.append(PU(len({s}) + 1))')
            lines.append(f'{ind}o.append({s})')
            lines.append(f'{ind}o.append(Z[:1])')
            lines.append(f'{ind}p += len({s}) + 5')
        elif isinstance(t, d.NamespacedType):
            sub = message_class(t)
            v = f'm{next(self.ids)}'
            lines.append(f'{ind}{v} = {expr}')
            self.obj(sub, v, lines, ind)
        elif isinstance(t, d.Array):
            self.sequence(t.value_type, expr, t.size, lines, ind)
        elif isinstance(t, (d.UnboundedSequence, d.BoundedSequence)):
            self.align(4, lines, ind)
            lines.append(f'{ind}o.append(PU(len({expr})))')
            lines.append(f'{ind}p += 4')
            self.sequence(t.value_type, expr, None, lines, ind)
        else:
            msg = f'field type {t!r}'
            raise _Unsupported(msg)

    def sequence(self, t: Any, expr: str, size: int | None, lines: list[str], ind: str) -> None:
        from rosidl_parser import definition as d

        if size is not None:
            lines.append(f'{ind}if len({expr}) != {size}:')
            lines.append(f'{ind}    raise ValueError("array of " + str(len({expr})) + " elements, not {size}")')
        if isinstance(t, d.BasicType) and t.typename in _NUMERIC:
            _, width, typecode, dtype = _NUMERIC[t.typename]
            if size is None:
                lines.append(f'{ind}if len({expr}):')
                self.align(width, lines, ind + '    ')
                lines.append(f'{ind}    if {expr}.typecode != {typecode!r}:')
                lines.append(f'{ind}        raise ValueError("array of typecode " + {expr}.typecode)')
            else:
                self.align(width, lines, ind)
                lines.append(f'{ind}if {expr}.dtype != {self.dtype(dtype)}:')
                lines.append(f'{ind}    raise ValueError("array of dtype " + str({expr}.dtype))')
            lines.append(f'{ind}o.append({expr}.tobytes())')
            lines.append(f'{ind}p += len({expr}) * {width}')
        elif isinstance(t, d.BasicType) and t.typename in ('boolean', 'octet'):
            x = f'x{next(self.ids)}'
            if t.typename == 'boolean':
                lines.append(f'{ind}o.append(bytes([1 if {x} else 0 for {x} in {expr}]))')
            else:
                lines.append(f'{ind}o.append(b"".join({expr}))')
                lines.append(f'{ind}if len(o[-1]) != len({expr}):')
                lines.append(f'{ind}    raise ValueError("an octet is one byte")')
            lines.append(f'{ind}p += len({expr})')
        elif isinstance(t, (d.UnboundedString, d.BoundedString, d.NamespacedType)):
            x = f'x{next(self.ids)}'
            lines.append(f'{ind}for {x} in {expr}:')
            if isinstance(t, d.NamespacedType):
                lines.append(f'{ind}    p = {self.func(message_class(t))}({x}, o, p)')
            else:
                self.value(t, x, lines, ind + '    ')
        else:
            msg = f'sequence of {t!r}'
            raise _Unsupported(msg)


@cache
def fast_encoder(cls: type) -> MessageEncoder | None:
    """The generated canonical-CDR encoder of message class ``cls``, or None if it has none."""
    body = _Gen().compile(cls)
    if body is None:
        return None
    header = b'\x00\x01\x00\x00'
    join = b''.join

    def encode(msg: Any) -> bytes:
        o = [header]
        body(msg, o, 4)
        return join(o)

    return encode


def canonical_encoder(cls: type) -> MessageEncoder:
    """``f(msg) -> bytes``: canonical CDR of an object of ``cls``, equal to ``canonical(serialize_message(msg))``.

    Raises WriterError for a field value that CDR cannot carry (wrong length, type or range).
    """
    from rclpy.serialization import serialize_message

    name = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'
    canon = canonical_function(name)
    fast = fast_encoder(cls)

    def slow(msg: Any) -> bytes:
        return canon(serialize_message(msg))

    if fast is None:
        return slow

    def encode(msg: Any) -> bytes:
        if type(msg) is not cls:
            text = f'{name}: cannot serialize a {type(msg).__name__}'
            raise WriterError(text)
        try:
            return fast(msg)
        except (struct.error, ValueError, TypeError, AttributeError, UnicodeEncodeError):
            pass  # a value the generated code does not take as it is (a list for an array): rclpy decides
        try:
            return slow(msg)
        except Exception as err:  # noqa: BLE001 - rclpy raises several types
            text = f'{name}: cannot serialize ({type(err).__name__}: {err})'
            raise WriterError(text) from None

    return encode
