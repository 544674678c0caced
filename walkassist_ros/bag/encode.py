"""Serialize rclpy message objects straight to canonical CDR (the replay's output path).

A replay writes what the controller publishes as canonical CDR (little-endian, zero
padding, cut at the exact end: :func:`walkassist_ros.bag.cdr.canonical`). Through rclpy that is
``serialize_message`` followed by the zeroing walk, 9-140 us a walker message.
:func:`canonical_encoder` generates, per message class, one Python function (nested messages
and the loops over sequences of them inline) that packs the fields with ``struct`` into one
bytearray and writes zero padding as it goes, computing only the padding that is not known
when the code is generated: the same bytes (tests hold it to ``canonical(serialize_message(msg))``
for every walker type, every message type of ROS's interface packages, random values) at a
fraction of the cost, 1 us an Odometry, 5 us a guidance status of 19 values. Types it does not
handle (see :mod:`walkassist_ros.bag.decode`) go through rclpy and the zeroing walk.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import cache
from typing import Any

from .cdr import canonical_function
from .decode import _NUMERIC, CodeGen, _Unsupported, message_class
from .errors import WriterError

__all__ = ['MessageEncoder', 'canonical_encoder', 'fast_encoder']

MessageEncoder = Callable[[Any], bytes]

#: Zero bytes: the padding written where the alignment is computed at run time.
_ZEROS = bytes(8)
#: The uint32 length prefixes of strings of 0..255 bytes (their terminating NUL counted).
_HEADS = tuple(struct.pack('<I', n + 1) for n in range(256))
#: A string's NUL and the zero padding after it to 2- and 4-byte alignment, by the string's byte length mod 2, 4.
_TAILS2 = tuple(b'\x00' + bytes((-(k + 1)) & 1) for k in range(2))
_TAILS4 = tuple(b'\x00' + bytes((-(k + 1)) & 3) for k in range(4))

#: What the generator knows of the output's length ``len(b)`` at a point of the code: ``len(b) % m == r``.
Known = tuple[int, int]
_UNKNOWN: Known = (1, 0)
Op = tuple[Any, ...]


def _meet(a: Known, b: Known) -> Known:
    """What is known on both of two paths."""
    m = min(a[0], b[0])
    while m > 1 and a[1] % m != b[1] % m:
        m //= 2
    return m, a[1] % m


def _advance(k: Known, n: int) -> Known:
    """``k`` after ``n`` more bytes."""
    return k[0], (k[1] + n) % k[0]


def _aligned(n: int) -> Known:
    """What is known after padding to ``n``-byte alignment (the payload starts at offset 4)."""
    return (n, 4 % n) if n > 1 else _UNKNOWN


class _Gen(CodeGen):
    """Generates ``f(m) -> bytes``: the encapsulation header and the CDR of ``m``, appended to one bytearray.

    A message is flattened into operations (nested messages inline, a loop per sequence or
    array of strings or messages), and the code follows them with the alignment known at
    code-generation time: known padding is written as ``x`` pad bytes of the ``struct``
    format that packs a run of numbers (across nested messages), or not at all; a string's
    NUL comes with the padding the next field needs (a table by the string's length mod 4,
    a string starting 4-aligned), and a loop whose last element padded for an element that
    does not follow cuts that padding once; only alignment not known is taken from ``len(b)``.
    """

    def __init__(self) -> None:
        super().__init__({'Z': _ZEROS, 'PU': struct.Struct('<I').pack, 'H': _HEADS, 'T2': _TAILS2, 'T4': _TAILS4,
                          'HDR': b'\x00\x01\x00\x00'})
        self.last_n = ''

    def dtype(self, name: str) -> str:
        import numpy

        const = f'DT_{name}'
        self.ns[const] = numpy.dtype(name)
        return const

    def packer(self, code: str) -> str:
        """The namespace name of the ``pack`` of ``struct.Struct('<' + code)``."""
        name = f'P_{code.replace("?", "o")}'
        if name not in self.ns:
            self.ns[name] = struct.Struct('<' + code).pack
        return name

    def func(self, cls: type) -> str:
        name = f'_e{len(self.funcs)}'
        self.funcs[cls] = name
        lines = ['    b = bytearray(HDR)']
        self.emit(self.flatten(cls, 'm'), (8, 4), 1, lines, '    ')
        self.sources.append(f'def {name}(m):\n' + '\n'.join(lines) + '\n    return bytes(b)\n')
        return name

    # -- the operations ------------------------------------------------------------------------------

    def flatten(self, cls: type, var: str) -> list[Op]:
        """The operations that write the ``cls`` held in ``var``, nested messages inline.

        ('bind', v, expr), ('num', struct code, size, expr), ('octet', expr), ('str', expr),
        ('numbers', expr, typename, size or None), ('loop', expr, size or None, x, body).
        """
        names = list(cls.get_fields_and_field_types())
        if len(names) != len(cls.SLOT_TYPES):
            msg = f'{cls.__name__}: {len(names)} fields, {len(cls.SLOT_TYPES)} slot types'
            raise _Unsupported(msg)
        ops: list[Op] = [] if names else [('num', 'B', 1, '0')]  # an empty message: rosidl's one uint8 member
        for field, t in zip(names, cls.SLOT_TYPES):
            self.field(t, f'{var}._{field}', ops)
        return ops

    def field(self, t: Any, expr: str, ops: list[Op]) -> None:
        from rosidl_parser import definition as d

        if isinstance(t, d.BasicType) and t.typename in _NUMERIC:
            code, size, _, _ = _NUMERIC[t.typename]
            ops.append(('num', code, size, expr))
        elif isinstance(t, d.BasicType) and t.typename == 'boolean':
            ops.append(('num', '?', 1, expr))  # struct's '?' packs the truth value as 0 or 1
        elif isinstance(t, d.BasicType) and t.typename == 'octet':
            ops.append(('octet', expr))
        elif isinstance(t, (d.UnboundedString, d.BoundedString)):
            ops.append(('str', expr))
        elif isinstance(t, d.NamespacedType):
            v = f'm{next(self.ids)}'
            ops.append(('bind', v, expr))
            ops.extend(self.flatten(message_class(t), v))
        elif isinstance(t, d.AbstractNestedType):
            size = t.size if isinstance(t, d.Array) else None
            vt = t.value_type
            if isinstance(vt, d.BasicType) and vt.typename in (*_NUMERIC, 'boolean', 'octet'):
                ops.append(('numbers', expr, vt.typename, size))
            elif isinstance(vt, (d.UnboundedString, d.BoundedString, d.NamespacedType)):
                x = f'x{next(self.ids)}'
                body = self.flatten(message_class(vt), x) if isinstance(vt, d.NamespacedType) else [('str', x)]
                ops.append(('loop', expr, size, x, body))
            else:
                msg = f'sequence of {vt!r}'
                raise _Unsupported(msg)
        else:
            msg = f'field type {t!r}'
            raise _Unsupported(msg)

    @staticmethod
    def first_align(ops: list[Op], i: int, after: int) -> int:
        """The alignment the first write of ``ops[i:]`` needs (``after``: past their end), never more than it does."""
        for op in ops[i:]:
            kind = op[0]
            if kind == 'bind':
                continue
            if kind == 'num':
                return int(op[2])
            if kind == 'str' or (kind == 'numbers' and op[3] is None) or (kind == 'loop' and op[2] is None):
                return 4  # a string or its length
            if kind == 'numbers' and op[2] in _NUMERIC and op[3]:
                return _NUMERIC[op[2]][1]
            return 1
        return after

    # -- the code ------------------------------------------------------------------------------------

    @staticmethod
    def pad(n: int, k: Known, lines: list[str], ind: str) -> Known:
        """Pad to ``n``-byte alignment: nothing or known zeros where ``k`` tells, else from ``len(b)``."""
        if n <= 1:
            return k
        if k[0] >= n:
            q = (4 - k[1]) & (n - 1)
            if q:
                lines.append(f'{ind}b += Z[:{q}]')
            return _advance(k, q)
        lines.append(f'{ind}b += Z[:(4 - len(b)) & {n - 1}]')
        return _aligned(n)

    def emit(self, ops: list[Op], k: Known, after: int, lines: list[str], ind: str) -> Known:
        """The code of ``ops`` from what ``k`` knows (``after``: the alignment needed past them); what is known then."""
        i = 0
        while i < len(ops):
            kind, expr = ops[i][:2]
            if kind == 'bind':
                lines.append(f'{ind}{expr} = {ops[i][2]}')
            elif kind == 'num':
                i, k = self.run(ops, i, k, after, lines, ind)
                continue
            elif kind == 'octet':
                lines.append(f'{ind}if len({expr}) != 1:')
                lines.append(f'{ind}    raise ValueError("an octet is one byte")')
                lines.append(f'{ind}b += bytes({expr})')
                k = _advance(k, 1)
            elif kind == 'str':
                k = self.string(expr, k, self.first_align(ops, i + 1, after), lines, ind)
            elif kind == 'numbers':
                k = self.numbers(ops[i], k, lines, ind)
            else:
                k = self.loop(ops[i], k, self.first_align(ops, i + 1, after), lines, ind)
            i += 1
        return k

    def run(self, ops: list[Op], i: int, k: Known, after: int, lines: list[str], ind: str) -> tuple[int, Known]:
        """One ``struct`` pack of the numbers from ``ops[i]`` on while their padding is known (``x`` pad bytes).

        A string right after them that starts known aligned has its length in the same pack.
        """
        k = self.pad(ops[i][2], k, lines, ind) if k[0] < ops[i][2] else k
        code, values = '', []
        while i < len(ops) and ops[i][0] in ('num', 'bind'):
            if ops[i][0] == 'bind':
                lines.append(f'{ind}{ops[i][1]} = {ops[i][2]}')  # before the pack that reads it
            else:
                _, c, size, expr = ops[i]
                if size > k[0]:
                    break
                q = (4 - k[1]) & (size - 1)
                code += f'{q}x{c}' if q else c
                values.append(expr)
                k = _advance(k, q + size)
            i += 1
        string = i < len(ops) and ops[i][0] == 'str' and k[0] >= 4
        if string:
            s, n = self.encoded(ops[i][1], lines, ind)
            q = (4 - k[1]) & 3
            code += f'{q}xI' if q else 'I'
            values.append(f'{n} + 1')
        lines.append(f'{ind}b += {self.packer(code)}({", ".join(values)})')
        if not string:
            return i, k
        lines.append(f'{ind}b += {s}')
        return i + 1, self.tail(n, self.first_align(ops, i + 1, after), lines, ind)

    def encoded(self, expr: str, lines: list[str], ind: str) -> tuple[str, str]:
        """Lines binding a string's UTF-8 bytes and their length; the two names."""
        j = next(self.ids)
        s, n = f's{j}', f'n{j}'
        self.last_n = n
        lines += [f'{ind}{s} = {expr}.encode()', f'{ind}{n} = len({s})']
        return s, n

    def string(self, expr: str, k: Known, nxt: int, lines: list[str], ind: str) -> Known:
        """A string: its length (a table up to 255 bytes), its bytes, the NUL with the padding to ``nxt`` alignment."""
        k = self.pad(4, k, lines, ind)
        s, n = self.encoded(expr, lines, ind)
        lines += [f'{ind}try:', f'{ind}    b += H[{n}]', f'{ind}except IndexError:', f'{ind}    b += PU({n} + 1)',
                  f'{ind}b += {s}']
        return self.tail(n, nxt, lines, ind)

    @staticmethod
    def tail(n: str, nxt: int, lines: list[str], ind: str) -> Known:
        """A string's NUL and the padding to ``nxt`` alignment after it (``n``: its length; it started aligned)."""
        if nxt >= 8:
            lines.append(f'{ind}b += Z[:1 + ((3 - len(b)) & 7)]')
        elif nxt >= 2:
            lines.append(f'{ind}b += T{min(nxt, 4)}[{n} & {min(nxt, 4) - 1}]')
        else:
            lines.append(f'{ind}b += Z[:1]')
        return _aligned(min(nxt, 8))

    def count(self, expr: str, size: int | None, k: Known, lines: list[str], ind: str) -> tuple[str, Known]:
        """A sequence's uint32 length (``size`` None) or an array's length check: (``expr``'s variable, k after)."""
        q = f'q{next(self.ids)}'
        lines.append(f'{ind}{q} = {expr}')
        if size is None:
            k = _advance(self.pad(4, k, lines, ind), 4)
            lines.append(f'{ind}b += PU(len({q}))')
        else:
            lines.append(f'{ind}if len({q}) != {size}:')
            lines.append(f'{ind}    raise ValueError("array of " + str(len({q})) + " elements, not {size}")')
        return q, k

    def numbers(self, op: Op, k: Known, lines: list[str], ind: str) -> Known:
        """The code of a sequence or array of numbers, booleans or octets (numbers by ``tobytes``)."""
        _, expr, typename, size = op
        q, k = self.count(expr, size, k, lines, ind)
        if typename == 'boolean':
            lines.append(f'{ind}b += bytes([1 if v else 0 for v in {q}])')
            return _advance(k, size) if size is not None else _UNKNOWN
        if typename == 'octet':
            lines.append(f'{ind}j = b"".join({q})')
            lines.append(f'{ind}if len(j) != len({q}):')
            lines.append(f'{ind}    raise ValueError("an octet is one byte")')
            lines.append(f'{ind}b += j')
            return _advance(k, size) if size is not None else _UNKNOWN
        _, width, typecode, dtype = _NUMERIC[typename]
        if size is not None:
            k = self.pad(width, k, lines, ind)
            lines.append(f'{ind}if {q}.dtype != {self.dtype(dtype)}:')
            lines.append(f'{ind}    raise ValueError("array of dtype " + str({q}.dtype))')
            lines.append(f'{ind}b += {q}.tobytes()')
            return _advance(k, size * width)
        lines.append(f'{ind}if len({q}):')
        inner = self.pad(width, k, lines, ind + '    ')  # no alignment after an empty sequence's length (Fast CDR)
        lines.append(f'{ind}    if {q}.typecode != {typecode!r}:')
        lines.append(f'{ind}        raise ValueError("array of typecode " + {q}.typecode)')
        lines.append(f'{ind}b += {q}.tobytes()')
        m = min(inner[0], width)
        return _meet(k, (m, inner[1] % m))

    def loop(self, op: Op, k: Known, after: int, lines: list[str], ind: str) -> Known:
        """A sequence or array of strings or messages: its length, then the elements' code in one loop."""
        _, expr, size, x, body = op
        q, k = self.count(expr, size, k, lines, ind)
        # an element ending in a string pads for the next element; the last one's padding is cut if not needed
        closing = [o for o in body if o[0] != 'bind'][-1][0] == 'str'
        nxt = min(self.first_align(body, 0, 1), 4) if closing else 1
        start, code, end = k, [], k
        for _ in range(8):  # what holds at every element's start: at the first and after each one
            code = []
            end = self.emit(body, start, nxt, code, ind + '    ')
            if _meet(k, end) == start:
                break
            start = _meet(k, end)
        else:
            code = []
            end = self.emit(body, _UNKNOWN, nxt, code, ind + '    ')
        lines.append(f'{ind}for {x} in {q}:')
        lines.extend(code)
        if closing and nxt > after:
            lines.append(f'{ind}if len({q}):')
            lines.append(f'{ind}    del b[len(b) - ((-({self.last_n} + 1)) & {nxt - 1}):]')
            return _UNKNOWN
        return _meet(k, end)


@cache
def fast_encoder(cls: type) -> MessageEncoder | None:
    """The generated canonical-CDR encoder of message class ``cls``, or None if it has none."""
    return _Gen().compile(cls)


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
