"""The CiA 402 master's receive path: TPDOs, heartbeats and EMCY of each drive, and the statusword's supervision.

Supervision (each a condition of the drive): no heartbeat for
``heartbeat_timeout`` (``heartbeat``), no complete TPDO set for
``tpdo_timeout_cycles`` SYNC periods (``timeout``), an NMT state other than
operational (``nmt``), a bring-up that failed (``bring_up``), a PDO of the
wrong length or an undefined statusword (``format``), the statusword's fault
bit (``device_fault``, readings invalid), a drive that leaves Operation Enabled
by itself (``disabled``) or does not take a transition within
``transition_timeout`` (``refused``), a mode display other than the mode set
(``mode``): ERROR; the warning bit (``warning``) and internal limit active
(``torque_limited``): WARN; EMCY messages are reported with their code
(``emcy``, WARN; code 0 clears it). Nothing on the receive path raises.

Units: torque in per mille of the motor's rated torque 0x6076 [mN m] at the
motor, times the gear ratio at the wheel; position in encoder increments of
the motor, unwrapped across the int32 wrap-around; ``directions`` (+1 / -1 per
wheel) turn a mirrored mounting into "positive drives the walker forward".
"""

from __future__ import annotations

import math
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from walkassist_ros.can.cia402_config import Cia402Config
from walkassist_ros.can.cia402_profile import (
    _NMT_NAMES,
    _PDO_TX1,
    _PDO_TX2,
    CST,
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    NMT_BOOTUP,
    NMT_OPERATIONAL,
    SW_FAULT,
    SW_INTERNAL_LIMIT,
    SW_WARNING,
    State,
    emcy_text,
    state_of,
)
from walkassist_ros.can.faults import FaultTracker, Level
from walkassist_ros.can.readings import WheelReading

__all__ = ['Axis', 'Cia402Receiver']

#: A receive handler: (axis, data, now [s]) -> the (device, reading) to hand on_update, or None.
Handler = Callable[['Axis', bytes, float], tuple[str, WheelReading] | None]


@dataclass
class Axis:
    """What the master knows of one drive: its node, its bring-up, its latest TPDOs, its state machine."""

    device: str
    node_id: int
    direction: int
    node: Any
    #: Brought up (PDOs mapped, NMT started by this master).
    configured: bool = False
    configured_at: float = 0.0
    mode: int = CST
    rated: float = math.nan
    need_config: threading.Event = field(default_factory=threading.Event)
    # latest TPDO contents
    statusword: int | None = None
    state: State | None = None
    torque_raw: int = 0
    mode_display: int | None = None
    position_raw: int | None = None
    counts: int = 0
    velocity_raw: int = 0
    tx1_sync: int = -1
    tx2_sync: int = -1
    #: Receive time [s] of the last complete TPDO set.
    last_tpdo: float | None = None
    last_hb: float | None = None
    nmt: int | None = None
    # the state machine
    cw: int = CW_DISABLE_VOLTAGE
    #: (expected state, since when [s], controlword) of the transition under way, or None.
    pending: tuple[State, float, int] | None = None
    #: The master asked for Operation Enabled in its last RPDO.
    enabled_asked: bool = False
    fault_since: float | None = None
    fault_resets: int = 0
    last_reset: float = -math.inf
    last_emcy: int | None = None


class Cia402Receiver(FaultTracker):
    """The receive path of :class:`~walkassist_ros.can.cia402.Cia402Master` (with the lock, on python-can's thread)."""

    config: Cia402Config
    _sync_count: int

    def _subscriber(self, handler: Handler, axis: Axis) -> Callable[[int, bytearray, float], None]:
        """A network subscriber that calls ``handler`` under the lock, never raises, then dispatches."""
        def receive(can_id: int, data: bytearray, timestamp: float) -> None:
            self._receive_guarded(self._counted, handler, axis, bytes(data), can_id=can_id)
        return receive

    def _counted(self, handler: Handler, axis: Axis, data: bytes, now: float) -> tuple[str, WheelReading] | None:
        self.stats['rx'] += 1
        return handler(axis, data, now)

    def _format(self, axis: Axis, frame: str, data: bytes, size: int, now: float) -> bool:
        """A PDO of the wrong length: an ERROR of the drive (dropped); True if the length is right."""
        if len(data) == size:
            self._evidence(now, lambda c: c.source == axis.device and c.kind == 'format' and c.frame == frame)
            return True
        self.stats['rx_dropped'] += 1
        self._occur(now, axis.device, 'format', Level.ERROR,
                    f'{axis.device} {frame} has {len(data)} bytes, expected {size}: dropped (wrong PDO map?)', frame)
        return False

    def _on_tpdo1(self, axis: Axis, data: bytes, now: float) -> tuple[str, WheelReading] | None:
        if not axis.configured or not self._format(axis, 'TPDO1', data, _PDO_TX1.size, now):
            return None
        sw, torque, display = _PDO_TX1.unpack(data)
        state = state_of(sw)
        if state is None:
            self.stats['rx_dropped'] += 1
            self._occur(now, axis.device, 'format', Level.ERROR,
                        f'{axis.device} statusword 0x{sw:04X} is no CiA 402 state: dropped', 'statusword')
            return None
        self._evidence(now, lambda c: c.source == axis.device and c.kind == 'format' and c.frame == 'statusword')
        axis.statusword, axis.torque_raw, axis.mode_display = sw, torque, display
        previous, axis.state = axis.state, state
        self._supervise(axis, previous, now)
        axis.tx1_sync = self._sync_count
        return self._complete(axis, now)

    def _on_tpdo2(self, axis: Axis, data: bytes, now: float) -> tuple[str, WheelReading] | None:
        if not axis.configured or not self._format(axis, 'TPDO2', data, _PDO_TX2.size, now):
            return None
        raw, vel = _PDO_TX2.unpack(data)
        if axis.position_raw is None:
            axis.counts = raw
        else:
            delta = (raw - axis.position_raw) & 0xFFFFFFFF  # int32 wrap-around: the shorter way round
            axis.counts += delta - (1 << 32) if delta >= 1 << 31 else delta
        axis.position_raw = raw
        axis.velocity_raw = vel
        axis.tx2_sync = self._sync_count
        return self._complete(axis, now)

    def _complete(self, axis: Axis, now: float) -> tuple[str, WheelReading] | None:
        """Both TPDOs of the same SYNC in: the drive delivered; its reading."""
        if axis.tx1_sync != axis.tx2_sync or axis.tx1_sync < 0 or axis.state is None:
            return None
        axis.last_tpdo = now
        self._evidence(now, lambda c: c.source == axis.device and c.kind == 'timeout')
        self._settle(now)
        return axis.device, self._reading(axis, now)

    def _reason(self, axis: Axis) -> str:
        for c in self._conditions.values():
            if c.source == axis.device and c.level >= Level.ERROR and c.invalidates:
                return c.message
        return ''

    def _reading(self, axis: Axis, now: float) -> WheelReading:
        u = self.config.units
        reason = self._reason(axis)
        if axis.last_tpdo is None:
            return WheelReading(math.nan, math.nan, 0, math.nan, False, reason or f'no {axis.device} TPDOs yet',
                                {}, axis.state.value if axis.state else None)
        d = axis.direction
        torque = d * u.torque(axis.torque_raw, axis.rated) if axis.state == State.OPERATION_ENABLED else 0.0
        status = {'statusword': int(axis.statusword or 0), 'mode': int(axis.mode_display or 0)}
        return WheelReading(d * u.position(axis.counts), d * u.velocity(axis.velocity_raw), d * axis.counts,
                            axis.last_tpdo, not reason, reason, status,
                            axis.state.value if axis.state else None, torque)

    def _supervise(self, axis: Axis, previous: State | None, now: float) -> None:
        """The statusword against what the master asked (see the module doc); fault resets are timed here."""
        dev = axis.device
        sw = axis.statusword or 0
        state = axis.state
        checks: list[tuple[str, Level, bool, str, bool]] = []
        fault = state in (State.FAULT, State.FAULT_REACTION_ACTIVE) or bool(sw & SW_FAULT)
        code = f' (last EMCY 0x{axis.last_emcy:04X})' if axis.last_emcy else ''
        given_up = axis.fault_resets >= self.config.fault_reset_attempts
        checks.append(('device_fault', Level.ERROR, fault,
                       f'{dev} reports {state.value if state else "a fault"} (statusword 0x{sw:04X}){code}'
                       + (f': {axis.fault_resets} fault resets did not clear it, gave up (reset_faults() to try '
                          'again)' if given_up and state == State.FAULT else ''), True))
        checks.append(('warning', Level.WARN, bool(sw & SW_WARNING),
                       f'{dev} sets the warning bit (statusword 0x{sw:04X}){code}', False))
        checks.append(('torque_limited', Level.WARN, state == State.OPERATION_ENABLED and bool(sw & SW_INTERNAL_LIMIT),
                       f'{dev} reports internal limit active: it applies less than the commanded torque', False))
        checks.append(('mode', Level.ERROR, axis.mode_display != axis.mode,
                       f'{dev} mode display {axis.mode_display}, the mode set is {axis.mode}', False))
        dropped = (previous == State.OPERATION_ENABLED and state != State.OPERATION_ENABLED and axis.enabled_asked
                   and axis.cw == CW_ENABLE_OPERATION and not fault)
        if dropped:
            self._occur(now, dev, 'disabled', Level.ERROR, f'{dev} left operation enabled by itself (now '
                        f'{state.value if state else "?"}, statusword 0x{sw:04X}): it applies no torque',
                        invalidates=False)
        elif state == State.OPERATION_ENABLED:
            self._evidence(now, lambda c: c.source == dev and c.kind == 'disabled')
        for kind, level, bad, text, invalidates in checks:
            if bad:
                self._occur(now, dev, kind, level, text, invalidates=invalidates)
            else:
                self._evidence(now, lambda c, k=kind: c.source == dev and c.kind == k)
        if fault:
            if axis.fault_since is None:
                axis.fault_since = now
        else:
            axis.fault_since = None
        if axis.pending is not None:
            want, since, cw = axis.pending
            if state == want:
                axis.pending = None
                self._evidence(now, lambda c: c.source == dev and c.kind == 'refused')
            elif now - since > self.config.transition_timeout:
                self._occur(now, dev, 'refused', Level.ERROR,
                            f'{dev} stays in {state.value if state else "?"} although controlword 0x{cw:04X} asked '
                            f'for {want.value} for {now - since:.3g} s '
                            f'(timeout {self.config.transition_timeout:.3g} s)',
                            invalidates=False)
        if state == State.OPERATION_ENABLED:
            axis.fault_resets = 0
        self._settle(now)

    def _on_heartbeat(self, axis: Axis, data: bytes, now: float) -> None:
        if len(data) < 1:
            self._occur(now, axis.device, 'format', Level.ERROR, f'{axis.device} heartbeat without data', 'heartbeat')
            return None
        state = data[0] & 0x7F
        axis.last_hb = now
        axis.nmt = state
        self._evidence(now, lambda c: c.source == axis.device and c.kind == 'heartbeat')
        if state == NMT_BOOTUP and axis.configured:
            axis.configured = False
            axis.state = None
            self._occur(now, axis.device, 'bring_up', Level.ERROR, f'{axis.device} (node {axis.node_id}) '
                        'rebooted (boot-up message): bringing it up again', invalidates=False)
            axis.need_config.set()
        elif axis.configured and state != NMT_OPERATIONAL:
            self._occur(now, axis.device, 'nmt', Level.ERROR, f'{axis.device} NMT state '
                        f'{_NMT_NAMES.get(state, hex(state))}: its PDOs do not run', invalidates=False)
        elif state == NMT_OPERATIONAL:
            self._evidence(now, lambda c: c.source == axis.device and c.kind == 'nmt')
        self._settle(now)
        return None

    def _on_emcy(self, axis: Axis, data: bytes, now: float) -> None:
        if len(data) < 3:
            self._occur(now, axis.device, 'format', Level.WARN, f'{axis.device} EMCY of {len(data)} bytes', 'emcy')
            return None
        code, register = struct.unpack_from('<HB', data)
        self.stats['emcy'] += 1
        if code == 0:
            axis.last_emcy = None
            self._evidence(now, lambda c: c.source == axis.device and c.kind == 'emcy')
        else:
            axis.last_emcy = code
            self._occur(now, axis.device, 'emcy', Level.WARN,
                        f'{axis.device} EMCY 0x{code:04X} ({emcy_text(code)}), error register 0x{register:02X}')
        self._settle(now)
        return None
