"""Off-the-shelf wheel drives: a CANopen master for two CiA 402 drives in cyclic synchronous torque mode.

:class:`Cia402Master` is the CiA 402 drive backend beside the DBC one
(:class:`~walkassist_ros.can.driver.WalkerBus`): it takes a ``can.BusABC``
from outside, speaks CANopen through the PyPI ``canopen`` library (SDO client,
NMT, the object dictionary from an EDS file) and keeps the fault model of the
DBC driver (:class:`~walkassist_ros.can.driver.FaultTracker`: conditions keyed
by (source, kind, frame), reported when they begin, repeat and clear, with
back-off). docs/can.md, "CiA 402", has the objects, the PDO map, the timing
and the bring-up.

Bring-up (one worker thread per drive, never in the receive thread: SDO
blocks): NMT pre-operational; device type 0x1000 must name profile 402; the
mode is cyclic synchronous torque (10) if 0x6502 supports it, else profile
torque (4) with the torque slope 0x6087; the safe reactions are written and
read back: abort connection option 0x6007 = 3 (quick stop) and the quick-stop
option 0x605A (1..8; 0 would let the wheel coast and is refused); the
heartbeat producer 0x1017 and the consumer of the master's heartbeat 0x1016;
the error behaviour 0x1029 (no NMT change, so that the drive keeps reporting);
PDOs: RPDO1 = controlword 0x6040 + target torque 0x6071, synchronous, with its
event timer as the drive's deadline (``rpdo_deadline``); TPDO1 = statusword
0x6041 + torque actual 0x6077 + mode display 0x6061, TPDO2 = position actual
0x6064 + velocity actual 0x606C, both synchronous (every SYNC); then NMT
start. The rated torque 0x6076 [mN m] is read for the unit conversion.

The CiA 402 state machine runs without blocking, both axes in one step: every
RPDO that goes out carries the controlword that moves the drive one transition
toward where it should be (Operation Enabled for a torque, Quick Stop Active
for a hold or the safe state), judged from the latest statusword; each
transition takes effect at the next SYNC. A Fault is reset by a rising edge
of controlword bit 7 at most ``fault_reset_attempts`` times (the first after
``fault_reset_delay``), then the master gives up and says so.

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
the motor (``counts_per_rev`` a motor revolution, ``gear_ratio`` motor
revolutions a wheel revolution), unwrapped across the int32 wrap-around;
velocity in ``velocity_unit`` motor rpm per unit (1: rpm, EPOS4's default);
``directions`` (+1 / -1 per wheel) turn a mirrored mounting into "positive
drives the walker forward".
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import can

from walkassist_ros.can.cia402_profile import (
    _NMT_NAMES,
    _PDO_RX,
    _PDO_TX1,
    _PDO_TX2,
    _SUPPORTS,
    ABORT_CONNECTION,
    ABORT_QUICK_STOP,
    CONSUMER_HEARTBEAT,
    CST,
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    DEVICE_TYPE,
    ERROR_BEHAVIOUR,
    MODES,
    MODES_DISPLAY,
    NMT_BOOTUP,
    NMT_OPERATIONAL,
    PRODUCER_HEARTBEAT,
    PROFILE_TORQUE,
    QUICK_STOP_OPTION,
    RATED_TORQUE,
    RPDO1_COMM,
    RPDO1_LAYOUT,
    RPDO1_MAP,
    SUPPORTED_MODES,
    SW_FAULT,
    SW_INTERNAL_LIMIT,
    SW_WARNING,
    TORQUE_SLOPE,
    TPDO1_COMM,
    TPDO1_LAYOUT,
    TPDO1_MAP,
    TPDO2_COMM,
    TPDO2_LAYOUT,
    TPDO2_MAP,
    State,
    Units,
    controlword_toward,
    default_eds,
    emcy_text,
    load_eds,
    state_of,
)
from walkassist_ros.can.driver import BUS, Fault, FaultTracker, Level, WheelFeedback, WheelReading
from walkassist_ros.can.errors import BringUpError, CanLayerInitializationError
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT, DRIVES

__all__ = ['Cia402Config', 'Cia402Master', 'with_units']

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Cia402Config:
    """Parameters of :class:`Cia402Master` (times in s; see docs/nodes.md, ``drives.*``)."""

    #: CANopen node ids of the right and the left drive.
    node_ids: tuple[int, int] = (1, 2)
    #: EDS file of the drives (one for both).
    eds: Path = field(default_factory=default_eds)
    #: The master's own node id (its heartbeat, which the drives consume).
    master_id: int = 127
    units: Units = field(default_factory=Units)
    #: +1 / -1 per wheel (right, left): a drive that turns backwards for "forward" gets -1.
    directions: tuple[int, int] = (1, 1)
    #: SYNC period; every TPDO and RPDO is synchronous to it.
    sync_period: float = 0.01
    #: The drives' heartbeat producer period (0x1017).
    heartbeat_period: float = 0.05
    #: The master's consumer timeout of a drive's heartbeat.
    heartbeat_timeout: float = 0.15
    #: The master's own heartbeat period.
    master_heartbeat_period: float = 0.05
    #: The drives' consumer timeout of the master's heartbeat (0x1016).
    master_heartbeat_timeout: float = 0.15
    #: The drives' RPDO deadline (RPDO1 event timer): no RPDO for this long and the drive quick-stops.
    rpdo_deadline: float = 0.1
    #: A drive whose TPDOs stop for this many SYNC periods is silent.
    tpdo_timeout_cycles: float = 5.0
    #: 0x605A written to the drives (1..8; 6: quick-stop ramp, stay in Quick Stop Active).
    quick_stop_option: int = 6
    #: 0x6087 for profile torque mode [per mille of rated torque per s].
    torque_slope: int = 100_000
    #: A commanded transition not taken within this time is refused.
    transition_timeout: float = 0.1
    fault_reset_attempts: int = 3
    #: Wait before (each) fault reset.
    fault_reset_delay: float = 0.1
    #: SDO response timeout (wall clock).
    sdo_timeout: float = 0.3
    #: A failed bring-up is retried this often (wall clock).
    retry_period: float = 1.0
    backoff_initial: float = 0.1
    backoff_factor: float = 2.0
    backoff_max: float = 5.0
    report_interval: float = 1.0
    queue_size: int = 1000
    #: None: the cycle thread sleeps until the next SYNC on the (wall) clock; a period [s, wall]: it polls the
    #: clock that often (a simulated clock, which does not move with the wall).
    poll_period: float | None = None
    #: Timeout of one bus.send().
    send_timeout: float = 0.005

    def __post_init__(self) -> None:
        """Validate (CanLayerInitializationError naming the parameter)."""
        def bad(name: str, value: Any, want: str) -> None:
            msg = f'CiA 402 parameter {name} must be {want}, got {value!r}'
            raise CanLayerInitializationError(msg)

        ids = tuple(self.node_ids)
        if len(ids) != 2 or not all(isinstance(i, int) and 1 <= i <= 127 for i in ids) or ids[0] == ids[1]:
            bad('node_ids', self.node_ids, 'two different node ids in [1, 127]')
        if not (isinstance(self.master_id, int) and 1 <= self.master_id <= 127) or self.master_id in ids:
            bad('master_id', self.master_id, "a node id in [1, 127] other than the drives'")
        if len(self.directions) != 2 or any(d not in (1, -1) for d in self.directions):
            bad('directions', self.directions, 'two of +1 / -1')
        u = self.units
        if not (isinstance(u.counts_per_rev, int) and 1 <= u.counts_per_rev <= 2 ** 30):
            bad('counts_per_rev', u.counts_per_rev, 'an integer in [1, 2^30]')
        for name, v in (('gear_ratio', u.gear_ratio), ('velocity_unit', u.velocity_unit),
                        ('rated_torque_unit', u.rated_torque_unit)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 1e6):
                bad(name, v, 'a positive finite number')
        for name in ('sync_period', 'heartbeat_period', 'heartbeat_timeout', 'master_heartbeat_period',
                     'master_heartbeat_timeout', 'rpdo_deadline', 'tpdo_timeout_cycles', 'transition_timeout',
                     'fault_reset_delay', 'sdo_timeout', 'retry_period', 'backoff_initial', 'backoff_max',
                     'report_interval', 'send_timeout'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(name, v, 'a positive finite number')
        for name in ('heartbeat_period', 'master_heartbeat_period', 'master_heartbeat_timeout', 'rpdo_deadline'):
            ms = getattr(self, name) * 1e3
            if not 1 <= round(ms) <= 65535:
                bad(name, getattr(self, name), 'between 1 ms and 65.535 s (a 16-bit ms object)')
        if not 0.001 <= self.sync_period <= 1.0:
            bad('sync_period', self.sync_period, 'in [0.001, 1] s')
        if self.heartbeat_timeout <= self.heartbeat_period:
            bad('heartbeat_timeout', self.heartbeat_timeout, 'longer than heartbeat_period')
        if self.master_heartbeat_timeout <= self.master_heartbeat_period:
            bad('master_heartbeat_timeout', self.master_heartbeat_timeout, 'longer than master_heartbeat_period')
        if self.rpdo_deadline < 2 * self.sync_period:
            bad('rpdo_deadline', self.rpdo_deadline, 'at least two SYNC periods')
        if not (isinstance(self.quick_stop_option, int) and 1 <= self.quick_stop_option <= 8):
            bad('quick_stop_option', self.quick_stop_option, 'an integer in [1, 8] (0 lets the wheel coast)')
        if not (isinstance(self.torque_slope, int) and 1 <= self.torque_slope <= 2 ** 32 - 1):
            bad('torque_slope', self.torque_slope, 'an integer in [1, 2^32 - 1]')
        if not (isinstance(self.fault_reset_attempts, int) and 0 <= self.fault_reset_attempts <= 100):
            bad('fault_reset_attempts', self.fault_reset_attempts, 'an integer in [0, 100]')
        if not (math.isfinite(self.backoff_factor) and self.backoff_factor >= 1.0):
            bad('backoff_factor', self.backoff_factor, '>= 1')
        if self.backoff_max < self.backoff_initial:
            bad('backoff_max', self.backoff_max, '>= backoff_initial')
        if self.poll_period is not None and not (math.isfinite(self.poll_period) and self.poll_period > 0):
            bad('poll_period', self.poll_period, 'None or a positive time')

    @property
    def tpdo_timeout(self) -> float:
        """Silence [s] after which a drive's TPDOs count as missing."""
        return self.tpdo_timeout_cycles * self.sync_period


@dataclass
class _Axis:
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


class Cia402Master(FaultTracker):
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
        import canopen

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
        self._axes: dict[str, _Axis] = {}
        for dev, nid, direction in zip(DRIVES, self.config.node_ids, self.config.directions):
            od = load_eds(self.config.eds, nid)
            node = canopen.RemoteNode(nid, od)
            node.sdo.RESPONSE_TIMEOUT = self.config.sdo_timeout
            self.network.add_node(node)
            axis = _Axis(dev, nid, direction, node)
            self._axes[dev] = axis
            self.network.subscribe(0x180 + nid, self._rx(self._on_tpdo1, axis))
            self.network.subscribe(0x280 + nid, self._rx(self._on_tpdo2, axis))
            self.network.subscribe(0x700 + nid, self._rx(self._on_heartbeat, axis))
            self.network.subscribe(0x080 + nid, self._rx(self._on_emcy, axis))
        self._sync_count = 0
        self._retry_at = -math.inf
        self._started_at = clock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._notifier: can.Notifier | None = None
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
        self._notifier = can.Notifier(self.bus, self.network.listeners, timeout=0.02)
        self.network.notifier = self._notifier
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
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
            self.network.notifier = None

    close = stop

    def __enter__(self) -> Self:
        """Context manager: started on construction, stopped on exit."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop."""
        self.stop()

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

    def _worker(self, axis: _Axis) -> None:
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

    def _sdo_read(self, axis: _Axis, index: int, sub: int | None = None) -> Any:
        import canopen

        try:
            var = axis.node.sdo[index] if sub is None else axis.node.sdo[index][sub]
            return var.raw
        except canopen.SdoCommunicationError as exc:
            msg = f'no SDO answer reading 0x{index:04X}{"" if sub is None else f":{sub}"} ({exc}): does node ' \
                  f'{axis.node_id} exist on this bus?'
            raise BringUpError(msg) from exc
        except canopen.SdoAbortedError as exc:
            msg = f'the drive refused reading 0x{index:04X}{"" if sub is None else f":{sub}"}: {exc}'
            raise BringUpError(msg) from exc

    def _sdo_write(self, axis: _Axis, index: int, sub: int | None, value: int, check: bool = True) -> None:
        import canopen

        try:
            var = axis.node.sdo[index] if sub is None else axis.node.sdo[index][sub]
            var.raw = value
        except canopen.SdoCommunicationError as exc:
            msg = f'no SDO answer writing 0x{index:04X} ({exc}): does node {axis.node_id} exist on this bus?'
            raise BringUpError(msg) from exc
        except canopen.SdoAbortedError as exc:
            msg = f'the drive refused 0x{index:04X}{"" if sub is None else f":{sub}"} = {value}: {exc}'
            raise BringUpError(msg) from exc
        if check:
            back = self._sdo_read(axis, index, sub)
            if back != value:
                msg = (f'0x{index:04X}{"" if sub is None else f":{sub}"} reads back {back!r} after writing '
                       f'{value!r}: the drive did not take the setting')
                raise BringUpError(msg)

    def _map_pdo(self, axis: _Axis, pdo: Any, layout: tuple[tuple[int, int], ...], comm: int, mapping: int,
                 event_timer: int | None) -> None:
        """Map ``layout`` into a PDO (synchronous, trans_type 1), save it by SDO, read the map back."""
        import canopen

        pdo.clear()
        pdo.cob_id = pdo.predefined_cob_id
        pdo.enabled = True
        pdo.trans_type = 1
        pdo.event_timer = event_timer
        for index, bits in layout:
            pdo.add_variable(index, 0, bits)
        try:
            pdo.save()
        except canopen.SdoCommunicationError as exc:
            msg = f'no SDO answer mapping PDO 0x{comm:04X} ({exc})'
            raise BringUpError(msg) from exc
        except canopen.SdoAbortedError as exc:
            msg = f'the drive refused the PDO map 0x{mapping:04X}: {exc}'
            raise BringUpError(msg) from exc
        n = self._sdo_read(axis, mapping, 0)
        got = [self._sdo_read(axis, mapping, i + 1) for i in range(n)]
        want = [index << 16 | bits for index, bits in layout]
        if got != want:
            msg = (f'PDO map 0x{mapping:04X} reads back {[hex(v) for v in got]}, expected '
                   f'{[hex(v) for v in want]}')
            raise BringUpError(msg)
        if self._sdo_read(axis, comm, 2) != 1:
            msg = f'PDO 0x{comm:04X} is not synchronous after mapping (transmission type not 1)'
            raise BringUpError(msg)
        cob = self._sdo_read(axis, comm, 1)
        if cob & 0x80000000 or cob & 0x7FF != pdo.predefined_cob_id:
            msg = f'PDO 0x{comm:04X} COB-ID reads back 0x{cob:X}, expected 0x{pdo.predefined_cob_id:X} enabled'
            raise BringUpError(msg)

    def _bring_up(self, axis: _Axis) -> None:
        """Configure one drive by SDO and start it (see the module doc); BringUpError with the reason."""
        cfg = self.config
        node = axis.node
        with self._lock:
            axis.configured = False
            axis.pending = None
        self.stats['bring_ups'] += 1
        node.nmt.send_command(0x80)  # enter pre-operational: no PDOs while the maps change
        dtype = self._sdo_read(axis, DEVICE_TYPE)
        if dtype & 0xFFFF != 402:
            msg = f'device type 0x{dtype:08X} is profile {dtype & 0xFFFF}, not CiA 402 (wrong node id or EDS?)'
            raise BringUpError(msg)
        supported = self._sdo_read(axis, SUPPORTED_MODES)
        if supported & _SUPPORTS[CST]:
            mode = CST
        elif supported & _SUPPORTS[PROFILE_TORQUE]:
            mode = PROFILE_TORQUE
        else:
            msg = f'supported drive modes 0x{supported:08X} offer neither cyclic synchronous nor profile torque'
            raise BringUpError(msg)
        rated = self._sdo_read(axis, RATED_TORQUE)
        if not rated or rated <= 0:
            msg = f'motor rated torque 0x6076 is {rated!r} mN m: the torque unit would be undefined'
            raise BringUpError(msg)
        self._sdo_write(axis, MODES, None, mode)
        if mode == PROFILE_TORQUE:
            self._sdo_write(axis, TORQUE_SLOPE, None, cfg.torque_slope)
        display = self._sdo_read(axis, MODES_DISPLAY)
        if display != mode:
            msg = f'modes of operation display 0x6061 is {display} after setting mode {mode}'
            raise BringUpError(msg)
        self._sdo_write(axis, ABORT_CONNECTION, None, ABORT_QUICK_STOP)
        self._sdo_write(axis, QUICK_STOP_OPTION, None, cfg.quick_stop_option)
        if ERROR_BEHAVIOUR in node.object_dictionary:
            self._sdo_write(axis, ERROR_BEHAVIOUR, 1, 1)  # communication error: no NMT change, keep reporting
        self._sdo_write(axis, PRODUCER_HEARTBEAT, None, round(cfg.heartbeat_period * 1e3))
        self._sdo_write(axis, CONSUMER_HEARTBEAT, 1, cfg.master_id << 16 | round(cfg.master_heartbeat_timeout * 1e3))
        self._map_pdo(axis, node.rpdo[1], RPDO1_LAYOUT, RPDO1_COMM, RPDO1_MAP, round(cfg.rpdo_deadline * 1e3))
        if self._sdo_read(axis, RPDO1_COMM, 5) != round(cfg.rpdo_deadline * 1e3):
            msg = 'RPDO1 event timer (the deadline) does not read back as written'
            raise BringUpError(msg)
        self._map_pdo(axis, node.tpdo[1], TPDO1_LAYOUT, TPDO1_COMM, TPDO1_MAP, None)
        self._map_pdo(axis, node.tpdo[2], TPDO2_LAYOUT, TPDO2_COMM, TPDO2_MAP, None)
        for pdos, first in ((node.rpdo, 2), (node.tpdo, 3)):
            for n in range(first, len(pdos) + 1):  # the drive's other PDOs off
                m = pdos[n]
                m.clear()
                m.cob_id = m.predefined_cob_id or (0x180 + 0x100 * (n - 1) + axis.node_id)
                m.enabled = False
                try:
                    m.save()
                except Exception as exc:  # noqa: BLE001
                    msg = f'cannot disable PDO {n}: {exc}'
                    raise BringUpError(msg) from exc
        node.nmt.send_command(0x01)  # start: the PDOs run from the next SYNC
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

    # ----------------------------------------------------------------- receive path (python-can's thread)

    def _rx(self, handler: Callable[[_Axis, bytes, float], tuple[str, WheelReading] | None],
            axis: _Axis) -> Callable[[int, bytearray, float], None]:
        """A network subscriber that calls ``handler`` under the lock, never raises, then dispatches."""
        def receive(can_id: int, data: bytearray, timestamp: float) -> None:
            update = None
            try:
                with self._lock:
                    self.stats['rx'] += 1
                    update = handler(axis, bytes(data), self.clock())
            except Exception as exc:  # noqa: BLE001 - the receive path must never raise
                try:
                    with self._lock:
                        self._occur(self.clock(), BUS, 'internal', Level.ERROR,
                                    f'receive path failed on 0x{can_id:03X}: {type(exc).__name__}: {exc}')
                except Exception:
                    log.exception('CiA 402 receive path failed')
            self._flush()
            if update is not None and self.on_update is not None:
                try:
                    self.on_update(*update)
                except Exception:
                    log.exception('CiA 402 on_update callback failed')
        return receive

    def _format(self, axis: _Axis, frame: str, data: bytes, size: int, now: float) -> bool:
        """A PDO of the wrong length: an ERROR of the drive (dropped); True if the length is right."""
        if len(data) == size:
            self._evidence(now, lambda c: c.source == axis.device and c.kind == 'format' and c.frame == frame)
            return True
        self.stats['rx_dropped'] += 1
        self._occur(now, axis.device, 'format', Level.ERROR,
                    f'{axis.device} {frame} has {len(data)} bytes, expected {size}: dropped (wrong PDO map?)', frame)
        return False

    def _on_tpdo1(self, axis: _Axis, data: bytes, now: float) -> tuple[str, WheelReading] | None:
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

    def _on_tpdo2(self, axis: _Axis, data: bytes, now: float) -> tuple[str, WheelReading] | None:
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

    def _complete(self, axis: _Axis, now: float) -> tuple[str, WheelReading] | None:
        """Both TPDOs of the same SYNC in: the drive delivered; its reading."""
        if axis.tx1_sync != axis.tx2_sync or axis.tx1_sync < 0 or axis.state is None:
            return None
        axis.last_tpdo = now
        self._evidence(now, lambda c: c.source == axis.device and c.kind == 'timeout')
        self._settle(now)
        return axis.device, self._reading(axis, now)

    def _reason(self, axis: _Axis) -> str:
        for c in self._conditions.values():
            if c.source == axis.device and c.level >= Level.ERROR and c.invalidates:
                return c.message
        return ''

    def _reading(self, axis: _Axis, now: float) -> WheelReading:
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

    def _supervise(self, axis: _Axis, previous: State | None, now: float) -> None:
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

    def _on_heartbeat(self, axis: _Axis, data: bytes, now: float) -> None:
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

    def _on_emcy(self, axis: _Axis, data: bytes, now: float) -> None:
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
            self.stats['tx_failed'] += 1
            with self._lock:
                now = self.clock()
                c = self._conditions.get((BUS, 'send_failed', ''))
                if c is not None:
                    c.backoff = min(self.config.backoff_max, c.backoff * self.config.backoff_factor)
                c = self._occur(now, BUS, 'send_failed', Level.ERROR, f'send of {what} failed: '
                                f'{type(exc).__name__}: {exc}', immediate=True)
                self._retry_at = now + c.backoff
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
        cfg = self.config
        sent = True
        with self._lock:
            now = self.clock()
            try:
                taus = (float(tau_r), float(tau_l))
            except (TypeError, ValueError):
                taus = (math.nan, math.nan)
            bad = not all(math.isfinite(t) for t in taus)
            if bad:
                self._occur(now, 'command', 'non_finite', Level.ERROR,
                            f'non-finite torque command ({tau_r!r}, {tau_l!r}): quick stop and holding brake')
            else:
                self._evidence(now, lambda c: c.source == 'command' and c.kind == 'non_finite')
            hold = bool(hold) or bad
            clamped = False
            frames: list[tuple[_Axis, bytes, float]] = []
            for axis, tau in zip((self._axes[DRIVE_RIGHT], self._axes[DRIVE_LEFT]), taus):
                if not axis.configured:
                    sent = False
                    continue
                cw, want = self._next_controlword(axis, hold, now)
                permille = 0
                applied = 0.0
                if not hold and axis.state == State.OPERATION_ENABLED and cw == CW_ENABLE_OPERATION:
                    p = cfg.units.permille(axis.direction * tau, axis.rated)
                    if abs(p) > 32767:
                        clamped = True
                        p = math.copysign(32767, p)
                    permille = int(p)  # toward zero
                    applied = axis.direction * cfg.units.torque(permille, axis.rated)
                if want is not None and (axis.pending is None or axis.pending[0] != want):
                    axis.pending = (want, now, cw)
                elif want is None and not (cw == CW_FAULT_RESET):
                    axis.pending = None
                axis.cw = cw
                axis.enabled_asked = cw == CW_ENABLE_OPERATION
                frames.append((axis, _PDO_RX.pack(cw, permille), applied))
            if clamped:
                self._occur(now, 'command', 'range', Level.WARN,
                            f'torque command ({tau_r!r}, {tau_l!r}) beyond the int16 per-mille range: limited')
            else:
                self._evidence(now, lambda c: c.source == 'command' and c.kind == 'range')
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

    def _next_controlword(self, axis: _Axis, hold: bool, now: float) -> tuple[int, State | None]:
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


def with_units(config: Cia402Config, **changes: Any) -> Cia402Config:
    """A copy of ``config`` with unit fields changed (``counts_per_rev``, ``gear_ratio``, ``velocity_unit``)."""
    return dataclasses.replace(config, units=dataclasses.replace(config.units, **changes))
