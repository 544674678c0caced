"""The CAN device side of wheel_drives, force_sensor and slope_sensor: sources that decode the walker's bus.

Each node that runs with parameter ``source: can`` owns one :class:`CanLink`: a
python-can bus (opened from the node's ``bus.*`` parameters, or a
``can.BusABC`` handed to the node's constructor) with a
:class:`~walkassist_ros.can.driver.WalkerBus` on it that receives through a
``can.Notifier`` and watches only the node's own devices. On top of the link:

- :class:`CanWheelDrive` (a :class:`~walkassist_ros.nodes.sources.WheelDrive`):
  ``read()`` gives a :class:`WheelSample` once *both* drives delivered a valid
  feedback frame since the previous read (stamp: the later receive time; effort: the
  torque the drive applies, zero while it reports that it applies none);
  ``command()`` sends the two torque frames (``WalkerBus.send_torque``: hold means zero torque).
- :class:`CanForceSource`, :class:`CanImuSource`: the newest valid HandleForce /
  SlopeSensor reading since the previous read.

Only readings that passed every check of the CAN layer (checksum, length,
counter, DBC range, fault bits, no bus-off, the device not in a fault's back-off)
are ever returned, so nothing invalid can reach a topic. ``wake`` (set by the
node to an :class:`ExecutorWaker`) is called from the Notifier thread on
every new valid reading, so that the node publishes at the frame rate instead of
polling; every ROS call stays in the executor's thread.

Faults: the WalkerBus reports (:class:`~walkassist_ros.can.driver.Fault`) are
queued and handed to the node by :meth:`CanLink.drain` (executor thread);
:class:`FaultBoard` keeps them as /diagnostics statuses ``<node>: can/<source>``
(source ``bus``, ``command`` or a device name) with the level and the reason.
A bus that cannot be opened (``can0`` down, no remote server) is the fault
``bus/open`` (ERROR); the link retries every ``bus.reopen_period`` seconds of
wall time and clears it once the bus is open. No rclpy here except the
parameter specs and :class:`CanAttachment` (the node side).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from typing import Protocol as TypingProtocol

import can
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from walkassist_ros.can.bus import BusParams
from walkassist_ros.can.driver import (
    BUS,
    DriverConfig,
    Fault,
    ForceReading,
    Level,
    SlopeReading,
    WalkerBus,
    WheelReading,
)
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT, DRIVES, FORCE, SLOPE, Protocol, default_dbc
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics
from walkassist_ros.nodes.params import ParamSpec
from walkassist_ros.sim.devices import ForceSample, ImuSample, WheelSample

__all__ = [
    'BUS_INTERFACES', 'CanAttachment', 'CanForceSource', 'CanImuSource', 'CanLink', 'CanSettings', 'CanWheelDrive',
    'DriveBackend', 'DriveLink', 'ExecutorWaker', 'FaultBoard', 'WAKE_QOS',
    'bus_param_specs', 'can_settings', 'command_cycle',
]

#: The ``bus.interface`` choices (python-can interface names).
BUS_INTERFACES = ('socketcan', 'virtual', 'remote')
_LEVELS = {Level.OK: OK, Level.WARN: WARN, Level.ERROR: ERROR, Level.STALE: bytes([3])}


log = logging.getLogger(__name__)

#: Values of ``bus.publish_from``.
PUBLISH_FROM = ('receive', 'executor')


def bus_param_specs(interface: str = 'socketcan', channel: str = 'can0') -> list[ParamSpec]:
    """The ``bus.*`` parameters of a node on the walker's CAN bus (defaults: the robot's can0)."""
    return [
        ParamSpec('bus.interface', interface, 'python-can interface: socketcan (the robot), virtual (every node '
                  'in one process), remote (python-can-remote on 127.0.0.1, nodes in separate processes)', '',
                  choices=BUS_INTERFACES, read_only=True),
        ParamSpec('bus.channel', channel, 'socketcan: the network interface (can0); virtual: a channel name shared '
                  'by the nodes of one process; remote: ws://127.0.0.1:PORT/ of the python-can-remote server',
                  read_only=True),
        ParamSpec('bus.bitrate', 500000, 'bit rate (socketcan: set by the kernel with ip link, this is nominal)',
                  'bit/s', 10000, 1000000, read_only=True),
        ParamSpec('bus.dbc', str(default_dbc()), "CAN database describing every frame (default: the package's "
                  'config/walker.dbc)', read_only=True),
        ParamSpec('bus.counts_per_rev', 4096, 'encoder counts per wheel revolution of the drive feedback', '',
                  1, 2 ** 24, read_only=True),
        ParamSpec('bus.timeout_cycles', 5.0, 'a device is silent after this many of its DBC cycle times', '',
                  1.0, 1000.0, read_only=True),
        ParamSpec('bus.backoff_initial', 0.1, 'first back-off before a fault counts as recovered (doubles when '
                  'it recurs)', 's', 1e-3, 60.0, read_only=True),
        ParamSpec('bus.backoff_max', 5.0, 'longest back-off', 's', 1e-3, 600.0, read_only=True),
        ParamSpec('bus.reopen_period', 1.0, 'while the bus cannot be opened, retry this often (wall time)', 's',
                  0.01, 600.0, read_only=True),
        ParamSpec('bus.canopen', False, 'the bus also carries CANopen (drives.protocol cia402): the ids of its '
                  'predefined connection set are not reported as unknown frames', read_only=True),
        ParamSpec('bus.publish_from', 'receive', 'where a new reading is checked and published: receive = in '
                  "the CAN receive thread as its frame arrives (under the node's lock; the least latency), "
                  "executor = in the node's executor after a wake-up (one more hand-over)", '',
                  choices=PUBLISH_FROM, read_only=True),
    ]


@dataclass(frozen=True)
class CanSettings:
    """What a node's ``bus.*`` parameters say: the bus, the DBC, the driver's timing, the reopen period [s]."""

    bus: BusParams
    dbc: Path
    driver: DriverConfig
    reopen_period: float = 1.0


def can_settings(values: Mapping[str, Any], devices: tuple[str, ...]) -> CanSettings:
    """Settings from a node's parameter values; raises ParameterError with the reason for a bad combination."""
    try:
        bus = BusParams(str(values['bus.interface']), str(values['bus.channel']), int(values['bus.bitrate']))
    except CanLayerError as err:
        msg = f'parameter bus.*: {err}'
        raise ParameterError(msg) from err
    dbc = Path(str(values['bus.dbc'])) if values['bus.dbc'] else default_dbc()
    if not dbc.is_file():
        msg = f'parameter bus.dbc: no such file {dbc}'
        raise ParameterError(msg)
    if values['bus.backoff_max'] < values['bus.backoff_initial']:
        msg = 'parameter bus.backoff_max must be >= bus.backoff_initial'
        raise ParameterError(msg)
    try:
        driver = DriverConfig(counts_per_rev=int(values['bus.counts_per_rev']),
                              timeout_cycles=float(values['bus.timeout_cycles']),
                              backoff_initial=float(values['bus.backoff_initial']),
                              backoff_max=float(values['bus.backoff_max']), devices=devices,
                              ignore_canopen=bool(values.get('bus.canopen', False)))
    except CanLayerError as err:
        msg = f'parameter bus.*: {err}'
        raise ParameterError(msg) from err
    return CanSettings(bus, dbc, driver, float(values['bus.reopen_period']))


def command_cycle(protocol: Protocol) -> float:
    """Cycle time [s] of the drives' torque command frames in the DBC (0.01 s in the shipped file)."""
    lay = protocol.layout
    cycles = [protocol.frame(lay.drive(d).command).cycle_time for d in DRIVES]
    return min((c for c in cycles if c), default=0.01)


class DriveLink(TypingProtocol):
    """What a node's CAN attachment needs of a link: :class:`CanLink` (DBC) and the CiA 402 one.

    ``wake`` is called (receive thread) on every new valid reading; ``driver`` is the running
    backend (``active_faults()``, ``healthy()``), None while the bus is not open.
    """

    wake: Callable[[], None] | None
    driver: Any
    clock: Callable[[], float]

    def try_open(self) -> bool:
        """Open the bus (if the retry is due); True if open."""
        ...

    def drain(self) -> list[Fault]:
        """Every fault report since the previous call, oldest first."""
        ...

    def healthy(self) -> bool:
        """Open, and no ERROR condition active."""
        ...

    def close(self) -> None:
        """Stop the backend; shut the bus down if the link opened it."""
        ...


class DriveBackend(TypingProtocol):
    """The wheel drives on the bus as wheel_drives uses them, whatever the protocol (``drives.protocol``).

    A :class:`~walkassist_ros.nodes.sources.WheelDrive` (``read()`` a feedback pair,
    ``command()`` torques or the hold) with its command cycle [s] (the node's cyclic
    repeats), its link (faults, wake-ups) and counters. Implemented by :class:`CanWheelDrive`
    (DBC) and :class:`~walkassist_ros.nodes.cia402_drive.Cia402WheelDrive` (CiA 402).
    """

    cycle: float
    link: DriveLink
    counts: dict[str, int]
    last_sent: float

    def read(self) -> WheelSample | None:
        """Both wheels' newest valid feedback once both are new."""
        ...

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        """Torques [N m] at the wheels, or the hold; never raises."""
        ...

    def close(self) -> None:
        """Stop (and shut the bus down if the backend opened it)."""
        ...


class CanLink:
    """One node's bus and WalkerBus (its own devices only); opens, reopens, stops. Thread-safe.

    ``bus`` handed in is used as is (and not shut down by :meth:`close`); else the bus
    is opened from ``settings.bus``, retried every ``settings.reopen_period`` s (wall)
    while that fails. ``clock`` [s] stamps the readings and times the timeouts and
    back-offs (the node's clock, or the simulation's in one process).
    """

    def __init__(self, settings: CanSettings, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_update: Callable[[str, Any], None] | None = None) -> None:
        """Load the DBC (ParameterError if it is bad) and try to open the bus at once."""
        self.settings = settings
        try:
            self.protocol = Protocol.load(settings.dbc)
        except CanLayerError as err:
            msg = f'parameter bus.dbc: {err}'
            raise ParameterError(msg) from err
        self.clock = clock
        self.wake: Callable[[], None] | None = None
        self._on_update = on_update
        self._given = bus
        self._bus: can.BusABC | None = None
        self.driver: WalkerBus | None = None
        self._lock = threading.Lock()
        self._pending: list[Fault] = []
        self._next_open = -math.inf
        self._open_failed = False
        self._closed = False
        self.try_open()

    @property
    def is_open(self) -> bool:
        """The bus is open and the WalkerBus receiving."""
        return self.driver is not None

    def try_open(self) -> bool:
        """Open the bus and start the WalkerBus if not yet done and the retry is due; True if open."""
        if self.driver is not None or self._closed:
            return self.driver is not None
        wall = time.monotonic()
        if wall < self._next_open:
            return False
        self._next_open = wall + self.settings.reopen_period
        try:
            bus = self._given if self._given is not None else self.settings.bus.open()
        except CanLayerError as err:
            if not self._open_failed:
                self._open_failed = True
                self._queue(Fault(self.clock(), BUS, 'open', Level.ERROR, f'{err}; retrying every '
                                  f'{self.settings.reopen_period:.3g} s', True))
            return False
        self._bus = bus
        self.driver = WalkerBus(bus, self.protocol, self.settings.driver, clock=self.clock,
                                on_update=self._updated)
        if self._open_failed:
            self._open_failed = False
            b = self.settings.bus
            self._queue(Fault(self.clock(), BUS, 'open', Level.OK, f'recovered: bus {b.interface}:{b.channel} open',
                              False))
        return True

    def _queue(self, fault: Fault) -> None:
        with self._lock:
            self._pending.append(fault)
        self._kick()

    def _kick(self) -> None:
        wake = self.wake
        if wake is not None:
            try:
                wake()
            except Exception:  # noqa: BLE001 - the node is being destroyed; nothing to wake
                pass

    def _updated(self, device: str, reading: Any) -> None:
        """Take a WalkerBus reading (on_update, Notifier thread) on, valid or not; wake the node if valid."""
        if self._on_update is not None:
            self._on_update(device, reading)
        if getattr(reading, 'valid', False):
            self._kick()

    def drain(self) -> list[Fault]:
        """Every fault report since the previous call (open failures, then the WalkerBus's), oldest first."""
        with self._lock:
            out, self._pending = self._pending, []
        if self.driver is not None:
            out += self.driver.drain_faults()
        return out

    def healthy(self) -> bool:
        """The bus is open and no ERROR condition is active (bus, send path, the watched devices)."""
        drv = self.driver
        return drv is not None and drv.healthy()

    def close(self) -> None:
        """Stop the WalkerBus; shut the bus down if this link opened it."""
        self._closed = True
        self.wake = None
        drv, self.driver = self.driver, None
        if drv is not None:
            drv.stop()
        bus, self._bus = self._bus, None
        if bus is not None and bus is not self._given:
            try:
                bus.shutdown()
            except Exception:  # noqa: BLE001, S110 - best effort at shutdown
                pass


class _Latest:
    """The newest valid reading per device, taken by the reader (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[str, Any] = {}

    def put(self, device: str, reading: Any) -> None:
        """Keep a valid reading; an invalid one discards the device's pending reading."""
        with self._lock:
            if getattr(reading, 'valid', False):
                self._items[device] = reading
            else:
                self._items.pop(device, None)

    def take(self, *devices: str) -> tuple[Any, ...] | None:
        """The readings of all ``devices`` if each has a new one, consumed; else None (nothing consumed)."""
        with self._lock:
            if not all(d in self._items for d in devices):
                return None
            return tuple(self._items.pop(d) for d in devices)


class _CanSource:
    """A source on its own :class:`CanLink` watching ``devices``."""

    devices: tuple[str, ...] = ()

    def __init__(self, settings: CanSettings, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._latest = _Latest()
        self.link = CanLink(CanSettings(settings.bus, settings.dbc,
                                        _with_devices(settings.driver, self.devices), settings.reopen_period),
                            bus=bus, clock=clock, on_update=self._latest.put)

    def close(self) -> None:
        """Stop receiving (and shut the bus down if the link opened it)."""
        self.link.close()


def _with_devices(cfg: DriverConfig, devices: tuple[str, ...]) -> DriverConfig:
    import dataclasses
    return dataclasses.replace(cfg, devices=devices)


class CanForceSource(_CanSource):
    """The handle force sensor on the bus (HandleForce frames) as a ForceSource."""

    devices = (FORCE,)

    def read(self) -> ForceSample | None:
        """The newest valid force [N] since the previous call (stamp: receive time [s]), or None."""
        got = self._latest.take(FORCE)
        if got is None:
            return None
        r: ForceReading = got[0]
        return ForceSample(r.stamp, r.force)


class CanImuSource(_CanSource):
    """The slope sensor on the bus (SlopeSensor frames: specific force, no gyro) as an ImuSource."""

    devices = (SLOPE,)

    def read(self) -> ImuSample | None:
        """The newest valid specific force [m/s^2] since the previous call, or None."""
        got = self._latest.take(SLOPE)
        if got is None:
            return None
        r: SlopeReading = got[0]
        return ImuSample(r.stamp, (r.ax, r.ay, r.az), None)


class CanWheelDrive(_CanSource):
    """The two wheel drives on the bus as a WheelDrive: feedback pairs in, torque frames out."""

    devices = DRIVES

    def __init__(self, settings: CanSettings, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """See :class:`CanLink`."""
        super().__init__(settings, bus=bus, clock=clock)
        self.cycle = command_cycle(self.link.protocol)
        self._sent_lock = threading.Lock()
        self._sent = (0.0, 0.0, True)
        #: Time [s, link clock] of the last command that went out, -inf before.
        self.last_sent = -math.inf
        #: Commands handed to the bus / refused by it (bus-off, send failure, back-off).
        self.counts = {'sent': 0, 'not_sent': 0}

    def read(self) -> WheelSample | None:
        """Both wheels' newest valid feedback (position rad, velocity rad/s, effort N m) once both are new."""
        got = self._latest.take(DRIVE_RIGHT, DRIVE_LEFT)
        if got is None:
            return None
        r, l = got  # noqa: E741
        with self._sent_lock:
            tau_r, tau_l, hold = self._sent
        effort = (self._effort(DRIVE_RIGHT, r, tau_r, hold), self._effort(DRIVE_LEFT, l, tau_l, hold))
        return WheelSample(max(r.stamp, l.stamp), (r.position, l.position), (r.velocity, l.velocity), effort)

    def _effort(self, device: str, reading: WheelReading, tau: float, hold: bool) -> float:
        """The torque [N m] the drive applies: the last frame's, zero when it says it applies none.

        Zero with the holding brake asked for, and while the drive reports Enabled=0,
        BrakeEngaged, WatchdogTripped, a Fault bit, or a heartbeat state other than
        operational (Boot, SafeStop, Fault). TorqueLimited keeps the commanded value (the
        drive does not say how much it applies).
        """
        d = self.link.protocol.layout.drive(device)
        st = reading.status
        if hold or st.get(d.brake) or st.get(d.watchdog) or st.get(d.enabled, 1) == 0:
            return 0.0
        if any(v for k, v in st.items() if k.startswith('Fault')):
            return 0.0
        if reading.state is not None and reading.state not in d.operational_states:
            return 0.0
        return tau

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        """Send both torque frames [N m] (``hold``: the holding brake); never raises (failures are faults)."""
        drv = self.link.driver
        if drv is None:
            self.counts['not_sent'] += 1
            return
        if drv.send_torque(tau_r, tau_l, hold):
            with self._sent_lock:
                cmd = drv.last_command
                self._sent = (cmd[0], cmd[1], cmd[2]) if cmd is not None else (tau_r, tau_l, hold)
            self.last_sent = self.link.clock()
            self.counts['sent'] += 1
        else:
            self.counts['not_sent'] += 1


#: The wake-up topic of :class:`ExecutorWaker` (node-private, hidden): reliable, keep last 1, volatile.
WAKE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class ExecutorWaker:
    """Run ``callback`` in the node's executor soon, when called from any thread (coalesced).

    On rclpy's Python executors (single, multi-threaded) ``wake()`` hands the callback to
    ``executor.create_task`` (thread-safe there: a lock and the executor's guard condition).
    The experimental EventsExecutor has no guard conditions, and its ``create_task`` blocks
    when called from another thread while ``spin()`` runs; there the waker publishes an
    empty message on the node's hidden topic ``~/_can_wake``, whose subscription runs the
    callback (one local DDS hop). At most one wake-up is pending at a time; before the node
    is on an executor a wake-up is dropped (the node's timer polls anyway). The callback runs
    outside the node's callback groups: the node serialises it with its other callbacks
    itself (a lock, for the MultiThreadedExecutor).
    """

    def __init__(self, node: Any, callback: Callable[[], None]) -> None:
        """Wake ``callback`` on ``node``'s executor."""
        from std_msgs.msg import Empty

        self._node = node
        self._callback = callback
        self._lock = threading.Lock()
        self._pending = False
        self.closed = False
        self._msg = Empty()
        self._pub = node.create_publisher(Empty, '~/_can_wake', WAKE_QOS)
        self._sub = node.create_subscription(Empty, '~/_can_wake', lambda _msg: self._run(), WAKE_QOS)

    def __call__(self) -> None:
        """Ask for a run of the callback (any thread); no-op if one is pending or there is no executor."""
        import rclpy.executors

        with self._lock:
            if self._pending or self.closed:
                return
            self._pending = True
        try:
            ex = self._node.executor
            if ex is None:
                raise RuntimeError('node not on an executor')  # noqa: TRY301
            if isinstance(ex, rclpy.executors.Executor):
                ex.create_task(self._run)
            else:  # the EventsExecutor (C++)
                self._pub.publish(self._msg)
        except Exception:  # noqa: BLE001 - no executor (yet / any more): the timer polls
            with self._lock:
                self._pending = False

    def _run(self) -> None:
        with self._lock:
            self._pending = False
            if self.closed:
                return
        self._callback()


class CanAttachment:
    """The node side of a CAN source: woken by new readings, faults to /diagnostics.

    On a new reading or fault report, :meth:`service` (drain fault reports, retry opening
    the bus) and ``on_data()`` run under :attr:`lock`, which the node also takes in its
    other callbacks: with ``publish_from='receive'`` at once, in the thread that received
    the frame (the WalkerBus Notifier: rclpy publishers may be used from any thread);
    with ``'executor'`` in the node's executor after a wake-up (:class:`ExecutorWaker`).
    The node's timer calls :meth:`service` too.
    """

    def __init__(self, node: Any, diag: Diagnostics, link: DriveLink, on_data: Callable[[], None],
                 lock: threading.RLock | None = None, publish_from: str = 'receive') -> None:
        """Hook the link's wake-ups to the node; ``lock``: the node's callback lock."""
        if publish_from not in PUBLISH_FROM:
            msg = f'publish_from must be one of {", ".join(PUBLISH_FROM)}, got {publish_from!r}'
            raise ParameterError(msg)
        self.link = link
        self.board = FaultBoard(diag)
        #: Serialises the node's callbacks that touch the device side (MultiThreadedExecutor).
        self.lock = lock if lock is not None else threading.RLock()
        self._on_data = on_data
        self._closed = False
        #: Wake-ups in the receive thread that raised (e.g. publishing after the context shut down).
        self.receive_failures = 0
        self._waker: ExecutorWaker | None = None
        if publish_from == 'executor':
            self._waker = ExecutorWaker(node, self._woken)
            link.wake = self._waker
        else:
            link.wake = self._woken_here
        self.service()

    def _woken(self) -> None:
        with self.lock:
            if self._closed:
                return
            self.service()
            self._on_data()

    def _woken_here(self) -> None:
        """A wake-up in the receiving thread: never raises into the CAN layer (the first failure is logged)."""
        try:
            self._woken()
        except Exception as err:  # noqa: BLE001 - e.g. the context shut down under a late frame
            self.receive_failures += 1
            if self.receive_failures == 1:
                log.warning('CAN reading not handled in the receive thread (%s: %s); later failures are '
                            'only counted (receive_failures)', type(err).__name__, err)

    def close(self) -> None:
        """No more wake-ups; stop the link."""
        with self.lock:
            self._closed = True
        if self._waker is not None:
            self._waker.closed = True
        self.link.close()

    def service(self) -> None:
        """Retry opening the bus if due; turn the queued fault reports into statuses."""
        with self.lock:
            self.link.try_open()
            for fault in self.link.drain():
                self.board.apply(fault)

    def error_reason(self) -> str | None:
        """Why the link is not healthy (bus not open, ERROR conditions), or None."""
        drv = self.link.driver
        if drv is None:
            return 'CAN bus not open'
        bad = [f for f in drv.active_faults() if f.level >= Level.ERROR]
        if not bad:
            return None
        return 'CAN fault: ' + '; '.join(f'{f.source}/{f.kind}' + (f' {f.frame}' if f.frame else '') for f in bad)


class FaultBoard:
    """The CAN fault reports of a node as /diagnostics statuses ``can/<source>`` (level, reason, values)."""

    def __init__(self, diag: Diagnostics) -> None:
        """Statuses go to ``diag``."""
        self._diag = diag
        self._active: dict[str, dict[tuple[str, str], Fault]] = {}

    def apply(self, fault: Fault) -> None:
        """Record one report and update its source's status."""
        conds = self._active.setdefault(fault.source, {})
        key = (fault.kind, fault.frame)
        if fault.active:
            conds[key] = fault
        else:
            conds.pop(key, None)
        what = f'can/{fault.source}'
        if conds:
            worst = max(conds.values(), key=lambda f: int(f.level))
            text = '; '.join(f.message for f in conds.values())
            self._diag.set(what, _LEVELS.get(worst.level, ERROR), text,
                           {'kind': ','.join(k for k, _ in conds), 'frame': worst.frame, 'count': worst.count})
        else:
            self._diag.set(what, OK, fault.message, {'kind': fault.kind, 'frame': fault.frame})

    def active(self) -> list[Fault]:
        """The conditions in force, as last reported."""
        return [f for conds in self._active.values() for f in conds.values()]
