"""The walker's frame protocol: the DBC read with cantools, plus a rolling counter and a checksum.

Everything about the frames comes from the CAN database (``config/walker.dbc``
by default): ids, lengths, signal positions, scales, units, ranges, cycle
times (``GenMsgCycleTime``). The code knows only *names*: a :class:`Layout`
says which frame plays which part (the right drive's command, the slope
sensor, ...) and which signal carries which quantity. Its defaults are the
names in the shipped DBC; a user with other hardware edits the DBC and, when
the names differ, the layout parameters, never the code.

Every frame carries

* a rolling counter (signal ``Counter``, unsigned, n bits): +1 modulo 2^n per
  frame sent, checked by the receiver (a repeat or a jump is a
  :class:`CounterError`);
* a checksum byte (signal ``Checksum``, 8 bits, byte aligned). The default
  algorithm is CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final xor 0xFF; check
  value 0x4B for ``b'123456789'``) over the arbitration id's two low bytes
  (little-endian) followed by every payload byte except the checksum byte
  itself, so that a payload copied to the wrong id fails too. ``sum8`` (sum of
  the same bytes modulo 256) and ``xor8`` are there for hardware that uses
  them, chosen with :attr:`Layout.checksum_algorithm`.

Signals whose names begin with ``Fault`` are fault bits: non-zero makes the
device's reading invalid.

:meth:`Protocol.decode` is stateless; :class:`CounterCheck` holds the counter
sequence of one receiver. Both raise the precise :class:`FrameError`
subclasses; the driver turns those into reports.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import can
import cantools
import cantools.database

from walkassist_ros.can.errors import (
    ChecksumError,
    CounterError,
    DatabaseError,
    EncodeError,
    FrameFormatError,
    FrameLengthError,
    SignalRangeError,
    UnknownFrameError,
)

__all__ = [
    'CHECKSUMS', 'DEFAULT_DBC', 'DEVICES', 'DRIVES', 'DRIVE_LEFT', 'DRIVE_RIGHT', 'FORCE', 'SLOPE',
    'CounterCheck', 'Decoded', 'DriveLayout', 'ForceLayout', 'FrameSpec', 'Layout', 'Protocol',
    'RollingCounter', 'SlopeLayout', 'crc8_sae_j1850', 'default_dbc',
]

#: Device names used throughout the CAN layer (and in fault reports).
DRIVE_RIGHT = 'drive_right'
DRIVE_LEFT = 'drive_left'
FORCE = 'force'
SLOPE = 'slope'
DRIVES = (DRIVE_RIGHT, DRIVE_LEFT)
DEVICES = (DRIVE_RIGHT, DRIVE_LEFT, FORCE, SLOPE)


def default_dbc() -> Path:
    """The package's CAN database: the source tree's, else the installed share/ directory's."""
    here = Path(__file__).resolve().parents[2] / 'config' / 'walker.dbc'
    if here.is_file():
        return here
    import os
    import sys
    for prefix in [sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)]:
        candidate = Path(prefix) / 'share' / 'walkassist_ros' / 'config' / 'walker.dbc'
        if prefix and candidate.is_file():
            return candidate
    return here


#: The package's CAN database.
DEFAULT_DBC = default_dbc()


# --------------------------------------------------------------------------- checksums

def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_J1850 = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850 of ``data``: poly 0x1D, init 0xFF, no reflection, final xor 0xFF."""
    crc = 0xFF
    table = _J1850
    for b in data:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def _sum8(data: bytes | bytearray) -> int:
    return sum(data) & 0xFF


def _xor8(data: bytes | bytearray) -> int:
    x = 0
    for b in data:
        x ^= b
    return x


#: Checksum algorithms by name: bytes -> 0..255.
CHECKSUMS: dict[str, Callable[[bytes | bytearray], int]] = {
    'crc8_sae_j1850': crc8_sae_j1850,
    'sum8': _sum8,
    'xor8': _xor8,
}


# --------------------------------------------------------------------------- layout

@dataclass(frozen=True)
class DriveLayout:
    """Frame and signal names of one wheel drive. Optional signals may be absent from the DBC."""

    command: str
    feedback: str
    heartbeat: str | None
    torque: str = 'Torque'
    hold: str = 'Hold'
    position: str = 'Position'
    velocity: str = 'Velocity'
    #: Optional status bits of the feedback frame (reported; the emulator sets them).
    enabled: str = 'Enabled'
    brake: str = 'BrakeEngaged'
    watchdog: str = 'WatchdogTripped'
    torque_limited: str = 'TorqueLimited'
    #: The fault bit the emulator sets when its wheel state is non-finite.
    encoder_fault: str = 'FaultEncoder'
    state: str = 'State'
    #: Heartbeat states (VAL_ names or numbers) that mean the drive is in fault.
    fault_states: tuple[str, ...] = ('Fault',)
    #: Heartbeat states in which the drive follows commands; any other (Boot, SafeStop) is an ERROR.
    operational_states: tuple[str, ...] = ('Operational',)


@dataclass(frozen=True)
class ForceLayout:
    """Frame and signal names of the handle force sensor."""

    frame: str = 'HandleForce'
    force: str = 'Force'
    #: Fault bits the emulator sets: non-finite reading, reading beyond the DBC range.
    sensor_fault: str = 'FaultSensor'
    overload: str = 'FaultOverload'


@dataclass(frozen=True)
class SlopeLayout:
    """Frame and signal names of the slope sensor (specific force in body axes)."""

    frame: str = 'SlopeSensor'
    ax: str = 'AccX'
    ay: str = 'AccY'
    az: str = 'AccZ'
    #: Fault bits the emulator sets: non-finite reading, reading beyond the DBC range.
    sensor_fault: str = 'FaultSensor'
    saturated: str = 'FaultSaturated'


@dataclass(frozen=True)
class Layout:
    """Which DBC frame and signal plays which part. Defaults: the names in config/walker.dbc."""

    drive_right: DriveLayout = DriveLayout('DriveR_Cmd', 'DriveR_Feedback', 'DriveR_Heartbeat')
    drive_left: DriveLayout = DriveLayout('DriveL_Cmd', 'DriveL_Feedback', 'DriveL_Heartbeat')
    force: ForceLayout = ForceLayout()
    slope: SlopeLayout = SlopeLayout()
    counter: str = 'Counter'
    checksum: str = 'Checksum'
    fault_prefix: str = 'Fault'
    checksum_algorithm: str = 'crc8_sae_j1850'
    checksum_includes_id: bool = True

    def drive(self, device: str) -> DriveLayout:
        """The layout of ``drive_right`` or ``drive_left``."""
        if device == DRIVE_RIGHT:
            return self.drive_right
        if device == DRIVE_LEFT:
            return self.drive_left
        msg = f'not a drive: {device!r} (expected one of {DRIVES})'
        raise KeyError(msg)

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any] | None) -> Layout:
        """A layout from nested parameters (``{'drive_right': {'command': 'X'}, 'checksum_algorithm': 'sum8'}``)."""
        if not m:
            return cls()
        base = cls()
        kw: dict[str, Any] = {}
        nested = {'drive_right': DriveLayout, 'drive_left': DriveLayout, 'force': ForceLayout, 'slope': SlopeLayout}
        names = {f.name for f in dataclasses.fields(cls)}
        for key, value in m.items():
            if key not in names:
                msg = f'unknown CAN layout key {key!r} (known: {sorted(names)})'
                raise DatabaseError(msg)
            if key in nested:
                if not isinstance(value, Mapping):
                    msg = f'CAN layout {key!r} must be a mapping, got {value!r}'
                    raise DatabaseError(msg)
                sub = getattr(base, key)
                sub_names = {f.name for f in dataclasses.fields(nested[key])}
                bad = set(value) - sub_names
                if bad:
                    msg = f'unknown CAN layout keys {sorted(bad)} in {key!r} (known: {sorted(sub_names)})'
                    raise DatabaseError(msg)
                fixed = {k: (tuple(v) if k == 'fault_states' else v) for k, v in value.items()}
                kw[key] = dataclasses.replace(sub, **fixed)
            else:
                kw[key] = value
        return dataclasses.replace(base, **kw)


# --------------------------------------------------------------------------- frames

@dataclass(frozen=True)
class FrameSpec:
    """One frame as the DBC defines it, with what the protocol needs precomputed."""

    name: str
    frame_id: int
    length: int
    is_extended: bool
    #: Cycle time [s] (GenMsgCycleTime), None if the DBC gives none.
    cycle_time: float | None
    signals: tuple[str, ...]
    #: (minimum, maximum) in physical units, per signal that has a range.
    ranges: Mapping[str, tuple[float, float]]
    units: Mapping[str, str]
    counter: str | None
    counter_modulus: int
    checksum: str | None
    checksum_byte: int | None
    fault_signals: tuple[str, ...]
    #: VAL_ tables: signal -> {raw value: name}.
    choices: Mapping[str, Mapping[int, str]] = field(default_factory=dict)
    message: Any = field(default=None, repr=False, compare=False)
    #: cantools' own strict range test per signal, precomputed: (signal, lowest, highest) [physical units], the
    #: DBC minimum - |scale| 1e-6 and maximum + |scale| 1e-6 (+-inf where the DBC gives none). A frame whose
    #: values all pass it is one cantools' strict encode accepts, so it is encoded without repeating the test.
    encode_bounds: tuple[tuple[str, float, float], ...] = field(default=(), repr=False, compare=False)


class Decoded(NamedTuple):
    """A decoded frame: its spec, the physical values of every signal, its counter (or None)."""

    spec: FrameSpec
    values: dict[str, float]
    counter: int | None


class RollingCounter:
    """The sender's counters, one per frame name: 0, 1, ..., modulus - 1, 0, ..."""

    def __init__(self) -> None:
        """Every frame starts at 0."""
        self._next: dict[str, int] = {}
        self._lock = threading.Lock()

    def peek(self, spec: FrameSpec) -> int:
        """The value the next frame of ``spec`` gets."""
        with self._lock:
            return self._next.get(spec.name, 0)

    def advance(self, spec: FrameSpec) -> None:
        """Count one frame of ``spec`` as sent."""
        with self._lock:
            self._next[spec.name] = (self._next.get(spec.name, 0) + 1) % max(spec.counter_modulus, 1)


class CounterCheck:
    """The receiver's side of the rolling counter: one per receiver, state per frame id.

    The first frame of an id (or the first after :meth:`reset`) is accepted. A
    frame whose counter is not the previous plus one raises
    :class:`CounterError` and resynchronises, so that the next frame in
    sequence is accepted again. Frames of the id that the receiver refused
    before their counter was read (checksum, length, range: :meth:`rejected`)
    explain a jump: after n of them, the next good frame may advance the
    counter by 1 to n + 1 without an error, so that it is used, not dropped.
    """

    def __init__(self) -> None:
        """No frame seen yet."""
        self._last: dict[int, int] = {}
        self._rejected: dict[int, int] = {}

    def reset(self, frame_id: int | None = None) -> None:
        """Forget one id's sequence (or all), e.g. after a device timed out."""
        if frame_id is None:
            self._last.clear()
            self._rejected.clear()
        else:
            self._last.pop(frame_id, None)
            self._rejected.pop(frame_id, None)

    def rejected(self, frame_id: int) -> None:
        """A frame of ``frame_id`` was refused before its counter could be checked (it still counted)."""
        self._rejected[frame_id] = self._rejected.get(frame_id, 0) + 1

    def check(self, decoded: Decoded) -> None:
        """Accept the frame's counter or raise :class:`CounterError`."""
        spec, c = decoded.spec, decoded.counter
        if c is None:
            return
        last = self._last.get(spec.frame_id)
        skipped = self._rejected.pop(spec.frame_id, 0)
        self._last[spec.frame_id] = c
        if last is None:
            return
        mod = spec.counter_modulus
        expected = (last + 1) % mod
        if c == expected:
            return
        if skipped and (skipped + 1 >= mod or 1 <= (c - last) % mod <= skipped + 1):
            return  # the refused frames in between explain the jump
        lost = (c - expected) % mod
        if c == last:
            msg = f'{spec.name} (0x{spec.frame_id:X}): counter repeated ({c}), a stale or duplicated frame'
        else:
            msg = f'{spec.name} (0x{spec.frame_id:X}): counter jumped from {last} to {c}, {lost} frame(s) lost'
        raise CounterError(msg, spec.frame_id, spec.name, expected=expected, received=c,
                           lost=0 if c == last else lost)


class Protocol:
    """Encode and decode the walker's frames from a CAN database and a :class:`Layout`."""

    def __init__(self, db: cantools.database.can.Database, layout: Layout | None = None,
                 *, path: Path | None = None) -> None:
        """Index the database's frames and check that every name the layout uses exists."""
        self.db = db
        self.layout = layout or Layout()
        self.path = path
        if self.layout.checksum_algorithm not in CHECKSUMS:
            msg = (f'unknown checksum algorithm {self.layout.checksum_algorithm!r} '
                   f'(known: {sorted(CHECKSUMS)})')
            raise DatabaseError(msg)
        self._checksum = CHECKSUMS[self.layout.checksum_algorithm]
        self._by_name: dict[str, FrameSpec] = {}
        self._by_id: dict[tuple[int, bool], FrameSpec] = {}
        for message in db.messages:
            spec = self._spec(message)
            self._by_name[spec.name] = spec
            self._by_id[(spec.frame_id, spec.is_extended)] = spec
        self._roles: dict[str, tuple[str, str]] = {}
        self._check_layout()
        bitrate = None
        try:
            attr = db.dbc.attributes.get('Baudrate') if db.dbc is not None else None
            bitrate = int(attr.value) if attr is not None else None
        except (AttributeError, TypeError, ValueError):
            bitrate = None
        #: The bitrate the DBC declares (attribute Baudrate), or None.
        self.bitrate: int | None = bitrate

    # ----------------------------------------------------------------- construction

    @classmethod
    def load(cls, path: str | Path | None = None, layout: Layout | Mapping[str, Any] | None = None) -> Protocol:
        """Read a DBC file (default: the package's) with cantools, strictly; errors become DatabaseError."""
        p = Path(path) if path is not None else DEFAULT_DBC
        if not isinstance(layout, Layout):
            layout = Layout.from_mapping(layout)
        try:
            db = cantools.database.load_file(str(p), database_format='dbc', strict=True)
            if not isinstance(db, cantools.database.can.Database):
                msg = f'{p} is not a CAN database'
                raise DatabaseError(msg)
        except DatabaseError:
            raise
        except FileNotFoundError as exc:
            msg = f'CAN database not found: {p}'
            raise DatabaseError(msg) from exc
        except Exception as exc:  # cantools raises ParseError, UnsupportedDatabaseFormatError, ...
            msg = f'cannot read CAN database {p}: {exc}'
            raise DatabaseError(msg) from exc
        return cls(db, layout, path=p)

    def _spec(self, message: Any) -> FrameSpec:
        lay = self.layout
        if message.is_multiplexed():
            msg = f'frame {message.name}: multiplexed frames are not supported'
            raise DatabaseError(msg)
        if message.is_fd or message.length > 8:
            msg = f'frame {message.name}: CAN FD frames (length {message.length}) are not supported'
            raise DatabaseError(msg)
        names = tuple(s.name for s in message.signals)
        ranges: dict[str, tuple[float, float]] = {}
        units: dict[str, str] = {}
        choices: dict[str, dict[int, str]] = {}
        for s in message.signals:
            units[s.name] = s.unit or ''
            if s.minimum is not None and s.maximum is not None and s.minimum < s.maximum:
                ranges[s.name] = (float(s.minimum), float(s.maximum))
            if s.choices:
                choices[s.name] = {int(k): str(v) for k, v in s.choices.items()}
        counter = lay.counter if lay.counter in names else None
        modulus = 1
        if counter is not None:
            s = message.get_signal_by_name(counter)
            if s.is_signed or s.is_float or s.scale != 1 or s.offset != 0 or not 1 <= s.length <= 8:
                msg = (f'frame {message.name}: counter signal {counter!r} must be unsigned, 1 to 8 bits, '
                       f'scale 1 and offset 0')
                raise DatabaseError(msg)
            modulus = 1 << s.length
        checksum = lay.checksum if lay.checksum in names else None
        cs_byte = None
        if checksum is not None:
            s = message.get_signal_by_name(checksum)
            aligned = (s.start % 8 == 0) if s.byte_order == 'little_endian' else (s.start % 8 == 7)
            if s.length != 8 or s.is_signed or s.is_float or s.scale != 1 or s.offset != 0 or not aligned:
                msg = (f'frame {message.name}: checksum signal {checksum!r} must be an unsigned, '
                       f'byte-aligned 8-bit signal with scale 1')
                raise DatabaseError(msg)
            cs_byte = s.start // 8
        faults = tuple(n for n in names if n.startswith(lay.fault_prefix)) if lay.fault_prefix else ()
        cycle = message.cycle_time
        bounds = tuple(
            (s.name,
             -math.inf if s.minimum is None else s.minimum - abs(s.conversion.scale) * 1e-6,
             math.inf if s.maximum is None else s.maximum + abs(s.conversion.scale) * 1e-6)
            for s in message.signals)
        return FrameSpec(
            name=message.name, frame_id=message.frame_id, length=message.length,
            is_extended=bool(message.is_extended_frame),
            cycle_time=(cycle / 1000.0) if cycle else None,
            signals=names, ranges=ranges, units=units, counter=counter, counter_modulus=modulus,
            checksum=checksum, checksum_byte=cs_byte, fault_signals=faults, choices=choices,
            message=message, encode_bounds=bounds)

    def _need(self, frame: str | None, signals: tuple[str, ...], device: str, role: str) -> None:
        if frame is None:
            return
        spec = self._by_name.get(frame)
        if spec is None:
            msg = (f'{device} {role}: frame {frame!r} is not in the CAN database '
                   f'{self.path or ""} (frames: {sorted(self._by_name)})')
            raise DatabaseError(msg)
        missing = [s for s in signals if s not in spec.signals]
        if missing:
            msg = f'{device} {role}: frame {frame!r} lacks signal(s) {missing} (has {list(spec.signals)})'
            raise DatabaseError(msg)
        if frame in self._roles:
            other = self._roles[frame]
            msg = f'frame {frame!r} is named for both {other[0]} {other[1]} and {device} {role}'
            raise DatabaseError(msg)
        self._roles[frame] = (device, role)

    def _check_layout(self) -> None:
        lay = self.layout
        for dev in DRIVES:
            d = lay.drive(dev)
            self._need(d.command, (d.torque, d.hold), dev, 'command')
            self._need(d.feedback, (d.position, d.velocity), dev, 'feedback')
            self._need(d.heartbeat, (d.state,), dev, 'heartbeat')
        self._need(lay.force.frame, (lay.force.force,), FORCE, 'data')
        self._need(lay.slope.frame, (lay.slope.ax, lay.slope.ay, lay.slope.az), SLOPE, 'data')

    # ----------------------------------------------------------------- look-up

    @property
    def frames(self) -> tuple[FrameSpec, ...]:
        """Every frame of the database, by id."""
        return tuple(sorted(self._by_name.values(), key=lambda s: s.frame_id))

    def frame(self, name: str) -> FrameSpec:
        """The frame called ``name``; KeyError if the database has none."""
        try:
            return self._by_name[name]
        except KeyError:
            msg = f'no frame {name!r} in the CAN database (frames: {sorted(self._by_name)})'
            raise KeyError(msg) from None

    def frame_by_id(self, frame_id: int, extended: bool = False) -> FrameSpec | None:
        """The frame with this arbitration id, or None."""
        return self._by_id.get((frame_id, extended))

    def role(self, name: str) -> tuple[str, str] | None:
        """(device, role) of a frame the layout uses, e.g. ('drive_right', 'feedback'); None otherwise."""
        return self._roles.get(name)

    def frames_of(self, device: str) -> dict[str, FrameSpec]:
        """The frames of one device by role (role -> frame)."""
        return {role: self._by_name[name] for name, (dev, role) in self._roles.items() if dev == device}

    # ----------------------------------------------------------------- checksum

    def checksum(self, spec: FrameSpec, data: bytes | bytearray) -> int:
        """The checksum of a payload (its checksum byte, if any, is skipped)."""
        body = bytearray()
        if self.layout.checksum_includes_id:
            body += bytes((spec.frame_id & 0xFF, (spec.frame_id >> 8) & 0xFF))
        i = spec.checksum_byte
        body += data if i is None else data[:i] + data[i + 1:]
        return self._checksum(body)

    # ----------------------------------------------------------------- encode / decode

    def encode(self, frame: str | FrameSpec, values: Mapping[str, float], counter: int = 0) -> can.Message:
        """A data frame with ``values`` (physical units; missing signals are 0), the counter and checksum.

        Raises :class:`EncodeError` for an unknown frame or signal, a non-finite
        value, or one outside the database's range.
        """
        if isinstance(frame, FrameSpec):
            spec = frame
        else:
            found = self._by_name.get(frame)
            if found is None:
                msg = f'cannot encode unknown frame {frame!r}'
                raise EncodeError(msg)
            spec = found
        data: dict[str, float] = dict.fromkeys(spec.signals, 0)
        for k, v in values.items():
            if k not in data:
                msg = f'frame {spec.name} has no signal {k!r} (has {list(spec.signals)})'
                raise EncodeError(msg)
            try:
                fv = float(v)
            except (TypeError, ValueError):
                msg = f'{spec.name}.{k}: not a number: {v!r}'
                raise EncodeError(msg) from None
            if not math.isfinite(fv):
                msg = f'{spec.name}.{k}: non-finite value {v!r}'
                raise EncodeError(msg)
            data[k] = v
        if spec.counter is not None:
            data[spec.counter] = int(counter) % spec.counter_modulus
        # cantools' strict encode repeats its range test (and a look-up per signal) on every frame; values
        # that pass the same test, precomputed, skip it; any other (out of range, or a VAL_ choice outside the
        # range) goes through the strict encode, which accepts or refuses it with its own error
        try:
            strict = not all(lo <= data[name] <= hi for name, lo, hi in spec.encode_bounds)
        except TypeError:  # e.g. a number given as text: cantools judges it
            strict = True
        try:
            payload = bytearray(spec.message.encode(data, scaling=True, strict=strict))
        except Exception as exc:  # cantools' EncodeError, or an overflow of a raw value
            msg = f'cannot encode {spec.name}: {exc}'
            raise EncodeError(msg) from exc
        if spec.checksum_byte is not None:
            payload[spec.checksum_byte] = self.checksum(spec, payload)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=spec.is_extended,
                           data=bytes(payload), dlc=spec.length)

    def decode(self, msg: can.Message) -> Decoded:
        """Decode and check one received frame (stateless: the counter's sequence is :class:`CounterCheck`'s).

        Raises, in this order of checks: :class:`FrameFormatError` (error,
        remote or CAN FD frame), :class:`UnknownFrameError`,
        :class:`FrameLengthError` (DLC or data length), :class:`ChecksumError`,
        :class:`SignalRangeError` (non-finite or outside the DBC range).
        """
        fid = msg.arbitration_id
        if msg.is_error_frame:
            raise FrameFormatError(f'error frame (id 0x{fid:X}) is not a data frame', fid)
        if msg.is_remote_frame:
            raise FrameFormatError(f'remote frame with id 0x{fid:X}', fid)
        if msg.is_fd:
            raise FrameFormatError(f'CAN FD frame with id 0x{fid:X}', fid)
        spec = self._by_id.get((fid, bool(msg.is_extended_id)))
        if spec is None:
            kind = 'extended' if msg.is_extended_id else 'standard'
            raise UnknownFrameError(f'unknown {kind} id 0x{fid:X}', fid)
        data = bytes(msg.data)
        if msg.dlc != spec.length or len(data) != spec.length:
            raise FrameLengthError(
                f'{spec.name} (0x{fid:X}): DLC {msg.dlc} with {len(data)} data bytes, expected {spec.length}',
                fid, spec.name)
        if spec.checksum_byte is not None:
            want = self.checksum(spec, data)
            got = data[spec.checksum_byte]
            if want != got:
                raise ChecksumError(
                    f'{spec.name} (0x{fid:X}): checksum 0x{got:02X}, payload gives 0x{want:02X}', fid, spec.name)
        try:
            values = spec.message.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools DecodeError; should not happen after the length check
            raise FrameLengthError(f'{spec.name} (0x{fid:X}): cannot decode: {exc}', fid, spec.name) from exc
        out: dict[str, float] = {}
        for k, v in values.items():
            fv = float(v)
            if not math.isfinite(fv):
                raise SignalRangeError(f'{spec.name}.{k}: non-finite value {fv!r}', fid, spec.name)
            r = spec.ranges.get(k)
            if r is not None and not (r[0] - 1e-9 <= fv <= r[1] + 1e-9):
                unit = spec.units.get(k, '')
                raise SignalRangeError(
                    f'{spec.name}.{k}: {fv:g} {unit} outside [{r[0]:g}, {r[1]:g}]'.replace('  ', ' '),
                    fid, spec.name)
            out[k] = v
        counter = int(out[spec.counter]) if spec.counter is not None else None
        return Decoded(spec, out, counter)

    def choice(self, spec: FrameSpec, signal: str, value: float) -> str:
        """The VAL_ name of a signal's value, else the number as text."""
        table = spec.choices.get(signal, {})
        return table.get(int(value), str(int(value)) if float(value).is_integer() else str(value))

    def toward_zero(self, spec: FrameSpec, signal: str, value: float) -> float:
        """``value`` on the signal's raw grid (scale, offset 0), rounded toward zero: never larger in magnitude.

        A value already on the grid (to 1e-6 of a step) stays exactly on it.
        """
        sig = spec.message.get_signal_by_name(signal)
        scale = float(sig.scale)
        if sig.offset != 0 or sig.is_float or scale <= 0:
            return value
        steps = value / scale
        raw = math.trunc(steps + math.copysign(1e-6, steps)) if steps else 0
        if abs(raw * scale) > abs(value):
            raw = math.trunc(steps)
        return raw * scale

    def clamp(self, spec: FrameSpec, signal: str, value: float) -> float:
        """``value`` limited to the signal's DBC range (unchanged if it has none)."""
        r = spec.ranges.get(signal)
        if r is None:
            return value
        return min(max(value, r[0]), r[1])
