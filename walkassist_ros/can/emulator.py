"""The mock walker's bus side: answers on a CAN bus as the two drives and the two sensors would.

The caller owns the simulation (:mod:`walkassist_ros.sim`): it hands the
emulator callbacks that give the simulated wheel states, the handle force and
the specific force, and asks :meth:`WalkerEmulator.applied` for the torques
the drives apply. The emulator sends every frame at its DBC cycle time
(``GenMsgCycleTime``) whenever :meth:`WalkerEmulator.tick` is called with the
current time (the caller's clock, so simulated time works), or from its own
thread (:meth:`WalkerEmulator.start`, wall clock).

Each drive has its own watchdog: with no valid command for ``watchdog``
seconds (default 0.1) it applies zero torque and the holding brake, sets its
WatchdogTripped bit, and its heartbeat says SafeStop. Received commands are
checked like any frame (length, checksum, counter, range); the valid ones are
reported to ``on_command``.

Sensor values that are non-finite are sent as zero with the sensor's fault
bit set; values beyond the DBC range are limited to it with the overload /
saturation bit set, as a real sensor would. :class:`EmulatorFaults` injects
bus-level faults for tests and for the mock's fault parameters.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from walkassist_ros.can.error_frames import error_frame
from walkassist_ros.can.errors import CanLayerInitializationError, FrameError
from walkassist_ros.can.protocol import (
    DEVICES,
    DRIVE_RIGHT,
    DRIVES,
    FORCE,
    SLOPE,
    CounterCheck,
    FrameSpec,
    Protocol,
    RollingCounter,
)
from walkassist_ros.can.worker import BusWorker, CallbackListener

__all__ = ['AppliedTorques', 'Command', 'EmulatorFaults', 'WalkerEmulator', 'WheelsFn', 'encoder_counts']

log = logging.getLogger(__name__)

#: ((angle_r [rad], speed_r [rad/s]), (angle_l, speed_l)): the simulated wheels.
WheelsFn = Callable[[], tuple[tuple[float, float], tuple[float, float]]]


@dataclass(frozen=True, slots=True)
class Command:
    """A valid torque command a drive received: torque [N m], holding brake, receive time [s] (emulator clock)."""

    device: str
    torque: float
    hold: bool
    time: float
    #: The frame's bus timestamp [s, the bus's clock: time.time() on a virtual bus, the kernel's on socketcan].
    frame_time: float = 0.0


@dataclass(frozen=True, slots=True)
class AppliedTorques:
    """What the drives apply now: torques [N m] (zero when braking), brakes, watchdog states."""

    tau_r: float
    tau_l: float
    hold_r: bool
    hold_l: bool
    watchdog_r: bool
    watchdog_l: bool

    @property
    def torques(self) -> tuple[float, float]:
        """(tau_r, tau_l)."""
        return self.tau_r, self.tau_l

    @property
    def locked(self) -> bool:
        """Both holding brakes engaged."""
        return self.hold_r and self.hold_l


@dataclass
class EmulatorFaults:
    """Faults to inject; keys are device names (``drive_right``, ``force``, ...) or DBC frame names."""

    #: Send nothing for these.
    silent: set[str] = field(default_factory=set)
    #: Send with a wrong checksum.
    bad_checksum: set[str] = field(default_factory=set)
    #: Skip a counter value in every frame (the counter jumps by 2).
    counter_jump: set[str] = field(default_factory=set)
    #: Send one byte short.
    wrong_dlc: set[str] = field(default_factory=set)
    #: Fault bits to set, per device: e.g. {'drive_left': {'FaultOvertemp'}}.
    fault_bits: dict[str, set[str]] = field(default_factory=dict)

    def hits(self, which: set[str], spec: FrameSpec, device: str) -> bool:
        """Does a fault set name this frame or its device?"""
        return bool(which) and (spec.name in which or device in which)


@dataclass
class _Drive:
    torque: float = 0.0
    hold: bool = True
    last: float | None = None


@dataclass
class _Tx:
    spec: FrameSpec
    device: str
    role: str
    period: float
    due: float = -math.inf


#: Counts [1] by which an angle may fall short of a whole count and still read it (float rounding of
#: an angle that is a whole number of counts, as a quantised encoder upstream gives it).
_COUNT_EPS = 1e-6


def encoder_counts(angle: float, counts_per_rev: int) -> int:
    """The encoder count of a wheel angle [rad]: floor(angle / 2 pi * counts_per_rev), robust to float rounding.

    An angle that is a whole number c of counts (c * 2 pi / counts_per_rev, e.g. from an encoder
    model in front) reads c, not c - 1 as a bare floor gives for about one count in fourteen.
    """
    return math.floor(angle / (2.0 * math.pi) * counts_per_rev + _COUNT_EPS)


class WalkerEmulator(BusWorker):
    """The drives and sensors of the walker on ``bus``; see the module doc."""

    def __init__(self, bus: can.BusABC, protocol: Protocol | None = None, *,
                 wheels: WheelsFn, force: Callable[[], float],
                 specific_force: Callable[[], tuple[float, float, float]],
                 on_command: Callable[[Command], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, watchdog: float = 0.1,
                 counts_per_rev: int = 4096, devices: tuple[str, ...] = DEVICES,
                 faults: EmulatorFaults | None = None, listen: bool = True) -> None:
        """Answer on ``bus`` (which stays the caller's to shut down); ``listen=False``: no Notifier."""
        if not (math.isfinite(watchdog) and watchdog > 0):
            msg = f'emulator watchdog must be a positive time in s, got {watchdog!r}'
            raise CanLayerInitializationError(msg)
        if not (isinstance(counts_per_rev, int) and counts_per_rev > 0):
            msg = f'emulator counts_per_rev must be a positive integer, got {counts_per_rev!r}'
            raise CanLayerInitializationError(msg)
        self.bus = bus
        self.protocol = protocol or Protocol.load()
        self.wheels_fn = wheels
        self.force_fn = force
        self.specific_force_fn = specific_force
        self.on_command = on_command
        self.clock = clock
        self.watchdog = watchdog
        self.counts_per_rev = counts_per_rev
        self.faults = faults or EmulatorFaults()
        self.stats: dict[str, int] = {'tx': 0, 'tx_failed': 0, 'rx_commands': 0, 'rx_rejected': 0}
        self._lock = threading.RLock()
        self._drives = {d: _Drive() for d in DRIVES}
        self._tx_counter = RollingCounter()
        self._rx_counter = CounterCheck()
        lay = self.protocol.layout
        self._cmd_ids: dict[tuple[int, bool], str] = {}
        self._tx: list[_Tx] = []
        #: (device, role) -> wall time [s, time.time()] just before the last send of that frame.
        self.sent_at: dict[tuple[str, str], float] = {}
        for dev in devices:
            for role, spec in self.protocol.frames_of(dev).items():
                if role == 'command':
                    self._cmd_ids[(spec.frame_id, spec.is_extended)] = dev
                else:
                    self._tx.append(_Tx(spec, dev, role, spec.cycle_time or 0.01))
        self._state_values = {}
        for dev in DRIVES:
            hb = lay.drive(dev).heartbeat
            if hb is not None and dev in devices:
                spec = self.protocol.frame(hb)
                table = spec.choices.get(lay.drive(dev).state, {})
                self._state_values[dev] = {v: k for k, v in table.items()}
        self._init_worker()
        if listen:
            self._listen([CallbackListener(self._receive, self._receive_error)])

    # ----------------------------------------------------------------- commands in

    def _receive_error(self, exc: Exception) -> None:
        log.warning('emulator bus receive failed: %s', exc)
        self._stop.wait(0.05)

    def _receive(self, msg: can.Message) -> None:
        try:
            dev = self._cmd_ids.get((msg.arbitration_id, bool(msg.is_extended_id)))
            if dev is None or msg.is_error_frame:
                return
            now = self.clock()
            try:
                dec = self.protocol.decode(msg)
                self._rx_counter.check(dec)
            except FrameError as err:
                self.stats['rx_rejected'] += 1
                log.debug('emulator %s rejected a command: %s', dev, err)
                return
            d = self.protocol.layout.drive(dev)
            cmd = Command(dev, float(dec.values[d.torque]), bool(dec.values[d.hold]), now, float(msg.timestamp))
            with self._lock:
                drv = self._drives[dev]
                drv.torque, drv.hold, drv.last = cmd.torque, cmd.hold, now
                self.stats['rx_commands'] += 1
            if self.on_command is not None:
                self.on_command(cmd)
        except Exception:
            log.exception('emulator receive failed')

    def _tripped(self, dev: str, now: float) -> bool:
        last = self._drives[dev].last
        return last is None or now - last > self.watchdog

    def applied(self, now: float | None = None) -> AppliedTorques:
        """The torques [N m] and brakes the drives apply at ``now`` (watchdog included)."""
        t = self.clock() if now is None else now
        with self._lock:
            out = []
            for dev in DRIVES:
                drv = self._drives[dev]
                trip = self._tripped(dev, t)
                hold = trip or drv.hold
                out.append((0.0 if hold else drv.torque, hold, trip))
        (tr, hr, wr), (tl, hl, wl) = out
        return AppliedTorques(tr, tl, hr, hl, wr, wl)

    # ----------------------------------------------------------------- frames out

    def _values(self, tx: _Tx, now: float, wheels: tuple | None) -> dict[str, float]:
        lay = self.protocol.layout
        spec = tx.spec
        vals: dict[str, float] = {}
        faults = set(self.faults.fault_bits.get(tx.device, ()))
        if tx.device in DRIVES:
            d = lay.drive(tx.device)
            trip = self._tripped(tx.device, now)
            drv = self._drives[tx.device]
            fault_state = bool(faults)
            if tx.role == 'feedback':
                i = 0 if tx.device == DRIVE_RIGHT else 1
                angle, speed = (wheels[i] if wheels is not None else (math.nan, math.nan))
                bad = not (math.isfinite(angle) and math.isfinite(speed))
                if bad:
                    angle, speed = 0.0, 0.0
                    faults.add(d.encoder_fault)
                sig = spec.message.get_signal_by_name(d.position)
                mod = 1 << sig.length
                counts = encoder_counts(angle, self.counts_per_rev)
                counts = (counts + mod // 2) % mod - mod // 2 if sig.is_signed else counts % mod
                vals[d.position] = counts
                vals[d.velocity] = self.protocol.clamp(spec, d.velocity, speed)
                vals[d.enabled] = 1
                vals[d.brake] = 1 if (trip or drv.hold) else 0
                vals[d.watchdog] = 1 if trip else 0
                vals[d.torque_limited] = 0
            elif tx.role == 'heartbeat':
                name = 'Fault' if fault_state else ('SafeStop' if trip else 'Operational')
                default = {'Operational': 1, 'SafeStop': 2, 'Fault': 3}[name]
                vals[d.state] = self._state_values.get(tx.device, {}).get(name, default)
        elif tx.device == FORCE:
            f = lay.force
            try:
                value = float(self.force_fn())
            except Exception:  # noqa: BLE001 - a broken source is a sensor fault
                value = math.nan
            if not math.isfinite(value):
                value = 0.0
                faults.add(f.sensor_fault)
            c = self.protocol.clamp(spec, f.force, value)
            if c != value:
                faults.add(f.overload)
            vals[f.force] = c
        elif tx.device == SLOPE:
            s = lay.slope
            try:
                acc = tuple(float(a) for a in self.specific_force_fn())
                if len(acc) != 3:
                    acc = (math.nan,) * 3
            except Exception:  # noqa: BLE001
                acc = (math.nan,) * 3
            if not all(math.isfinite(a) for a in acc):
                acc = (0.0, 0.0, 0.0)
                faults.add(s.sensor_fault)
            for name, a in zip((s.ax, s.ay, s.az), acc):
                c = self.protocol.clamp(spec, name, a)
                if c != a:
                    faults.add(s.saturated)
                vals[name] = c
        for b in faults:
            if b in spec.signals and (tx.role != 'heartbeat'):
                vals[b] = 1
        return {k: v for k, v in vals.items() if k in spec.signals}

    def _frame(self, tx: _Tx, now: float, wheels: tuple | None) -> can.Message:
        spec = tx.spec
        counter = self._tx_counter.peek(spec)
        if self.faults.hits(self.faults.counter_jump, spec, tx.device):
            self._tx_counter.advance(spec)
            counter = self._tx_counter.peek(spec)
        msg = self.protocol.encode(spec, self._values(tx, now, wheels), counter)
        self._tx_counter.advance(spec)
        if self.faults.hits(self.faults.bad_checksum, spec, tx.device) and spec.checksum_byte is not None:
            data = bytearray(msg.data)
            data[spec.checksum_byte] ^= 0x5A
            msg.data = data
        if self.faults.hits(self.faults.wrong_dlc, spec, tx.device):
            msg.data = bytearray(msg.data[:-1])
            msg.dlc = len(msg.data)
        return msg

    def tick(self, now: float | None = None) -> int:
        """Send every frame whose cycle time has come at ``now``; the number of frames sent."""
        t = self.clock() if now is None else now
        due = [tx for tx in self._tx if t >= tx.due]
        if not due:
            return 0
        wheels = None
        if any(tx.role == 'feedback' for tx in due):
            try:
                wheels = self.wheels_fn()
            except Exception:  # noqa: BLE001 - a broken source is an encoder fault
                wheels = None
        sent = 0
        for tx in due:
            tx.due = t + tx.period if t - tx.due > tx.period else tx.due + tx.period
            if self.faults.hits(self.faults.silent, tx.spec, tx.device):
                continue
            with self._lock:
                try:
                    msg = self._frame(tx, t, wheels)
                except Exception:
                    log.exception('emulator cannot encode %s', tx.spec.name)
                    continue
            try:
                stamp = time.time()  # what a virtual bus stamps the frame with (wall clock, s)
                self.bus.send(msg)
                self.sent_at[(tx.device, tx.role)] = stamp
                self.stats['tx'] += 1
                sent += 1
            except Exception as exc:  # noqa: BLE001 - the mock keeps going
                self.stats['tx_failed'] += 1
                log.debug('emulator send of %s failed: %s', tx.spec.name, exc)
        return sent

    def send_error_frame(self, **kind: bool) -> None:
        """Put an error frame on the bus (:func:`walkassist_ros.can.error_frames.error_frame` flags)."""
        self.bus.send(error_frame(**kind))

    # ----------------------------------------------------------------- own thread

    def start(self, period: float = 0.001) -> None:
        """Tick from a thread of its own every ``period`` s on the emulator's clock."""
        self._start_ticking(self.tick, period, 'WalkerEmulator')
