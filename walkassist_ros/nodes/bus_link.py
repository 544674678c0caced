"""A node's link to the walker's CAN bus, whatever the protocol on it: what the DBC and CiA 402 sides share.

:class:`BusLink` owns one python-can bus (opened from :class:`~walkassist_ros.can.bus.BusParams`,
or a ``can.BusABC`` handed in) and the protocol's backend on it, started by the subclass's
:meth:`BusLink._start`: the DBC's :class:`~walkassist_ros.can.driver.WalkerBus`
(:class:`~walkassist_ros.nodes.can_sources.CanLink`) or the CiA 402 master
(:class:`~walkassist_ros.nodes.cia402_drive.Cia402Link`). A bus that cannot be opened (``can0``
down, no remote server) is the fault ``bus/open`` (ERROR); the link retries every reopen period
[s] of wall time and clears it once the bus is open. Fault reports are queued for the node
(:meth:`BusLink.drain`, executor thread); ``wake`` (set by the node) is called from the receive
thread on every new valid reading and on every queued fault.

On a link, :class:`BusReader` keeps the newest valid reading per device
(:class:`LatestReadings`) for the node's ``read()``, and :class:`DriveBackend` is the two wheel
drives as wheel_drives uses them: feedback pairs in, torque commands out, counted. No rclpy here.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar
from typing import Protocol as TypingProtocol

import can

from walkassist_ros.can.bus import BusParams
from walkassist_ros.can.driver import BUS, Fault, Level, WheelReading
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT
from walkassist_ros.sim.devices import WheelSample

__all__ = ['Backend', 'BusLink', 'BusReader', 'DriveBackend', 'LatestReadings', 'OnUpdate']

#: ``on_update(device, reading)``: every reading of the backend, valid or not (receive thread).
OnUpdate = Callable[[str, Any], None]


class Backend(TypingProtocol):
    """What a link needs of the protocol's backend (WalkerBus, Cia402Master); all thread-safe."""

    def drain_faults(self) -> list[Fault]:
        """Every fault report since the previous call, oldest first."""
        ...

    def active_faults(self) -> list[Fault]:
        """The conditions in force."""
        ...

    def healthy(self) -> bool:
        """No ERROR condition active."""
        ...

    def send_torque(self, tau_r: float, tau_l: float, hold: bool = False) -> bool:
        """Send both drives' torques [N m] (``hold``: the holding brake); True if it went out."""
        ...

    def stop(self) -> None:
        """Stop receiving (and sending)."""
        ...


B = TypeVar('B', bound=Backend)


class BusLink(Generic[B]):
    """One node's bus and backend: opens, reopens, queues faults, wakes the node, stops. Thread-safe.

    ``bus`` handed in is used as is (and not shut down by :meth:`close`); else the bus is
    opened from ``bus_params``, retried every ``reopen_period`` s (wall) while that fails.
    ``clock`` [s] stamps the readings and times the timeouts and back-offs (the node's clock,
    or the simulation's in one process). Subclasses set up what :meth:`_start` needs before
    calling ``__init__``, which tries to open the bus at once.
    """

    def __init__(self, bus_params: BusParams, *, reopen_period: float = 1.0, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic, on_update: OnUpdate | None = None) -> None:
        """Try to open the bus and start the backend."""
        self.bus_params = bus_params
        self.reopen_period = reopen_period
        self.clock = clock
        #: Called (receive thread) on every new valid reading and queued fault; set by the node.
        self.wake: Callable[[], None] | None = None
        self._on_update = on_update
        self._given = bus
        self._bus: can.BusABC | None = None
        #: The running backend, None while the bus is not open.
        self.driver: B | None = None
        self._lock = threading.Lock()
        self._pending: list[Fault] = []
        self._next_open = -math.inf
        self._open_failed = False
        self._closed = False
        self.try_open()

    def _start(self, bus: can.BusABC) -> B:
        """The backend on the open ``bus``, reporting its readings to :meth:`_updated`."""
        raise NotImplementedError

    @property
    def is_open(self) -> bool:
        """The bus is open and the backend running."""
        return self.driver is not None

    def try_open(self) -> bool:
        """Open the bus and start the backend if not yet done and the retry is due; True if open."""
        if self.driver is not None or self._closed:
            return self.driver is not None
        wall = time.monotonic()
        if wall < self._next_open:
            return False
        self._next_open = wall + self.reopen_period
        try:
            bus = self._given if self._given is not None else self.bus_params.open()
        except CanLayerError as err:
            if not self._open_failed:
                self._open_failed = True
                self._queue(Fault(self.clock(), BUS, 'open', Level.ERROR, f'{err}; retrying every '
                                  f'{self.reopen_period:.3g} s', True))
            return False
        self._bus = bus
        self.driver = self._start(bus)
        if self._open_failed:
            self._open_failed = False
            b = self.bus_params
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
        """Take a backend's reading (on_update, receive thread) on, valid or not; wake the node if valid."""
        if self._on_update is not None:
            self._on_update(device, reading)
        if getattr(reading, 'valid', False):
            self._kick()

    def drain(self) -> list[Fault]:
        """Every fault report since the previous call (open failures, then the backend's), oldest first."""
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
        """Stop the backend; shut the bus down if this link opened it."""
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


class LatestReadings:
    """The newest valid reading per device, taken by the reader (thread-safe)."""

    def __init__(self) -> None:
        """No readings yet."""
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


class BusReader:
    """A device side on its own :class:`BusLink`; the subclass opens ``link`` with ``on_update=self._latest.put``."""

    link: BusLink[Any]

    def __init__(self) -> None:
        """No readings yet; the subclass opens the link."""
        self._latest = LatestReadings()

    def close(self) -> None:
        """Stop receiving (and shut the bus down if the link opened it)."""
        self.link.close()


class DriveBackend(BusReader):
    """The wheel drives on the bus as wheel_drives uses them, whatever the protocol (``drives.protocol``).

    A :class:`~walkassist_ros.nodes.sources.WheelDrive` (``read()`` a feedback pair,
    ``command()`` torques or the hold) with its command cycle [s] (the node's cyclic
    repeats), its link (faults, wake-ups) and counters. Subclasses open the link, set
    ``cycle`` and say the effort: :class:`~walkassist_ros.nodes.can_sources.CanWheelDrive`
    (DBC) and :class:`~walkassist_ros.nodes.cia402_drive.Cia402WheelDrive` (CiA 402).
    """

    #: The command cycle [s].
    cycle: float

    def __init__(self) -> None:
        """Nothing sent yet."""
        super().__init__()
        #: Time [s, link clock] of the last command that went out, -inf before.
        self.last_sent = -math.inf
        #: Commands handed to the bus / not (bus not open, send failure, back-off, a drive not brought up).
        self.counts = {'sent': 0, 'not_sent': 0}

    def read(self) -> WheelSample | None:
        """Both wheels' newest valid feedback (position rad, velocity rad/s, effort N m) once both are new."""
        got = self._latest.take(DRIVE_RIGHT, DRIVE_LEFT)
        if got is None:
            return None
        r, l = got  # noqa: E741
        return WheelSample(max(r.stamp, l.stamp), (r.position, l.position), (r.velocity, l.velocity),
                           self._effort(r, l))

    def _effort(self, right: WheelReading, left: WheelReading) -> tuple[float, float]:
        """The torques [N m] the drives apply (right, left)."""
        raise NotImplementedError

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        """Send both drives' torques [N m] (``hold``: the holding brake); never raises (failures are faults)."""
        drv = self.link.driver
        if drv is None or not drv.send_torque(tau_r, tau_l, hold):
            self.counts['not_sent'] += 1
            return
        self._sent(drv, tau_r, tau_l, hold)
        self.last_sent = self.link.clock()
        self.counts['sent'] += 1

    def _sent(self, driver: Any, tau_r: float, tau_l: float, hold: bool) -> None:
        """A command went out on ``driver`` (the backend); nothing to do by default."""
