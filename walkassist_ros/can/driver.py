"""The walker's DBC bus driver: torque commands out; wheel feedback, handle force and slope in; faults reported.

:class:`WalkerBus` takes a ``can.BusABC`` from outside (socketcan, virtual,
remote: see :mod:`walkassist_ros.can.bus`) and receives through a
``can.Notifier``. It keeps the latest checked value of every device with its
receive time, watches each device's frames for silence, reads bus faults from
error frames (:mod:`walkassist_ros.can.error_frames`), and turns every problem
into a condition of :mod:`walkassist_ros.can.faults` (begin, repeat, clear
after a back-off; the ``on_fault`` callback and the :attr:`WalkerBus.faults` queue).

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
A feedback position its velocity cannot explain is refused (``implausible``,
ERROR; :mod:`walkassist_ros.can.wheel_position`).

Commands: a hold request goes out as zero torque with ``Hold=1``, and every
torque goes out on the DBC's raw grid rounded toward zero, so that no frame
carries more torque than was asked.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections.abc import Callable
from typing import Any

import can

from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.error_frames import classify_error_frame, error_frame, is_canopen_id
from walkassist_ros.can.errors import CanLayerOperationError, FrameError
from walkassist_ros.can.faults import BUS, Fault, FaultTracker, Level
from walkassist_ros.can.protocol import (
    DEVICES,
    DRIVE_LEFT,
    DRIVE_RIGHT,
    DRIVES,
    FORCE,
    SLOPE,
    CounterCheck,
    Protocol,
    RollingCounter,
)
from walkassist_ros.can.readings import ForceReading, Reading, SlopeReading, WheelFeedback, WheelReading
from walkassist_ros.can.streams import Stream, Wheel
from walkassist_ros.can.wheel_position import PositionCheck
from walkassist_ros.can.worker import BusWorker, CallbackListener

#: The driver's API: WalkerBus, and the types of its arguments, readings and reports (defined in
#: driver_config, readings, faults, error_frames).
__all__ = [
    'BUS', 'DriverConfig', 'Fault', 'ForceReading', 'Level', 'Reading', 'SlopeReading', 'WalkerBus',
    'WheelFeedback', 'WheelReading', 'classify_error_frame', 'error_frame',
]

log = logging.getLogger(__name__)

#: Drive status conditions: ERROR (WARN for torque_limited) without making the readings invalid.
STATUS_KINDS = ('disabled', 'watchdog_tripped', 'brake_engaged', 'torque_limited', 'state')


class WalkerBus(FaultTracker, BusWorker):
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
        self._started_at = clock()
        self._streams: dict[tuple[int, bool], Stream] = {}
        self._by_device: dict[str, list[Stream]] = {d: [] for d in self.config.devices}
        self._wheels = {d: Wheel() for d in DRIVES}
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
                st = Stream(spec, dev, role, timeout)
                self._streams[(spec.frame_id, spec.is_extended)] = st
                self._by_device[dev].append(st)
        # Frames of the database that this instance does not watch are ignored silently.
        for spec in self.protocol.frames:
            if (spec.frame_id, spec.is_extended) not in self._streams:
                self._rx_ignored.add((spec.frame_id, spec.is_extended))
        self._commands = {d: self.protocol.frame(lay.drive(d).command) for d in DRIVES}
        self.stats: dict[str, int] = {'rx': 0, 'rx_valid': 0, 'rx_dropped': 0, 'error_frames': 0,
                                      'tx': 0, 'tx_failed': 0, 'faults_dropped': 0}
        self._position = PositionCheck(lay, self.config, self._rad_per_count)
        self._init_worker()
        if start:
            self.start()

    # ----------------------------------------------------------------- life cycle

    def start(self) -> None:
        """Start the Notifier (and the monitor thread if ``monitor_period`` is set)."""
        if self._notifier is not None:
            return
        self._stop.clear()
        self._started_at = self.clock()
        self._listen([CallbackListener(self._receive, self._receive_error)])
        if self.config.monitor_period is not None:
            self._start_ticking(self.check, self.config.monitor_period, 'WalkerBus monitor')

    def stop(self) -> None:
        """Stop receiving and monitoring (the bus itself is not shut down)."""
        self._stop_worker()

    # ----------------------------------------------------------------- receive path

    def _receive(self, msg: can.Message) -> None:
        """Listener entry: never raises."""
        self._receive_guarded(self._handle, msg)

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
            why, rebased = self._position.check(self._wheels[dev], st, dec, now)
            if rebased is not None:
                self._occur(now, dev, 'implausible', Level.ERROR, rebased, name)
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
            self._position.accept(self._wheels[dev], st, dec)
            self._supervise(dev, dec, now)
        self._settle(now)
        if st.role == 'feedback':
            return dev, self._wheel_reading(dev, now)
        if st.role == 'data':
            return dev, (self._force_reading(now) if dev == FORCE else self._slope_reading(now))
        return None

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

    def _invalid_reason(self, device: str, stream: Stream | None, now: float) -> str:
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

    def _primary(self, device: str) -> Stream | None:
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
            self._command_checks(
                now, bad, f'non-finite torque command ({tau_r!r}, {tau_l!r}): sent zero torque and the holding brake',
                clamped, f'torque command ({tau_r!r}, {tau_l!r}) outside the DBC range: limited')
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
                errno = getattr(exc, 'error_code', None) or getattr(exc, 'errno', None)
                self._send_failed(now, f'send of {spec.name} failed: {type(exc).__name__}: {exc}' + (
                    f' (errno {errno})' if errno else ''))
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
