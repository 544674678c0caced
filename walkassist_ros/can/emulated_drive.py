"""One emulated CiA 402 wheel drive: its object dictionary, NMT, state machine, synchronous PDOs and watch.

The drive is a ``canopen`` :class:`~canopen.LocalNode` with the object
dictionary of an EDS file (default: the package's ``config/cia402_drive.eds``)
whose SDO server the master configures. What a LocalNode does not do, this
module adds, as a drive does it:

- NMT (start, stop, pre-operational, reset node / communication: a reboot that
  restores the EDS defaults and sends the boot-up message); the PDO maps are
  (re)loaded from the object dictionary on NMT start;
- synchronous PDOs: on every SYNC an operational drive applies the RPDO it
  received since the previous SYNC (controlword, target torque), steps its
  CiA 402 state machine (:mod:`walkassist_ros.can.cia402_states`), samples the
  wheel and sends its TPDOs as mapped;
- fault reaction, fault reset by a rising edge of bit 7, quick stop by 0x605A,
  modes 10 and 4 (profile torque with the torque slope 0x6087), the holding
  brake closed in every state but Operation Enabled;
- the heartbeat producer (0x1017) and the consumer of the master's heartbeat
  (0x1016), and the RPDO deadline (RPDO1 event timer): on either loss the drive
  reacts by 0x6007 (3: quick stop, then the brake) and sends an EMCY
  (0x8130 heartbeat, 0x8250 RPDO timeout);
- EMCY on faults (0x603F, 0x1001).

Units and directions are those of :class:`~walkassist_ros.can.cia402_profile.Units`:
the wheel (angle rad, speed rad/s) becomes motor increments and velocity units, the
commanded per mille of the rated torque becomes wheel torque [N m].
:class:`DriveFaults` injects the faults the tests need (silence, short PDOs,
undefined statuswords, warning bit, refused transitions, drive faults,
settings refused or not kept). The bus side (SYNC, RPDOs, the tick thread) is
:class:`~walkassist_ros.can.cia402_emulator.Cia402Emulator`.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import canopen
from canopen.sdo import SdoAbortedError

from walkassist_ros.can.cia402_profile import (
    CONSUMER_HEARTBEAT,
    CONTROLWORD,
    CST,
    ERROR_CODE,
    ERROR_REGISTER,
    MODES,
    MODES_DISPLAY,
    POSITION_ACTUAL,
    PRODUCER_HEARTBEAT,
    PROFILE_TORQUE,
    QUICK_STOP_OPTION,
    RATED_TORQUE,
    RPDO1_COMM,
    RPDO1_MAP,
    STATUSWORD,
    SUPPORTED_MODES,
    TARGET_TORQUE,
    TORQUE_ACTUAL,
    TORQUE_SLOPE,
    TPDO1_COMM,
    TPDO1_MAP,
    TPDO2_COMM,
    TPDO2_MAP,
    VELOCITY_ACTUAL,
    State,
    Units,
    load_eds,
)
from walkassist_ros.can.cia402_states import REMOTE, STATUS, automatic, commanded

__all__ = ['EMCY_HEARTBEAT', 'EMCY_RPDO_TIMEOUT', 'Cia402Command', 'DriveFaults', 'EmulatedDrive']

log = logging.getLogger(__name__)

#: EMCY codes of the master watch (CiA 301): heartbeat (life guard) error, RPDO timeout.
EMCY_HEARTBEAT = 0x8130
EMCY_RPDO_TIMEOUT = 0x8250
ABORT_CONNECTION = 0x6007

#: Objects whose SDO read gives the drive's live value.
_LIVE = frozenset({STATUSWORD, TORQUE_ACTUAL, MODES_DISPLAY, POSITION_ACTUAL, VELOCITY_ACTUAL, CONTROLWORD,
                   ERROR_CODE, ERROR_REGISTER})


@dataclass(frozen=True, slots=True)
class Cia402Command:
    """An RPDO a drive received: torque [N m] it asks at the wheel, hold (not enable operation), times."""

    device: str
    torque: float
    hold: bool
    time: float
    #: SYNCs the drive had received before this RPDO.
    sync: int
    frame_time: float = 0.0


@dataclass
class DriveFaults:
    """Faults of one emulated drive (for tests)."""

    #: Nothing at all: no TPDO, heartbeat, EMCY or SDO answer (a drive that died or is not there).
    silent: bool = False
    no_heartbeat: bool = False
    no_tpdo: bool = False
    #: TPDO1 one byte short.
    short_tpdo: bool = False
    #: A statusword CiA 402 does not define (0xFFFF).
    bad_statusword: bool = False
    warning: bool = False
    internal_limit: bool = False
    #: States the drive will not enter.
    refuse: set[State] = field(default_factory=set)
    #: Objects whose SDO write the drive aborts / takes but does not keep (reads back the old value).
    refuse_write: set[int] = field(default_factory=set)
    ignore_write: set[int] = field(default_factory=set)
    #: A fault that a fault reset does not clear.
    persistent_fault: bool = False
    #: Mode display stuck at this value.
    mode_display: int | None = None


class EmulatedDrive:
    """One CiA 402 drive (see the module doc); driven by :class:`Cia402Emulator`."""

    def __init__(self, device: str, node_id: int, network: Any, eds: Path, *, units: Units, direction: int,
                 rated_torque: int, supported_modes: int, device_type: int, position_offset: int,
                 master_id: int, faults: DriveFaults) -> None:
        """Create the LocalNode on ``network`` (its SDO server answers at once)."""
        self.device = device
        self.node_id = node_id
        self.network = network
        self.units = units
        self.direction = direction
        self.master_id = master_id
        self.faults = faults
        self.position_offset = position_offset
        self._defaults = {RATED_TORQUE: rated_torque, SUPPORTED_MODES: supported_modes, 0x1000: device_type}
        self.node = canopen.LocalNode(node_id, load_eds(eds, node_id))
        network[node_id] = self.node
        network.unsubscribe(0, self.node.nmt.on_command)
        network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self.node._write_callbacks.remove(self.node.nmt.on_write)  # noqa: SLF001 - its heartbeat runs on wall time
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.lock = threading.RLock()
        self.nmt = 0x00
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.cw = 0
        self.torque_raw = 0
        self.target_raw = 0
        self.error_code = 0
        self.rpdo: tuple[int, int] | None = None
        self.rpdo_at: float | None = None
        self.rpdo_seen = False
        self.master_hb_at: float | None = None
        self.hb_due = -math.inf
        self.aborted = ''
        self.syncs = 0
        self.last_now = 0.0
        self.wheel = (0.0, 0.0)
        self._tpdo_maps: list[tuple[int, list[tuple[int, int]]]] = []
        self._rpdo_map: list[tuple[int, int]] = []
        self.stats = {'syncs': 0, 'rpdo': 0, 'rx_rejected': 0, 'tpdo': 0, 'emcy': 0, 'sdo': 0}
        self.boot(send=False)

    # -- NMT, reboot ----------------------------------------------------------------------------
    def boot(self, send: bool = True, communication_only: bool = False) -> None:
        """Power-on / reset: EDS defaults back (all, or 0x1000-0x1FFF), boot-up message, pre-operational."""
        with self.lock:
            if communication_only:
                for idx in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
                    del self.node.data_store[idx]
            else:
                self.node.data_store.clear()
                self.state = State.NOT_READY_TO_SWITCH_ON
                self.cw = 0
                self.torque_raw = self.target_raw = 0
                self.error_code = 0
            self.rpdo = None
            self.rpdo_at = None
            self.rpdo_seen = False
            self.master_hb_at = None
            self.aborted = ''
            self.nmt = 0x7F
        if send and not self.faults.silent:
            self._send(0x700 + self.node_id, b'\x00')

    def on_nmt(self, cmd: int, target: int) -> None:
        """An NMT command for ``target`` (0: all)."""
        if target not in (0, self.node_id) or self.faults.silent:
            return
        if cmd == 0x01:
            with self.lock:
                self._load_pdos()
                self.nmt = 0x05
        elif cmd == 0x02:
            self.nmt = 0x04
        elif cmd == 0x80:
            self.nmt = 0x7F
        elif cmd == 0x81:
            self.boot()
        elif cmd == 0x82:
            self.boot(communication_only=True)

    def _raw(self, index: int, sub: int = 0) -> Any:
        """A setting as stored (an SDO write), else the emulator's or the EDS's default (no read callbacks)."""
        obj = self.node.object_dictionary[index]
        var = obj if sub == 0 and not hasattr(obj, 'subindices') else obj[sub]
        data = self.node.data_store.get(index, {}).get(sub)
        if data is not None:
            return var.decode_raw(data)
        if index in self._defaults:
            return self._defaults[index]
        return var.value if var.value is not None else var.default

    def _load_pdos(self) -> None:
        """The PDO maps as the object dictionary has them now (on NMT start)."""
        def entries(map_index: int) -> list[tuple[int, int]]:
            n = self._raw(map_index, 0)
            out = []
            for i in range(1, n + 1):
                v = self._raw(map_index, i)
                out.append((v >> 16, v & 0xFF))
            return out
        self._tpdo_maps = []
        for comm, mapping in ((TPDO1_COMM, TPDO1_MAP), (TPDO2_COMM, TPDO2_MAP)):
            cob = self._raw(comm, 1)
            if cob & 0x80000000 or self._raw(comm, 2) != 1:
                continue  # disabled, or not synchronous (this drive sends synchronous TPDOs only)
            self._tpdo_maps.append((cob & 0x7FF, entries(mapping)))
        cob = self._raw(RPDO1_COMM, 1)
        self._rpdo_map = [] if cob & 0x80000000 else entries(RPDO1_MAP)

    # -- object dictionary ----------------------------------------------------------------------
    def statusword(self) -> int:
        """The statusword of the current state (and the injected bits)."""
        if self.faults.bad_statusword:
            return 0xFFFF
        sw = STATUS[self.state] | REMOTE
        if self.faults.warning:
            sw |= 1 << 7
        if self.faults.internal_limit and self.state == State.OPERATION_ENABLED:
            sw |= 1 << 11
        return sw

    def mode(self) -> int:
        """Modes of operation (0x6060) as set."""
        return int(self._raw(MODES))

    def mode_display(self) -> int:
        """Modes of operation display (0x6061)."""
        if self.faults.mode_display is not None:
            return self.faults.mode_display
        return self.mode()

    def _live(self) -> dict[int, int]:
        angle, speed = self.wheel
        counts = self.direction * self.units.counts(angle) + self.position_offset
        counts = (counts + (1 << 31)) % (1 << 32) - (1 << 31)
        vel = max(-(1 << 31), min((1 << 31) - 1, self.direction * self.units.velocity_raw(speed)))
        return {STATUSWORD: self.statusword(), TORQUE_ACTUAL: self.torque_raw, MODES_DISPLAY: self.mode_display(),
                POSITION_ACTUAL: counts, VELOCITY_ACTUAL: vel, CONTROLWORD: self.cw, TARGET_TORQUE: self.target_raw,
                ERROR_CODE: self.error_code, ERROR_REGISTER: 0x01 if self.error_code else 0}

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        if index in self._defaults and index not in self.node.data_store:
            return self._defaults[index]
        if index not in _LIVE:
            return None
        with self.lock:
            return self._live().get(index)

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index in self.faults.refuse_write:
            raise SdoAbortedError(0x08000020)  # data cannot be transferred or stored
        value = od.decode_raw(data)
        if index == MODES and value not in self._supported():
            raise SdoAbortedError(0x06090030)  # value range exceeded
        if index == QUICK_STOP_OPTION and not 0 <= value <= 8:
            raise SdoAbortedError(0x06090030)
        if index in self.faults.ignore_write:
            self._ignored = True  # answered, then the old value restored (_on_sdo)
            return
        if index == CONTROLWORD:
            with self.lock:
                self.apply_controlword(int(value))

    def _supported(self) -> set[int]:
        bits = self._defaults[SUPPORTED_MODES] if SUPPORTED_MODES not in self.node.data_store else \
            self._raw(SUPPORTED_MODES)
        return {m for m, b in ((CST, 1 << 9), (PROFILE_TORQUE, 1 << 3)) if bits & b} | {0}

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.faults.silent:
            return
        self.stats['sdo'] += 1
        store = {k: dict(v) for k, v in self.node.data_store.items()}
        self.node.sdo.on_request(can_id, data, timestamp)
        if self._ignored:
            self._ignored = False
            self.node.data_store = store

    _ignored = False

    # -- the CiA 402 state machine --------------------------------------------------------------
    def _enter(self, state: State) -> None:
        if state in self.faults.refuse:
            return
        self.state = state

    def apply_controlword(self, cw: int) -> None:
        """One controlword, as CiA 402's device control commands take it (with the lock)."""
        old, self.cw = self.cw, cw
        s = self.state
        if s == State.FAULT:
            if cw & 0x80 and not old & 0x80 and not self.faults.persistent_fault:
                self.error_code = 0
                self._emcy(0x0000, 0)
                self._enter(State.SWITCH_ON_DISABLED)
            return
        if s in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
            return
        target = commanded(s, cw, self._quick_stop_option())
        if target is not None:
            self._enter(target)

    def _quick_stop_option(self) -> int:
        return int(self._raw(QUICK_STOP_OPTION))

    def _automatic(self) -> None:
        """The transitions a drive takes by itself (one per SYNC or tick)."""
        target = automatic(self.state, self._quick_stop_option())
        if target is not None:
            self._enter(target)

    def fault(self, code: int = 0x2310) -> None:
        """Raise a drive error with EMCY ``code`` (0x2310: continuous over-current): fault reaction, EMCY."""
        with self.lock:
            self.error_code = code
            self.state = State.FAULT_REACTION_ACTIVE
            self.torque_raw = 0
        self._emcy(code, 0x03 if code >> 12 == 2 else 0x01)

    def _emcy(self, code: int, register: int) -> None:
        if self.faults.silent:
            return
        self.stats['emcy'] += 1
        self._send(0x80 + self.node_id, struct.pack('<HB5x', code, register))

    def _master_lost(self, why: str, code: int) -> None:
        """The drive's own reaction to a silent master: 0x6007 (3: quick stop, then the holding brake)."""
        self.aborted = why
        option = int(self._raw(ABORT_CONNECTION))
        log.warning('emulated %s: %s: abort connection option %d', self.device, why, option)
        self._emcy(code, 0x10)  # communication error
        if option == 1:
            self.error_code = code
            self.state = State.FAULT_REACTION_ACTIVE
        elif option == 2:
            self._enter(State.SWITCH_ON_DISABLED)
        elif option == 3:
            if self.state == State.OPERATION_ENABLED:
                self._enter(State.QUICK_STOP_ACTIVE)
            elif self.state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
                self._enter(State.SWITCH_ON_DISABLED)
        self.torque_raw = 0 if self.state != State.OPERATION_ENABLED else self.torque_raw

    # -- bus ------------------------------------------------------------------------------------
    def _send(self, cob: int, data: bytes) -> None:
        try:
            self.network.send_message(cob, data)
        except Exception as exc:  # noqa: BLE001 - the emulator keeps going
            log.debug('emulated %s: send of 0x%X failed: %s', self.device, cob, exc)

    def on_rpdo(self, data: bytes, now: float) -> Cia402Command | None:
        """An RPDO1: kept for the next SYNC; the command it carries."""
        with self.lock:
            if self.nmt != 0x05 or self.faults.silent:
                return None
            size = sum(bits for _, bits in self._rpdo_map) // 8
            if len(data) != size or not self._rpdo_map:
                self.stats['rx_rejected'] += 1
                return None
            values = _unpack(self.node, self._rpdo_map, data)
            cw, target = int(values.get(CONTROLWORD, self.cw)), int(values.get(TARGET_TORQUE, 0))
            self.rpdo = (cw, target)
            self.rpdo_at = now
            self.rpdo_seen = True
            self.stats['rpdo'] += 1
            torque = self.direction * self.units.torque(target, self._rated())
            return Cia402Command(self.device, torque, cw & 0x0F != 0x0F, now, self.syncs)

    def _rated(self) -> float:
        return float(self._raw(RATED_TORQUE)) if RATED_TORQUE in self.node.data_store else \
            float(self._defaults[RATED_TORQUE])

    def on_sync(self, wheel: tuple[float, float]) -> bool:
        """A SYNC: apply the RPDO, step the state machine, send the TPDOs; True if they went out."""
        with self.lock:
            self.syncs += 1
            self.stats['syncs'] += 1
            if self.nmt != 0x05 or self.faults.silent:
                return False
            if self.rpdo is not None:
                cw, target = self.rpdo
                self.rpdo = None
                self.apply_controlword(cw)
                self.target_raw = target
            else:
                self._automatic()
            if self.state != State.OPERATION_ENABLED:
                self.torque_raw = 0
            elif self.mode() == PROFILE_TORQUE:
                step = max(1, int(self._raw(TORQUE_SLOPE) * 0.01))
                self.torque_raw += max(-step, min(step, self.target_raw - self.torque_raw))
            else:
                self.torque_raw = self.target_raw
            self.wheel = wheel
            if self.faults.no_tpdo:
                return False
            live = self._live()
            frames = [(cob, _pack(self.node, entries, live)) for cob, entries in self._tpdo_maps]
        if self.faults.short_tpdo and frames:
            frames[0] = (frames[0][0], frames[0][1][:-1])
        for cob, data in frames:
            self._send(cob, data)
            self.stats['tpdo'] += 1
        return bool(frames)

    def on_master_heartbeat(self, now: float) -> None:
        """The master's heartbeat arrived."""
        with self.lock:
            self.master_hb_at = now

    def tick(self, now: float) -> None:
        """Heartbeat producer, the watch of the master (heartbeat consumer, RPDO deadline)."""
        with self.lock:
            self.last_now = now
            if self.state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
                self._automatic()
            period = int(self._raw(PRODUCER_HEARTBEAT)) * 1e-3
            beat = period > 0 and now >= self.hb_due and not (self.faults.silent or self.faults.no_heartbeat)
            if beat:
                self.hb_due = now + period if now - self.hb_due > period else self.hb_due + period
            consumer = int(self._raw(CONSUMER_HEARTBEAT, 1))
            hb_timeout = (consumer & 0xFFFF) * 1e-3
            deadline = int(self._raw(RPDO1_COMM, 5)) * 1e-3
            lost = None
            if not self.aborted and self.nmt == 0x05:
                if hb_timeout > 0 and consumer >> 16 == self.master_id and self.master_hb_at is not None \
                        and now - self.master_hb_at > hb_timeout:
                    lost = (f'no heartbeat of the master (node {self.master_id}) for {now - self.master_hb_at:.3f} s',
                            EMCY_HEARTBEAT)
                elif deadline > 0 and self.rpdo_seen and self.rpdo_at is not None and now - self.rpdo_at > deadline:
                    lost = (f'no RPDO for {now - self.rpdo_at:.3f} s (deadline {deadline:.3g} s)', EMCY_RPDO_TIMEOUT)
            if lost is not None:
                self._master_lost(*lost)
            elif self.aborted and self.rpdo_at is not None and (deadline <= 0 or now - self.rpdo_at <= deadline) \
                    and (self.master_hb_at is None or hb_timeout <= 0 or now - self.master_hb_at <= hb_timeout):
                self.aborted = ''  # the master is back: it re-enables the drive through the state machine
            nmt = self.nmt
        if beat:
            self._send(0x700 + self.node_id, bytes([nmt]))

    def applied(self) -> tuple[float, bool, bool]:
        """(wheel torque [N m], holding brake, master lost) now."""
        with self.lock:
            on = self.state == State.OPERATION_ENABLED and self.nmt == 0x05
            tau = self.direction * self.units.torque(self.torque_raw, self._rated()) if on else 0.0
            return tau, not on, bool(self.aborted)


def _var(node: Any, index: int) -> Any:
    return node.object_dictionary[index]


def _pack(node: Any, entries: list[tuple[int, int]], values: dict[int, int]) -> bytes:
    return b''.join(_var(node, index).encode_raw(int(values.get(index, 0))) for index, _ in entries)


def _unpack(node: Any, entries: list[tuple[int, int]], data: bytes) -> dict[int, int]:
    out = {}
    offset = 0
    for index, bits in entries:
        n = bits // 8
        out[index] = _var(node, index).decode_raw(data[offset:offset + n])
        offset += n
    return out
