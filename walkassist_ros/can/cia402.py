"""Off-the-shelf wheel drives: a CANopen master for two CiA 402 drives in cyclic synchronous torque mode.

:class:`Cia402Master` is the CiA 402 drive backend beside the DBC one
(:class:`~walkassist_ros.can.driver.WalkerBus`): it takes a ``can.BusABC``
from outside, receives through a ``can.Notifier``, speaks CANopen through the
PyPI ``canopen`` library (SDO client, NMT, the object dictionary from an EDS
file) and keeps the fault model of the DBC driver
(:class:`~walkassist_ros.can.faults.FaultTracker`). docs/can.md, "CiA 402",
has the objects, the PDO map, the timing and the bring-up. The parts: the
parameters (:mod:`~walkassist_ros.can.cia402_config`), the bring-up by SDO
(:mod:`~walkassist_ros.can.cia402_sdo`, one worker thread per drive), the
receive path and its supervision (:mod:`~walkassist_ros.can.cia402_receive`);
here the NMT/PDO master: SYNC, its heartbeat, the watchdogs and the RPDOs.

The CiA 402 state machine runs without blocking, both axes in one step: every
RPDO that goes out carries the controlword that moves the drive one transition
toward where it should be (Operation Enabled for a torque, Quick Stop Active
for a hold or the safe state), judged from the latest statusword; each
transition takes effect at the next SYNC. A Fault is reset by a rising edge
of controlword bit 7 at most ``fault_reset_attempts`` times (the first after
``fault_reset_delay``), then the master gives up and says so.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import canopen

from walkassist_ros.can.cia402_config import Cia402Config, with_units
from walkassist_ros.can.cia402_profile import (
    _PDO_RX,
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    NMT_OPERATIONAL,
    State,
    controlword_toward,
    load_eds,
)
from walkassist_ros.can.cia402_receive import Axis, Cia402Receiver
from walkassist_ros.can.cia402_sdo import bring_up
from walkassist_ros.can.errors import BringUpError
from walkassist_ros.can.faults import BUS, Fault, Level
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT, DRIVES
from walkassist_ros.can.readings import WheelFeedback, WheelReading
from walkassist_ros.can.worker import BusWorker

#: The master, and its parameters (defined in cia402_config).
__all__ = ['Cia402Config', 'Cia402Master', 'with_units']

log = logging.getLogger(__name__)


class Cia402Master(Cia402Receiver, BusWorker):
    """The CANopen master of the two wheel drives; thread-safe; see the module doc.

    ``on_update(device, reading)`` gets a :class:`~walkassist_ros.can.driver.WheelReading`
    for every complete TPDO set of a drive (after each SYNC), ``on_fault(fault)`` every
    report; both run on the receive (or cycle) thread without the lock: keep them short.
    ``clock`` [s] stamps readings and times SYNC, heartbeats, timeouts and back-offs.
    """

    def __init__(self, bus: can.BusABC, config: Cia402Config | None = None, *,
                 on_fault: Callable[[Fault], None] | None = None,
                 on_update: Callable[[str, WheelReading], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, start: bool = True) -> None:
        """Load the EDS (EdsError), set up the network on ``bus`` (the caller's); start unless ``start`` is false."""
        self.bus = bus
        self.config = config or Cia402Config()
        self.on_fault = on_fault
        self.on_update = on_update
        self.clock = clock
        self.faults: queue.Queue[Fault] = queue.Queue(self.config.queue_size)
        self.stats: dict[str, int] = {'rx': 0, 'rx_dropped': 0, 'tx': 0, 'tx_failed': 0, 'syncs': 0,
                                      'faults_dropped': 0, 'emcy': 0, 'bring_ups': 0}
        self._init_tracker()
        #: The last torque command that went out: (tau_r, tau_l, hold, time) [N m, s], after sanitising; None before.
        self.last_command: tuple[float, float, bool, float] | None = None
        self.network = canopen.Network(bus)
        self._axes: dict[str, Axis] = {}
        for dev, nid, direction in zip(DRIVES, self.config.node_ids, self.config.directions):
            od = load_eds(self.config.eds, nid)
            node = canopen.RemoteNode(nid, od)
            node.sdo.RESPONSE_TIMEOUT = self.config.sdo_timeout
            self.network.add_node(node)
            axis = Axis(dev, nid, direction, node)
            self._axes[dev] = axis
            self.network.subscribe(0x180 + nid, self._subscriber(self._on_tpdo1, axis))
            self.network.subscribe(0x280 + nid, self._subscriber(self._on_tpdo2, axis))
            self.network.subscribe(0x700 + nid, self._subscriber(self._on_heartbeat, axis))
            self.network.subscribe(0x080 + nid, self._subscriber(self._on_emcy, axis))
        self._sync_count = 0
        self._started_at = clock()
        self._init_worker()
        self._threads: list[threading.Thread] = []
        if start:
            self.start()

    # ----------------------------------------------------------------- life cycle

    def start(self) -> None:
        """Receive, start the SYNC/heartbeat thread and the bring-up of both drives (one worker each)."""
        if self._notifier is not None:
            return
        self._stop.clear()
        self._started_at = self.clock()
        with self._lock:
            for axis in self._axes.values():
                self._occur(self._started_at, axis.device, 'bring_up', Level.ERROR,
                            f'{axis.device} (node {axis.node_id}) not brought up yet', invalidates=False)
        self._flush()
        self._listen(self.network.listeners, self.network)
        cycle = threading.Thread(target=self._cycle_loop, name='CiA 402 SYNC', daemon=True)
        self._threads = [cycle]
        for axis in self._axes.values():
            axis.need_config.set()
            self._threads.append(threading.Thread(target=self._worker, args=(axis,), daemon=True,
                                                  name=f'CiA 402 bring-up {axis.device}'))
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        """Stop the threads and receiving (the bus is not shut down; the drives' deadline then quick-stops them)."""
        self._stop.set()
        for axis in self._axes.values():
            axis.need_config.set()
        for t in self._threads:
            t.join(2.0)
        self._threads = []
        self._stop_worker()

    # ----------------------------------------------------------------- state for callers

    def axis_state(self, device: str) -> State | None:
        """The drive's CiA 402 state from its latest statusword (None before one)."""
        with self._lock:
            return self._axes[device].state

    def configured(self, device: str | None = None) -> bool:
        """The drive (or both) brought up: PDOs mapped and checked, NMT started."""
        with self._lock:
            axes = [self._axes[device]] if device else list(self._axes.values())
            return all(a.configured for a in axes)

    def operation_enabled(self) -> bool:
        """Both drives report Operation Enabled."""
        with self._lock:
            return all(a.state == State.OPERATION_ENABLED for a in self._axes.values())

    def axis_info(self, device: str) -> dict[str, Any]:
        """What was read at bring-up: mode, rated torque [mN m], node id."""
        with self._lock:
            a = self._axes[device]
            return {'node_id': a.node_id, 'mode': a.mode, 'rated_torque_mNm': a.rated, 'configured': a.configured}

    @property
    def sync_count(self) -> int:
        """SYNC frames sent."""
        return self._sync_count

    def reset_faults(self) -> None:
        """Allow ``fault_reset_attempts`` new fault resets (after the master gave up on a drive)."""
        with self._lock:
            for a in self._axes.values():
                a.fault_resets = 0

    def reconfigure(self, device: str) -> None:
        """Bring ``device`` up again (e.g. after it rebooted)."""
        with self._lock:
            a = self._axes[device]
            a.configured = False
            self._occur(self.clock(), device, 'bring_up', Level.ERROR, f'{device} (node {a.node_id}): bring-up '
                        'requested again', invalidates=False)
        self._flush()
        a.need_config.set()

    # ----------------------------------------------------------------- bring-up (worker threads, SDO)

    def _worker(self, axis: Axis) -> None:
        while not self._stop.is_set():
            axis.need_config.wait()
            if self._stop.is_set():
                return
            axis.need_config.clear()
            try:
                self._bring_up(axis)
            except Exception as exc:  # noqa: BLE001 - every failure is a condition; retried
                text = str(exc) if isinstance(exc, BringUpError) else f'{type(exc).__name__}: {exc}'
                with self._lock:
                    axis.configured = False
                    self._occur(self.clock(), axis.device, 'bring_up', Level.ERROR,
                                f'{axis.device} (node {axis.node_id}) bring-up failed: {text}; retrying every '
                                f'{self.config.retry_period:.3g} s', invalidates=False)
                self._flush()
                if self._stop.wait(self.config.retry_period):
                    return
                axis.need_config.set()

    def _bring_up(self, axis: Axis) -> None:
        """Configure one drive by SDO and start it (:func:`~walkassist_ros.can.cia402_sdo.bring_up`)."""
        with self._lock:
            axis.configured = False
            axis.pending = None
        self.stats['bring_ups'] += 1
        mode, rated = bring_up(axis.node, axis.node_id, self.config)
        now = self.clock()
        with self._lock:
            axis.mode = mode
            axis.rated = float(rated)
            axis.configured = True
            axis.configured_at = now
            axis.position_raw = None
            axis.last_tpdo = None
            axis.pending = None
            axis.fault_resets = 0
            self._evidence(now, lambda c: c.source == axis.device and c.kind == 'bring_up')
            for c in self._conditions.values():
                if c.source == axis.device and c.kind == 'bring_up':
                    c.immediate = True
            self._settle(now)
        self._flush()
        log.info('CiA 402 %s (node %d) up: mode %d, rated torque %g mN m', axis.device, axis.node_id, mode, rated)

    # ----------------------------------------------------------------- cycle thread: SYNC, heartbeat, timeouts

    def _cycle_loop(self) -> None:
        cfg = self.config
        period = cfg.sync_period
        n: int | None = None  # the next SYNC is due at n periods on the clock (multiples: the mock's grid)
        due = math.inf
        hb_due = -math.inf
        while not self._stop.is_set():
            try:
                now = self.clock()
                if n is None:
                    n = math.ceil(now / period - 1e-6)
                due = n * period
                if now >= due - 1e-6:
                    with self._lock:
                        self._sync_count += 1
                    self._send(0x080, b'', 'SYNC')
                    self.stats['syncs'] += 1
                    # the next multiple; after a stall (clock jump, overload) re-grid rather than send a burst
                    n = n + 1 if now - due < period else math.floor(now / period + 1e-6) + 1
                    due = n * period
                if now >= hb_due:
                    self._send(0x700 + cfg.master_id, bytes([NMT_OPERATIONAL]), 'heartbeat')
                    hb_due = now + cfg.master_heartbeat_period
                self.check(now)
            except Exception:
                log.exception('CiA 402 cycle failed')
            if cfg.poll_period is not None:
                wait = cfg.poll_period
            else:
                wait = max(0.0, min(due - self.clock(), hb_due - self.clock(), 0.01))
            self._stop.wait(wait)

    def _send(self, cob_id: int, data: bytes, what: str) -> bool:
        msg = can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=self.config.send_timeout)
        except Exception as exc:  # noqa: BLE001 - can.CanOperationError (ENOBUFS), CanTimeoutError, OSError, ...
            with self._lock:
                self._send_failed(self.clock(), f'send of {what} failed: {type(exc).__name__}: {exc}')
            self._flush()
            return False
        self.stats['tx'] += 1
        return True

    def check(self, now: float | None = None) -> None:
        """Heartbeat consumer and TPDO watchdog of both drives; clear recovered conditions."""
        cfg = self.config
        with self._lock:
            t = self.clock() if now is None else now
            for a in self._axes.values():
                if not a.configured:
                    continue
                last = a.last_hb if a.last_hb is not None and a.last_hb >= a.configured_at else a.configured_at
                if t - last > cfg.heartbeat_timeout:
                    self._occur(t, a.device, 'heartbeat', Level.ERROR,
                                f'{a.device} (node {a.node_id}) heartbeat lost: none for {t - last:.3f} s '
                                f'(consumer timeout {cfg.heartbeat_timeout:.3g} s)')
                last = a.last_tpdo if a.last_tpdo is not None else a.configured_at
                if t - last > cfg.tpdo_timeout:
                    self._occur(t, a.device, 'timeout', Level.ERROR,
                                f'{a.device} silent: no TPDO pair for {t - last:.3f} s '
                                f'(timeout {cfg.tpdo_timeout:.3g} s)')
                if a.pending is not None and t - a.pending[1] > cfg.transition_timeout:
                    want, since, cw = a.pending
                    self._occur(t, a.device, 'refused', Level.ERROR,
                                f'{a.device} stays in {a.state.value if a.state else "?"} although controlword '
                                f'0x{cw:04X} asked for {want.value} for {t - since:.3g} s', invalidates=False)
            self._settle(t)
        self._flush()

    # ----------------------------------------------------------------- readings

    def wheel(self, device: str) -> WheelReading:
        """One wheel's latest reading."""
        if device not in DRIVES:
            msg = f'not a drive: {device!r} (expected one of {DRIVES})'
            raise KeyError(msg)
        with self._lock:
            return self._reading(self._axes[device], self.clock())

    def wheels(self) -> WheelFeedback:
        """Both wheels' latest readings."""
        with self._lock:
            now = self.clock()
            return WheelFeedback(self._reading(self._axes[DRIVE_RIGHT], now),
                                 self._reading(self._axes[DRIVE_LEFT], now))

    # ----------------------------------------------------------------- send path

    def send_torque(self, tau_r: float, tau_l: float, hold: bool = False) -> bool:
        """Both drives' RPDOs: torques [N m] at the wheels, or the hold (quick stop, holding brake); True if sent.

        Never raises for bus trouble. A non-finite torque gives the hold for both (an ERROR
        report); a torque beyond the int16 per-mille range is limited (WARN). Each RPDO's
        controlword moves its drive one transition toward Operation Enabled (torque) or
        Quick Stop Active (hold); while a drive is not enabled its target torque is 0.
        Torques are rounded toward zero to whole per mille (never more than asked). A
        drive not brought up gets no RPDO (False).
        """
        sent = True
        with self._lock:
            now = self.clock()
            try:
                taus = (float(tau_r), float(tau_l))
            except (TypeError, ValueError):
                taus = (math.nan, math.nan)
            bad = not all(math.isfinite(t) for t in taus)
            hold = bool(hold) or bad
            clamped = False
            frames: list[tuple[Axis, bytes, float]] = []
            for axis, tau in zip((self._axes[DRIVE_RIGHT], self._axes[DRIVE_LEFT]), taus):
                if not axis.configured:
                    sent = False
                    continue
                data, applied, limited = self._rpdo(axis, tau, hold, now)
                clamped = clamped or limited
                frames.append((axis, data, applied))
            self._command_checks(
                now, bad, f'non-finite torque command ({tau_r!r}, {tau_l!r}): quick stop and holding brake',
                clamped, f'torque command ({tau_r!r}, {tau_l!r}) beyond the int16 per-mille range: limited')
            retry = now < self._retry_at
            self._settle(now)
        self._flush()
        if retry:
            return False
        applied_taus = {DRIVE_RIGHT: 0.0, DRIVE_LEFT: 0.0}
        for axis, data, applied in frames:
            if not self._send(0x200 + axis.node_id, data, f'RPDO1 of {axis.device}'):
                return False
            applied_taus[axis.device] = applied
        with self._lock:
            self._evidence(self.clock(), lambda c: c.source == BUS and c.kind == 'send_failed')
            if sent:
                self.last_command = (applied_taus[DRIVE_RIGHT], applied_taus[DRIVE_LEFT], hold, now)
        return sent

    def _rpdo(self, axis: Axis, tau: float, hold: bool, now: float) -> tuple[bytes, float, bool]:
        """One drive's RPDO1 this cycle: (data, the wheel torque [N m] it asks, limited to the int16 range)."""
        units = self.config.units
        cw, want = self._next_controlword(axis, hold, now)
        permille = 0
        applied = 0.0
        clamped = False
        if not hold and axis.state == State.OPERATION_ENABLED and cw == CW_ENABLE_OPERATION:
            p = units.permille(axis.direction * tau, axis.rated)
            if abs(p) > 32767:
                clamped = True
                p = math.copysign(32767, p)
            permille = int(p)  # toward zero
            applied = axis.direction * units.torque(permille, axis.rated)
        if want is not None and (axis.pending is None or axis.pending[0] != want):
            axis.pending = (want, now, cw)
        elif want is None and not (cw == CW_FAULT_RESET):
            axis.pending = None
        axis.cw = cw
        axis.enabled_asked = cw == CW_ENABLE_OPERATION
        return _PDO_RX.pack(cw, permille), applied, clamped

    def _next_controlword(self, axis: Axis, hold: bool, now: float) -> tuple[int, State | None]:
        """The controlword for this cycle and the state it should lead to (fault reset edges included)."""
        cfg = self.config
        if axis.state == State.FAULT:
            due = axis.fault_since is not None and now - axis.fault_since >= cfg.fault_reset_delay and \
                now - axis.last_reset >= cfg.fault_reset_delay
            if due and axis.fault_resets < cfg.fault_reset_attempts and axis.cw != CW_FAULT_RESET:
                axis.fault_resets += 1
                axis.last_reset = now
                log.warning('CiA 402 %s: fault reset %d of %d', axis.device, axis.fault_resets,
                            cfg.fault_reset_attempts)
                return CW_FAULT_RESET, None
            return CW_DISABLE_VOLTAGE, None
        return controlword_toward(axis.state, not hold, cfg.quick_stop_option)
