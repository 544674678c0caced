"""The walker's bus driver: torque commands out; wheel feedback, handle force and slope in; faults reported.

:class:`WalkerBus` takes a ``can.BusABC`` from outside (socketcan, virtual,
remote: see :mod:`walkassist_ros.can.bus`) and receives through a
``can.Notifier``. It keeps the latest checked value of every device with its
receive time, watches each device's frames for silence, reads bus faults from
error frames (python-can's ``bus.state`` is not reliable on socketcan), and
turns every problem into a *condition*:

* a condition is keyed by (source, kind, frame); source is a device name or
  ``'bus'``; its level follows diagnostic_msgs (WARN 1, ERROR 2);
* it is reported when it begins (:class:`Fault` with ``active=True``), again at
  most once per ``report_interval`` while it keeps occurring (with the count),
  and when it clears (``active=False``), through the ``on_fault`` callback and
  the :attr:`WalkerBus.faults` queue;
* it clears only after the evidence of health has lasted its back-off: e.g. a
  device that timed out must deliver good frames for ``backoff`` seconds
  before its readings count as valid again. The back-off starts at
  ``backoff_initial`` and doubles (up to ``backoff_max``) each time the same
  condition returns within ``backoff_max`` of clearing.

An ERROR condition of a device makes that device's readings invalid (except
the drive *status* conditions below, which say what the drive does, not that
its measurement is wrong); bus-off and error-passive make every reading invalid; a failed send (e.g. ENOBUFS)
leaves the readings valid but :meth:`WalkerBus.healthy` false, and the next
send is tried only after the back-off (the drives' watchdog meanwhile holds
the walker). Malformed frames are dropped: a bad checksum, length or range is
an ERROR of the device it claims to come from, a counter that repeats or jumps
a WARN; unknown ids are a WARN of the bus. Nothing on the receive path raises.

Drive supervision (each a condition of the drive, naming it and the status):
``Enabled=0`` (``disabled``), ``WatchdogTripped`` (``watchdog_tripped``),
``BrakeEngaged`` although the last command frames asked no hold for longer
than ``status_grace`` (``brake_engaged``), heartbeat states other than the
layout's operational ones, e.g. Boot, SafeStop (``state``): ERROR; ``TorqueLimited``
(``torque_limited``): WARN; Fault* bits and the heartbeat state Fault stay
``device_fault`` (ERROR, readings invalid), heartbeat silence a ``timeout``.

Position plausibility: a feedback frame whose position moved further than
its velocity allows over the frame interval (``1.5 max(|w_prev|, |w|) dt +
position_tolerance``, dt the larger of the receive interval and the frames
counted times the DBC cycle) is refused (``implausible``, ERROR). After
``position_rebase_frames`` such frames that agree with each other (an
encoder that restarted elsewhere) the position is re-based: the unwrapped
position goes on from where it was, without the jump.

Commands: a hold request goes out as zero torque with ``Hold=1``, and every
torque goes out on the DBC's raw grid rounded toward zero, so that no frame
carries more torque than was asked.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Self

import can

from walkassist_ros.can.errors import (
    CanLayerInitializationError,
    CanLayerOperationError,
    FrameError,
)
from walkassist_ros.can.protocol import (
    DEVICES,
    DRIVE_LEFT,
    DRIVE_RIGHT,
    DRIVES,
    FORCE,
    SLOPE,
    CounterCheck,
    FrameSpec,
    Protocol,
    RollingCounter,
)

__all__ = [
    'BUS', 'DriverConfig', 'Fault', 'FaultTracker', 'ForceReading', 'Level', 'Reading', 'SlopeReading', 'WalkerBus',
    'WheelFeedback', 'WheelReading', 'classify_error_frame', 'error_frame', 'is_canopen_id',
]

log = logging.getLogger(__name__)

#: The source name of bus-wide conditions.
BUS = 'bus'

# SocketCAN error frame classes (linux/can/error.h), in the arbitration id.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# Controller status, data[1] when CAN_ERR_CRTL is set.
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


class Level(IntEnum):
    """Fault levels, the values of diagnostic_msgs/DiagnosticStatus."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True, slots=True)
class Fault:
    """One report: a condition began or occurs again (``active``), or cleared (``not active``, level OK)."""

    time: float
    source: str
    kind: str
    level: Level
    message: str
    active: bool
    frame: str = ''
    #: Occurrences folded into this report (since the previous one).
    count: int = 1


@dataclass(frozen=True, slots=True)
class WheelReading:
    """One wheel's latest feedback: position [rad] (unwrapped), velocity [rad/s], raw counts; status bits."""

    position: float
    velocity: float
    counts: int
    #: Receive time on the driver's clock [s]; NaN if none yet.
    stamp: float
    valid: bool
    #: Why the reading is invalid ('' when valid).
    reason: str
    status: Mapping[str, int] = field(default_factory=dict)
    #: The drive's heartbeat state (VAL_ name; CiA 402: the state machine's state), None before its first heartbeat.
    state: str | None = None
    #: The torque [N m] the drive reports it applies (CiA 402: 0x6077), NaN where the drive does not report it.
    torque: float = math.nan


@dataclass(frozen=True, slots=True)
class WheelFeedback:
    """Both wheels."""

    right: WheelReading
    left: WheelReading

    @property
    def valid(self) -> bool:
        """Both wheels valid."""
        return self.right.valid and self.left.valid


@dataclass(frozen=True, slots=True)
class ForceReading:
    """The handle force [N] along the heading, positive forward."""

    force: float
    stamp: float
    valid: bool
    reason: str


@dataclass(frozen=True, slots=True)
class SlopeReading:
    """The slope sensor's specific force [m/s^2] in body axes."""

    ax: float
    ay: float
    az: float
    stamp: float
    valid: bool
    reason: str


Reading = WheelReading | ForceReading | SlopeReading


@dataclass(frozen=True)
class DriverConfig:
    """Parameters of :class:`WalkerBus` (times in s)."""

    #: Encoder counts per wheel revolution (the drive's feedback Position signal).
    counts_per_rev: int = 4096
    #: A frame stream is silent after this many of its DBC cycle times.
    timeout_cycles: float = 5.0
    #: Timeout of a frame whose DBC gives no cycle time.
    default_timeout: float = 0.1
    #: Per-frame timeouts by DBC frame name, overriding the above.
    timeouts: Mapping[str, float] = field(default_factory=dict)
    backoff_initial: float = 0.1
    backoff_factor: float = 2.0
    backoff_max: float = 5.0
    #: A condition that keeps occurring is reported again at most this often.
    report_interval: float = 1.0
    #: Period of the internal monitor thread that checks timeouts; None: the caller calls check().
    monitor_period: float | None = 0.01
    #: Timeout of one bus.send().
    send_timeout: float = 0.005
    #: Which devices this instance listens to and watches (a sensor node may take one).
    devices: tuple[str, ...] = DEVICES
    #: Size of the fault queue; the oldest report is dropped when full.
    queue_size: int = 1000
    #: Time [s] a drive may take to follow a command (release its brake) before its status counts against it.
    status_grace: float = 0.03
    #: Position change [rad] a feedback frame may show beyond what its velocity explains.
    position_tolerance: float = 0.05
    #: Consecutive implausible but mutually consistent positions after which the position is re-based.
    position_rebase_frames: int = 3
    #: The bus also carries CANopen (CiA 402 drives): ids of its predefined connection set that the DBC does
    #: not define are ignored instead of reported as unknown.
    ignore_canopen: bool = False

    def __post_init__(self) -> None:
        """Validate."""
        def pos(name: str, v: float) -> None:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                msg = f'CAN driver parameter {name} must be a positive finite number, got {v!r}'
                raise CanLayerInitializationError(msg)
        pos('counts_per_rev', self.counts_per_rev)
        pos('timeout_cycles', self.timeout_cycles)
        pos('default_timeout', self.default_timeout)
        pos('backoff_initial', self.backoff_initial)
        pos('backoff_max', self.backoff_max)
        pos('report_interval', self.report_interval)
        pos('send_timeout', self.send_timeout)
        pos('status_grace', self.status_grace)
        pos('position_tolerance', self.position_tolerance)
        if not (isinstance(self.position_rebase_frames, int) and 1 <= self.position_rebase_frames <= 1000):
            msg = f'CAN driver parameter position_rebase_frames must be an integer in [1, 1000], ' \
                  f'got {self.position_rebase_frames!r}'
            raise CanLayerInitializationError(msg)
        for k, v in self.timeouts.items():
            pos(f'timeouts[{k!r}]', v)
        if self.monitor_period is not None:
            pos('monitor_period', self.monitor_period)
        if not (math.isfinite(self.backoff_factor) and self.backoff_factor >= 1.0):
            msg = f'CAN driver parameter backoff_factor must be >= 1, got {self.backoff_factor!r}'
            raise CanLayerInitializationError(msg)
        if self.backoff_max < self.backoff_initial:
            msg = 'CAN driver parameter backoff_max must be >= backoff_initial'
            raise CanLayerInitializationError(msg)
        bad = [d for d in self.devices if d not in DEVICES]
        if bad or not self.devices:
            msg = f'CAN driver devices must be a non-empty subset of {DEVICES}, got {self.devices!r}'
            raise CanLayerInitializationError(msg)


def error_frame(*, bus_off: bool = False, passive: bool = False, warning: bool = False,
                protocol: bool = False, ack: bool = False, restarted: bool = False,
                active: bool = False) -> can.Message:
    """A SocketCAN-style error frame (class bits in the id, controller status in data[1])."""
    cls = 0
    ctrl = 0
    if bus_off:
        cls |= CAN_ERR_BUSOFF
    if passive:
        cls |= CAN_ERR_CRTL
        ctrl |= CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
    if warning:
        cls |= CAN_ERR_CRTL
        ctrl |= CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING
    if active:
        cls |= CAN_ERR_CRTL
        ctrl |= CAN_ERR_CRTL_ACTIVE
    if protocol:
        cls |= CAN_ERR_PROT
    if ack:
        cls |= CAN_ERR_ACK
    if restarted:
        cls |= CAN_ERR_RESTARTED
    data = bytearray(8)
    data[1] = ctrl
    return can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=False, dlc=8, data=bytes(data))


def classify_error_frame(msg: can.Message) -> list[tuple[str, Level, str]]:
    """(kind, level, description) of the conditions an error frame reports.

    kind is ``bus_off`` or ``error_passive`` (ERROR), ``bus_error`` (WARN:
    error warning, protocol, ACK, lost arbitration, transceiver, overflow,
    timeout), or ``restarted`` / ``error_active`` (OK: the controller
    recovered; not a condition).
    """
    cls = msg.arbitration_id
    d = bytes(msg.data) + bytes(8)
    ctrl = d[1] if cls & CAN_ERR_CRTL else 0
    out: list[tuple[str, Level, str]] = []
    if cls & CAN_ERR_BUSOFF:
        out.append(('bus_off', Level.ERROR, 'bus-off: the CAN controller left the bus'))
    if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
        out.append(('error_passive', Level.ERROR, f'error passive (controller status 0x{ctrl:02X})'))
    parts = []
    if ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
        parts.append('error warning')
    if ctrl & (CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW):
        parts.append('controller buffer overflow')
    for bit, name in ((CAN_ERR_TX_TIMEOUT, 'TX timeout'), (CAN_ERR_LOSTARB, 'lost arbitration'),
                      (CAN_ERR_PROT, 'protocol violation'), (CAN_ERR_TRX, 'transceiver'),
                      (CAN_ERR_ACK, 'no ACK'), (CAN_ERR_BUSERROR, 'bus error')):
        if cls & bit:
            parts.append(name)
    if parts:
        out.append(('bus_error', Level.WARN, 'error frame: ' + ', '.join(parts)))
    if cls & CAN_ERR_RESTARTED:
        out.append(('restarted', Level.OK, 'controller restarted'))
    if ctrl & CAN_ERR_CRTL_ACTIVE:
        out.append(('error_active', Level.OK, 'controller back to error active'))
    if not out:
        out.append(('bus_error', Level.WARN, f'error frame with class 0x{cls:X}'))
    return out


def is_canopen_id(can_id: int, extended: bool = False) -> bool:
    """Whether a standard id belongs to CANopen's predefined connection set (NMT, SYNC, EMCY, TIME, PDO, SDO, ...)."""
    if extended:
        return False
    return (can_id in (0x000, 0x080, 0x100, 0x7E4, 0x7E5) or 0x081 <= can_id <= 0x0FF or 0x181 <= can_id <= 0x67F
            or 0x701 <= can_id <= 0x77F)


# ----------------------------------------------------------------------------- internals

@dataclass
class _Condition:
    source: str
    kind: str
    frame: str
    level: Level
    message: str
    since: float
    backoff: float
    #: Time from which health has been seen without the problem recurring (None: still failing).
    good_since: float | None = None
    last_report: float = 0.0
    unreported: int = 0
    #: Evidence clears it after 0 s instead of the back-off (the back-off acts elsewhere).
    immediate: bool = False
    #: An ERROR makes the source's readings invalid (False: a drive status, the measurement itself is good).
    invalidates: bool = True


@dataclass
class _Stream:
    spec: FrameSpec
    device: str
    role: str
    timeout: float
    last_rx: float | None = None
    values: dict[str, float] | None = None


@dataclass
class _Wheel:
    counts: int = 0
    raw: int | None = None
    velocity: float = math.nan
    status: dict[str, int] = field(default_factory=dict)
    state: str | None = None
    #: Counter of the last accepted feedback frame.
    counter: int | None = None
    #: The last refused (implausible) frame: raw counts, velocity, receive time, counter; and how many agree.
    suspect: tuple[int, float, float, int | None] | None = None
    suspects: int = 0


#: Drive status conditions: ERROR (WARN for torque_limited) without making the readings invalid.
STATUS_KINDS = ('disabled', 'watchdog_tripped', 'brake_engaged', 'torque_limited', 'state')


class _Listener(can.Listener):
    """The Notifier's listener: hands frames to the driver and swallows everything."""

    def __init__(self, driver: WalkerBus) -> None:
        self._driver = driver

    def on_message_received(self, msg: can.Message) -> None:
        self._driver._receive(msg)

    def on_error(self, exc: Exception) -> None:
        self._driver._receive_error(exc)

    def stop(self) -> None:
        pass


class FaultTracker:
    """The condition model of the module doc (begin, repeat at most once per report interval, clear after back-off).

    Shared by the drive backends (:class:`WalkerBus`, and the CiA 402 master of
    :mod:`walkassist_ros.can.cia402`). A subclass sets ``config`` (``backoff_initial``,
    ``backoff_factor``, ``backoff_max``, ``report_interval`` [s]), ``on_fault``, ``faults``
    (a queue), ``stats`` (with ``faults_dropped``) and calls :meth:`_init_tracker`.
    """

    config: Any
    on_fault: Callable[[Fault], None] | None
    faults: queue.Queue[Fault]
    stats: dict[str, int]

    def _init_tracker(self) -> None:
        self._lock = threading.RLock()
        self._flush_lock = threading.Lock()
        self._pending: list[Fault] = []
        self._conditions: dict[tuple[str, str, str], _Condition] = {}
        self._history: dict[tuple[str, str, str], tuple[float, float]] = {}

    # ----------------------------------------------------------------- conditions

    def _occur(self, now: float, source: str, kind: str, level: Level, message: str, frame: str = '',
               *, quiet_clears: bool = False, immediate: bool = False, invalidates: bool = True) -> _Condition:
        """The problem (source, kind, frame) happened now: begin or repeat its condition."""
        key = (source, kind, frame)
        c = self._conditions.get(key)
        if c is None:
            backoff = self.config.backoff_initial
            hist = self._history.get(key)
            if hist is not None and now - hist[1] < self.config.backoff_max:
                backoff = min(self.config.backoff_max, hist[0] * self.config.backoff_factor)
            c = _Condition(source, kind, frame, level, message, now, backoff, immediate=immediate,
                           invalidates=invalidates)
            self._conditions[key] = c
            c.last_report = now
            self._pending.append(Fault(now, source, kind, level, message, True, frame, 1))
        else:
            c.message = message
            c.level = max(c.level, level)
            c.unreported += 1
            if now - c.last_report >= self.config.report_interval:
                self._pending.append(Fault(now, source, kind, c.level, message, True, frame, c.unreported))
                c.last_report = now
                c.unreported = 0
        c.good_since = now if quiet_clears else None
        return c

    def _evidence(self, now: float, pred: Callable[[_Condition], bool]) -> None:
        """Health seen now for every condition ``pred`` selects."""
        for c in self._conditions.values():
            if c.good_since is None and pred(c):
                c.good_since = now

    def _settle(self, now: float) -> None:
        """Clear the conditions whose evidence of health has lasted their back-off."""
        done = [k for k, c in self._conditions.items()
                if c.good_since is not None and now - c.good_since >= (0.0 if c.immediate else c.backoff)]
        for key in done:
            c = self._conditions.pop(key)
            self._history[key] = (c.backoff, now)
            msg = f'recovered: {c.message} (lasted {now - c.since:.3f} s, back-off {c.backoff:.3g} s)'
            self._pending.append(Fault(now, c.source, c.kind, Level.OK, msg, False, c.frame, 0))

    def _flush(self) -> None:
        """Hand the pending reports to the queue and the callback, in order, one thread at a time (without the lock)."""
        with self._flush_lock:
            with self._lock:
                pending, self._pending = self._pending, []
            self._dispatch(pending)

    def _dispatch(self, pending: list[Fault]) -> None:
        for f in pending:
            if f.active:
                log.warning('CAN fault %s/%s %s: %s', f.source, f.kind, f.frame, f.message)
            else:
                log.info('CAN %s/%s %s: %s', f.source, f.kind, f.frame, f.message)
            while True:
                try:
                    self.faults.put_nowait(f)
                    break
                except queue.Full:
                    try:
                        self.faults.get_nowait()
                        self.stats['faults_dropped'] += 1
                    except queue.Empty:
                        pass
            if self.on_fault is not None:
                try:
                    self.on_fault(f)
                except Exception:
                    log.exception('CAN on_fault callback failed')

    def active_faults(self) -> list[Fault]:
        """The conditions in force now, as reports (for a periodic /diagnostics status)."""
        with self._lock:
            return [Fault(c.since, c.source, c.kind, c.level, c.message, True, c.frame, 1)
                    for c in self._conditions.values()]

    def healthy(self) -> bool:
        """No ERROR condition anywhere (bus, send path, every watched device)."""
        with self._lock:
            return not any(c.level >= Level.ERROR for c in self._conditions.values())

    def drain_faults(self) -> list[Fault]:
        """Every report queued since the last drain."""
        out = []
        while True:
            try:
                out.append(self.faults.get_nowait())
            except queue.Empty:
                return out


class WalkerBus(FaultTracker):
    """Driver of the walker's CAN bus. Thread-safe; see the module doc for the fault model.

    ``on_fault(fault)`` and ``on_update(device, reading)`` run on the
    Notifier's (or the monitor's, or the caller's) thread, after the driver's
    lock is released; keep them short. Reports are dispatched one thread at a
    time, in the order they arose. ``on_update`` is called for every valid
    feedback, force or slope frame (not for heartbeats) with the new reading,
    so that a node can publish at the frame rate. ``clock`` gives the time [s] used for
    stamps, timeouts and back-offs (default ``time.monotonic``).
    """

    def __init__(self, bus: can.BusABC, protocol: Protocol | None = None, config: DriverConfig | None = None,
                 *, on_fault: Callable[[Fault], None] | None = None,
                 on_update: Callable[[str, Reading], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, start: bool = True) -> None:
        """Set up (and by default start) receiving on ``bus``; the bus stays the caller's to shut down."""
        self.bus = bus
        self.protocol = protocol or Protocol.load()
        self.config = config or DriverConfig()
        self.on_fault = on_fault
        self.on_update = on_update
        self.clock = clock
        #: Every report, oldest first (bounded: the oldest is dropped when full).
        self.faults: queue.Queue[Fault] = queue.Queue(self.config.queue_size)
        self._init_tracker()
        #: The last torque command that went out: (tau_r, tau_l, hold, time), after sanitising; None before.
        self.last_command: tuple[float, float, bool, float] | None = None
        self._counters_rx = CounterCheck()
        self._counters_tx = RollingCounter()
        self._retry_at = -math.inf
        self._started_at = clock()
        self._streams: dict[tuple[int, bool], _Stream] = {}
        self._by_device: dict[str, list[_Stream]] = {d: [] for d in self.config.devices}
        self._wheels = {d: _Wheel() for d in DRIVES}
        #: Per drive: since when [s] the command frames that went out have asked no hold (None: hold asked, or
        #: nothing sent yet, when a drive holds by itself).
        self._released_at: dict[str, float | None] = dict.fromkeys(DRIVES)
        self._rad_per_count = 2.0 * math.pi / self.config.counts_per_rev
        self._rx_ignored: set[tuple[int, bool]] = set()
        lay = self.protocol.layout
        for dev in self.config.devices:
            for role, spec in self.protocol.frames_of(dev).items():
                if role == 'command':
                    continue
                timeout = self.config.timeouts.get(spec.name)
                if timeout is None:
                    timeout = (self.config.timeout_cycles * spec.cycle_time if spec.cycle_time
                               else self.config.default_timeout)
                st = _Stream(spec, dev, role, timeout)
                self._streams[(spec.frame_id, spec.is_extended)] = st
                self._by_device[dev].append(st)
        # Frames of the database that this instance does not watch are ignored silently.
        for spec in self.protocol.frames:
            if (spec.frame_id, spec.is_extended) not in self._streams:
                self._rx_ignored.add((spec.frame_id, spec.is_extended))
        self._commands = {d: self.protocol.frame(lay.drive(d).command) for d in DRIVES}
        self.stats: dict[str, int] = {'rx': 0, 'rx_valid': 0, 'rx_dropped': 0, 'error_frames': 0,
                                      'tx': 0, 'tx_failed': 0, 'faults_dropped': 0}
        self._notifier: can.Notifier | None = None
        self._monitor: threading.Thread | None = None
        self._stop = threading.Event()
        if start:
            self.start()

    # ----------------------------------------------------------------- life cycle

    def start(self) -> None:
        """Start the Notifier (and the monitor thread if ``monitor_period`` is set)."""
        if self._notifier is not None:
            return
        self._stop.clear()
        self._started_at = self.clock()
        self._notifier = can.Notifier(self.bus, [_Listener(self)], timeout=0.02)
        if self.config.monitor_period is not None:
            self._monitor = threading.Thread(target=self._monitor_loop, name='WalkerBus monitor', daemon=True)
            self._monitor.start()

    def stop(self) -> None:
        """Stop receiving and monitoring (the bus itself is not shut down)."""
        self._stop.set()
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self._monitor is not None:
            self._monitor.join(1.0)
            self._monitor = None

    close = stop

    def __enter__(self) -> Self:
        """Context manager: started on construction, stopped on exit."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop."""
        self.stop()

    def _monitor_loop(self) -> None:
        period = self.config.monitor_period or 0.01
        while not self._stop.wait(period):
            try:
                self.check()
            except Exception:
                log.exception('CAN driver monitor failed')

    # ----------------------------------------------------------------- receive path

    def _receive(self, msg: can.Message) -> None:
        """Listener entry: never raises."""
        update: tuple[str, Reading] | None = None
        try:
            with self._lock:
                update = self._handle(msg, self.clock())
        except Exception as exc:  # noqa: BLE001 - the receive path must never raise
            try:
                with self._lock:
                    self._occur(self.clock(), BUS, 'internal', Level.ERROR,
                                f'receive path failed on a frame: {type(exc).__name__}: {exc}')
            except Exception:
                log.exception('CAN driver receive path failed')
        self._flush()
        if update is not None and self.on_update is not None:
            try:
                self.on_update(*update)
            except Exception:
                log.exception('CAN on_update callback failed')

    def _receive_error(self, exc: Exception) -> None:
        """The bus's recv() raised (e.g. a remote server went away): report, and do not spin."""
        try:
            with self._lock:
                self._occur(self.clock(), BUS, 'receive', Level.ERROR, f'bus receive failed: {exc}')
        except Exception:
            log.exception('CAN driver error handler failed')
        self._flush()
        self._stop.wait(0.05)

    def _handle(self, msg: can.Message, now: float) -> tuple[str, Reading] | None:
        self.stats['rx'] += 1
        if msg.is_error_frame:
            self.stats['error_frames'] += 1
            for kind, level, text in classify_error_frame(msg):
                if level > Level.OK:
                    self._occur(now, BUS, kind, level, text)
            return None
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        if key in self._rx_ignored:
            return None  # a frame of the database that this instance does not watch (e.g. the commands)
        st = self._streams.get(key)
        if st is None and self.config.ignore_canopen and is_canopen_id(msg.arbitration_id, msg.is_extended_id):
            return None  # CANopen on the same bus (the CiA 402 drives), not a frame of the DBC
        try:
            dec = self.protocol.decode(msg)
            self._counters_rx.check(dec)
        except FrameError as err:
            self.stats['rx_dropped'] += 1
            if st is None:
                self._occur(now, BUS, err.kind, Level.WARN, str(err), quiet_clears=True)
            elif err.kind == 'counter':
                self._occur(now, st.device, 'counter', Level.WARN, str(err), st.spec.name)
            else:
                if err.kind != 'format':  # the sender's frame, refused before its counter was read
                    self._counters_rx.rejected(st.spec.frame_id)
                self._occur(now, st.device, err.kind,
                            Level.WARN if err.kind == 'format' else Level.ERROR, str(err), st.spec.name)
            return None
        if st is None:  # cannot happen: every id of the database is watched or ignored
            return None
        dev = st.device
        name = dec.spec.name
        values = dec.values
        if st.role == 'feedback':
            why = self._implausible(st, dec, now)
            if why is not None:
                self.stats['rx_dropped'] += 1
                self._occur(now, dev, 'implausible', Level.ERROR, why, name)
                return None
        self.stats['rx_valid'] += 1
        faults = [s for s in dec.spec.fault_signals if values.get(s, 0)]
        st.last_rx = now
        st.values = values
        if st.role == 'heartbeat':
            d = self.protocol.layout.drive(dev)
            state = self.protocol.choice(dec.spec, d.state, values[d.state])
            self._wheels[dev].state = state
            number = str(int(values[d.state]))
            if state in d.fault_states or number in d.fault_states:
                faults.append(f'{d.state}={state}')
                self._evidence(now, lambda c: c.source == dev and c.kind == 'state' and c.frame == name)
            elif state not in d.operational_states and number not in d.operational_states:
                self._occur(now, dev, 'state', Level.ERROR, f'{dev} heartbeat state {state} ({name}): '
                            'the drive does not follow commands', name, invalidates=False)
            else:
                self._evidence(now, lambda c: c.source == dev and c.kind == 'state' and c.frame == name)
        if faults:
            self._occur(now, dev, 'device_fault', Level.ERROR,
                        f'{dev} reports {", ".join(faults)} in {dec.spec.name}', dec.spec.name)
        # health evidence: this stream's own conditions (not the drive's status: that is judged below), and
        # the bus's (a valid frame got through)
        self._evidence(now, lambda c: (c.source == dev and c.frame == name and c.kind not in STATUS_KINDS
                                       and not (faults and c.kind == 'device_fault'))
                       or (c.source == BUS and c.kind in ('bus_off', 'error_passive', 'bus_error', 'receive')))
        if st.role == 'feedback':
            self._accept_feedback(st, dec, now)
            self._supervise(dev, dec, now)
        self._settle(now)
        if st.role == 'feedback':
            return dev, self._wheel_reading(dev, now)
        if st.role == 'data':
            return dev, (self._force_reading(now) if dev == FORCE else self._slope_reading(now))
        return None

    def _position_delta(self, spec: FrameSpec, signal: str, raw: int, ref: int) -> int:
        """Counts from ``ref`` to ``raw`` of a wrapping position signal (the shorter way round)."""
        mod = 1 << spec.message.get_signal_by_name(signal).length
        delta = (raw - ref) % mod
        return delta - mod if delta >= mod // 2 else delta

    def _plausible(self, st: _Stream, dec: Any, raw: int, velocity: float, ref: tuple[int, float, float, int | None],
                   now: float) -> tuple[bool, float, float]:
        """Whether the move from ``ref`` (raw, velocity, receive time, counter) to this frame fits the velocities.

        Returns (plausible, move [rad], allowed [rad]).
        """
        d = self.protocol.layout.drive(st.device)
        ref_raw, ref_v, ref_t, ref_counter = ref
        move = self._position_delta(dec.spec, d.position, raw, ref_raw) * self._rad_per_count
        cycle = st.spec.cycle_time or self.config.default_timeout / self.config.timeout_cycles
        frames = 1
        if dec.counter is not None and ref_counter is not None:
            frames = (dec.counter - ref_counter) % st.spec.counter_modulus or st.spec.counter_modulus
        dt = max(frames * cycle, now - ref_t)
        allowed = 1.5 * max(abs(ref_v), abs(velocity)) * dt + self.config.position_tolerance
        return abs(move) <= allowed, move, allowed

    def _implausible(self, st: _Stream, dec: Any, now: float) -> str | None:
        """Why a feedback frame's position cannot be right given the velocities (None: plausible, or no reference).

        Re-bases after ``position_rebase_frames`` refused frames that agree with each other.
        """
        w = self._wheels[st.device]
        if w.raw is None or st.last_rx is None or now - st.last_rx > st.timeout:
            w.suspect, w.suspects = None, 0
            return None  # no recent reference: the first frame (after silence) sets it
        d = self.protocol.layout.drive(st.device)
        raw = int(dec.values[d.position])
        velocity = float(dec.values[d.velocity])
        ok, move, allowed = self._plausible(st, dec, raw, velocity, (w.raw, w.velocity, st.last_rx, w.counter), now)
        if ok:
            w.suspect, w.suspects = None, 0
            return None
        agree = w.suspect is not None and self._plausible(st, dec, raw, velocity, w.suspect, now)[0]
        w.suspects = w.suspects + 1 if agree else 1
        last_suspect = w.suspect
        w.suspect = (raw, velocity, now, dec.counter)
        if w.suspects >= self.config.position_rebase_frames and last_suspect is not None:
            # a lasting offset (an encoder that restarted elsewhere): go on from here without the jump
            w.counts += self._position_delta(dec.spec, d.position, raw, last_suspect[0]) - \
                self._position_delta(dec.spec, d.position, raw, w.raw)
            self._occur(now, st.device, 'implausible', Level.ERROR,
                        f'{st.device}: position offset by {move:.4g} rad for {w.suspects} frames of '
                        f'{dec.spec.name}: re-based (the unwrapped position goes on without the jump)',
                        dec.spec.name)
            w.suspect, w.suspects = None, 0
            return None
        return (f'{st.device}: position moved {move:.4g} rad in one {dec.spec.name} frame while the velocity '
                f'allows {allowed:.3g} rad: frame refused as implausible')

    def _accept_feedback(self, st: _Stream, dec: Any, now: float) -> None:
        """Store an accepted feedback frame: unwrap the position, keep velocity, status, counter."""
        d = self.protocol.layout.drive(st.device)
        w = self._wheels[st.device]
        values = dec.values
        raw = int(values[d.position])
        if w.raw is None:
            w.counts = raw
        else:
            w.counts += self._position_delta(dec.spec, d.position, raw, w.raw)
        w.raw = raw
        w.counter = dec.counter
        w.velocity = float(values[d.velocity])
        w.status = {s: int(values[s]) for s in (d.enabled, d.brake, d.watchdog, d.torque_limited) if s in values}
        w.status.update({s: int(values[s]) for s in dec.spec.fault_signals})

    def _supervise(self, dev: str, dec: Any, now: float) -> None:
        """The drive's status bits against what it was asked: a condition per unexpected status."""
        d = self.protocol.layout.drive(dev)
        v = dec.values
        name = dec.spec.name
        tripped = bool(v.get(d.watchdog, 0))
        released = self._released_at[dev]
        checks = [
            ('disabled', Level.ERROR, d.enabled in v and not v[d.enabled],
             f'{dev} reports {d.enabled}=0 in {name}: the drive is disabled and applies no torque'),
            ('watchdog_tripped', Level.ERROR, tripped,
             f'{dev} reports {d.watchdog} in {name}: no valid command reached it for its watchdog time; '
             'zero torque and holding brake'),
            ('brake_engaged', Level.ERROR,
             bool(v.get(d.brake, 0)) and not tripped and released is not None
             and now - released >= self.config.status_grace,
             f'{dev} reports {d.brake} in {name} although no hold was asked for '
             f'{self.config.status_grace:.3g} s: it applies no torque'),
            ('torque_limited', Level.WARN, bool(v.get(d.torque_limited, 0)),
             f'{dev} reports {d.torque_limited} in {name}: it applies less than the commanded torque'),
        ]
        for kind, level, bad, text in checks:
            if bad:
                self._occur(now, dev, kind, level, text, name, invalidates=False)
            else:
                self._evidence(now, lambda c, k=kind: c.source == dev and c.kind == k and c.frame == name)

    # ----------------------------------------------------------------- timeouts

    def check(self, now: float | None = None) -> None:
        """Check every watched frame for silence and clear recovered conditions (the monitor calls it)."""
        with self._lock:
            t = self.clock() if now is None else now
            for st in self._streams.values():
                last = st.last_rx if st.last_rx is not None else self._started_at
                if t - last > st.timeout:
                    what = (f'no {st.spec.name} frame for {t - last:.3f} s (timeout {st.timeout:.3g} s)'
                            if st.last_rx is not None else
                            f'no {st.spec.name} frame since start ({t - last:.3f} s, timeout {st.timeout:.3g} s)')
                    key = (st.device, 'timeout', st.spec.name)
                    if key not in self._conditions:
                        self._counters_rx.reset(st.spec.frame_id)
                    self._occur(t, st.device, 'timeout', Level.ERROR, f'{st.device} silent: {what}', st.spec.name)
            self._settle(t)
        self._flush()

    # ----------------------------------------------------------------- readings

    def _invalid_reason(self, device: str, stream: _Stream | None, now: float) -> str:
        for kind in ('bus_off', 'error_passive'):
            c = self._conditions.get((BUS, kind, ''))
            if c is not None:
                return c.message
        for c in self._conditions.values():
            if c.source == device and c.level >= Level.ERROR and c.invalidates:
                return c.message
        if stream is None or stream.last_rx is None:
            return f'no {device} data yet'
        if now - stream.last_rx > stream.timeout:
            return f'{device} data stale ({now - stream.last_rx:.3f} s old)'
        return ''

    def _primary(self, device: str) -> _Stream | None:
        for st in self._by_device.get(device, ()):
            if st.role in ('feedback', 'data'):
                return st
        return None

    def _wheel_reading(self, device: str, now: float) -> WheelReading:
        st = self._primary(device)
        w = self._wheels[device]
        if st is None:
            return WheelReading(math.nan, math.nan, 0, math.nan, False, f'{device} not watched by this driver')
        reason = self._invalid_reason(device, st, now)
        if st.last_rx is None:
            return WheelReading(math.nan, math.nan, 0, math.nan, False, reason, {}, w.state)
        return WheelReading(w.counts * self._rad_per_count, w.velocity, w.counts, st.last_rx, not reason, reason,
                            dict(w.status), w.state)

    def _force_reading(self, now: float) -> ForceReading:
        st = self._primary(FORCE)
        if st is None:
            return ForceReading(math.nan, math.nan, False, 'force sensor not watched by this driver')
        reason = self._invalid_reason(FORCE, st, now)
        if st.values is None or st.last_rx is None:
            return ForceReading(math.nan, math.nan, False, reason)
        return ForceReading(float(st.values[self.protocol.layout.force.force]), st.last_rx, not reason, reason)

    def _slope_reading(self, now: float) -> SlopeReading:
        st = self._primary(SLOPE)
        if st is None:
            return SlopeReading(math.nan, math.nan, math.nan, math.nan, False,
                                'slope sensor not watched by this driver')
        reason = self._invalid_reason(SLOPE, st, now)
        if st.values is None or st.last_rx is None:
            return SlopeReading(math.nan, math.nan, math.nan, math.nan, False, reason)
        s = self.protocol.layout.slope
        v = st.values
        return SlopeReading(float(v[s.ax]), float(v[s.ay]), float(v[s.az]), st.last_rx, not reason, reason)

    def wheel(self, device: str) -> WheelReading:
        """One wheel's latest feedback (``drive_right`` or ``drive_left``)."""
        if device not in DRIVES:
            msg = f'not a drive: {device!r} (expected one of {DRIVES})'
            raise KeyError(msg)
        with self._lock:
            return self._wheel_reading(device, self.clock())

    def wheels(self) -> WheelFeedback:
        """Both wheels' latest feedback."""
        with self._lock:
            now = self.clock()
            return WheelFeedback(self._wheel_reading(DRIVE_RIGHT, now), self._wheel_reading(DRIVE_LEFT, now))

    def force(self) -> ForceReading:
        """The latest handle force."""
        with self._lock:
            return self._force_reading(self.clock())

    def slope(self) -> SlopeReading:
        """The latest slope-sensor specific force."""
        with self._lock:
            return self._slope_reading(self.clock())

    def reading(self, device: str) -> Reading:
        """The latest reading of any device."""
        if device in DRIVES:
            return self.wheel(device)
        if device == FORCE:
            return self.force()
        if device == SLOPE:
            return self.slope()
        msg = f'unknown device {device!r} (known: {DEVICES})'
        raise KeyError(msg)

    # ----------------------------------------------------------------- send path

    def send_torque(self, tau_r: float, tau_l: float, hold: bool = False) -> bool:
        """Send both wheels' torque commands [N m] (and the holding brake); True if both frames went out.

        Never raises for bus trouble: a non-finite torque is replaced by zero
        torque with the holding brake (an ERROR report); one outside the DBC
        range is limited to it (a WARN report); a failed send is reported and
        the next attempt waits for the back-off; during bus-off nothing is sent.
        Hold means zero torque: with ``hold`` both frames carry Torque=0 and Hold=1.
        Torques go out on the DBC's raw grid rounded toward zero (never more than asked).
        """
        if not (DRIVE_RIGHT in self.config.devices and DRIVE_LEFT in self.config.devices):
            msg = f'this WalkerBus watches {self.config.devices}, not both drives: it cannot command torques'
            raise CanLayerOperationError(msg)
        lay = self.protocol.layout
        sent = False
        with self._lock:
            now = self.clock()
            cmds: list[tuple[str, float, bool]] = []
            bad = False
            clamped = False
            for dev, tau in ((DRIVE_RIGHT, tau_r), (DRIVE_LEFT, tau_l)):
                spec = self._commands[dev]
                try:
                    t = float(tau)
                except (TypeError, ValueError):
                    t = math.nan
                h = bool(hold)
                if not math.isfinite(t):
                    bad = True
                    t, h = 0.0, True
                elif h:
                    t = 0.0  # the holding brake: no torque
                else:
                    c = self.protocol.clamp(spec, lay.drive(dev).torque, t)
                    clamped = clamped or c != t
                    t = self.protocol.toward_zero(spec, lay.drive(dev).torque, c)
                cmds.append((dev, t, h))
            if bad:
                cmds = [(dev, 0.0, True) for dev, _, _ in cmds]
                self._occur(now, 'command', 'non_finite', Level.ERROR,
                            f'non-finite torque command ({tau_r!r}, {tau_l!r}): sent zero torque and the holding brake')
            else:
                self._evidence(now, lambda c: c.source == 'command' and c.kind == 'non_finite')
            if clamped:
                self._occur(now, 'command', 'range', Level.WARN,
                            f'torque command ({tau_r!r}, {tau_l!r}) outside the DBC range: limited')
            else:
                self._evidence(now, lambda c: c.source == 'command' and c.kind == 'range')
            if (BUS, 'bus_off', '') in self._conditions or now < self._retry_at:
                pass
            else:
                sent = self._send_frames(now, cmds)
            self._settle(now)
        self._flush()
        return sent

    def _send_frames(self, now: float, cmds: list[tuple[str, float, bool]]) -> bool:
        lay = self.protocol.layout
        for dev, tau, hold in cmds:
            spec = self._commands[dev]
            d = lay.drive(dev)
            try:
                msg = self.protocol.encode(spec, {d.torque: tau, d.hold: 1 if hold else 0},
                                           self._counters_tx.peek(spec))
            except CanLayerOperationError as exc:  # cannot happen after clamping, but never raise
                self._occur(now, 'command', 'encode', Level.ERROR, str(exc), spec.name)
                return False
            try:
                self.bus.send(msg, timeout=self.config.send_timeout)
            except Exception as exc:  # noqa: BLE001 - can.CanOperationError (ENOBUFS), CanTimeoutError, OSError, ...
                self.stats['tx_failed'] += 1
                key = (BUS, 'send_failed', '')
                c = self._conditions.get(key)
                if c is not None:
                    c.backoff = min(self.config.backoff_max, c.backoff * self.config.backoff_factor)
                errno = getattr(exc, 'error_code', None) or getattr(exc, 'errno', None)
                text = f'send of {spec.name} failed: {type(exc).__name__}: {exc}' + (
                    f' (errno {errno})' if errno else '')
                c = self._occur(now, BUS, 'send_failed', Level.ERROR, text, immediate=True)
                self._retry_at = now + c.backoff
                return False
            self.stats['tx'] += 1
            self._counters_tx.advance(spec)
            if hold:
                self._released_at[dev] = None
            elif self._released_at[dev] is None:
                self._released_at[dev] = now
        self._evidence(now, lambda c: c.source == BUS and c.kind == 'send_failed')
        (_, tau_r, hold_r), (_, tau_l, _) = cmds
        self.last_command = (tau_r, tau_l, hold_r, now)
        return True
