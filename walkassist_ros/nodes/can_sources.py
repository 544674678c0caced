"""The DBC sources of wheel_drives, force_sensor and slope_sensor: the walker's bus decoded by its DBC.

Each node that runs with parameter ``source: can`` owns one :class:`CanLink` (a
:class:`~walkassist_ros.nodes.bus_link.BusLink`): a python-can bus (opened from the node's
``bus.*`` parameters, :mod:`walkassist_ros.nodes.bus_params`, or a ``can.BusABC`` handed to the
node's constructor) with a :class:`~walkassist_ros.can.driver.WalkerBus` on it that receives
through a ``can.Notifier`` and watches only the node's own devices. On top of the link:

- :class:`CanWheelDrive` (a :class:`~walkassist_ros.nodes.bus_link.DriveBackend`):
  ``read()`` gives a :class:`WheelSample` once *both* drives delivered a valid
  feedback frame since the previous read (stamp: the later receive time; effort: the
  torque the drive applies, zero while it reports that it applies none);
  ``command()`` sends the two torque frames (``WalkerBus.send_torque``: hold means zero torque).
- :class:`CanForceSource`, :class:`CanImuSource`: the newest valid HandleForce /
  SlopeSensor reading since the previous read.

Only readings that passed every check of the CAN layer (checksum, length,
counter, DBC range, fault bits, no bus-off, the device not in a fault's back-off)
are ever returned, so nothing invalid can reach a topic. The node side (wake-ups,
faults to /diagnostics) is :mod:`walkassist_ros.nodes.bus_attachment`. No rclpy here.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import can

from walkassist_ros.can.driver import ForceReading, SlopeReading, WalkerBus, WheelReading
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT, DRIVES, FORCE, SLOPE, Protocol
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.bus_link import BusLink, BusReader, DriveBackend, OnUpdate
from walkassist_ros.nodes.bus_params import CanSettings
from walkassist_ros.sim.devices import ForceSample, ImuSample

__all__ = ['CanForceSource', 'CanImuSource', 'CanLink', 'CanWheelDrive', 'command_cycle']


def command_cycle(protocol: Protocol) -> float:
    """Cycle time [s] of the drives' torque command frames in the DBC (0.01 s in the shipped file)."""
    lay = protocol.layout
    cycles = [protocol.frame(lay.drive(d).command).cycle_time for d in DRIVES]
    return min((c for c in cycles if c), default=0.01)


class CanLink(BusLink[WalkerBus]):
    """One node's bus and WalkerBus (its own devices only, ``settings.driver.devices``); see BusLink.

    The bus is ``settings.bus``, retried every ``settings.reopen_period`` s (wall) while it
    cannot be opened.
    """

    def __init__(self, settings: CanSettings, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic, on_update: OnUpdate | None = None) -> None:
        """Load the DBC (ParameterError if it is bad) and try to open the bus at once."""
        self.settings = settings
        try:
            self.protocol = Protocol.load(settings.dbc)
        except CanLayerError as err:
            msg = f'parameter bus.dbc: {err}'
            raise ParameterError(msg) from err
        super().__init__(settings.bus, reopen_period=settings.reopen_period, bus=bus, clock=clock,
                         on_update=on_update)

    def _start(self, bus: can.BusABC) -> WalkerBus:
        return WalkerBus(bus, self.protocol, self.settings.driver, clock=self.clock, on_update=self._updated)


def _own_link(settings: CanSettings, devices: tuple[str, ...], bus: can.BusABC | None,
              clock: Callable[[], float], on_update: OnUpdate) -> CanLink:
    """A CanLink that watches only ``devices``."""
    own = dataclasses.replace(settings, driver=dataclasses.replace(settings.driver, devices=devices))
    return CanLink(own, bus=bus, clock=clock, on_update=on_update)


S = TypeVar('S')


class _CanSource(BusReader, Generic[S]):
    """A sensor on its own :class:`CanLink` watching its one device: the newest valid reading as a sample."""

    device: str

    def __init__(self, settings: CanSettings, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.link = _own_link(settings, (self.device,), bus, clock, self._latest.put)

    def _sample(self, reading: Any) -> S:
        raise NotImplementedError

    def read(self) -> S | None:
        """The sample of the newest valid reading since the previous call (stamp: receive time [s]), or None."""
        got = self._latest.take(self.device)
        return None if got is None else self._sample(got[0])


class CanForceSource(_CanSource[ForceSample]):
    """The handle force sensor on the bus (HandleForce frames) as a ForceSource: force [N]."""

    device = FORCE

    def _sample(self, reading: ForceReading) -> ForceSample:
        return ForceSample(reading.stamp, reading.force)


class CanImuSource(_CanSource[ImuSample]):
    """The slope sensor on the bus (SlopeSensor frames: specific force [m/s^2], no gyro) as an ImuSource."""

    device = SLOPE

    def _sample(self, reading: SlopeReading) -> ImuSample:
        return ImuSample(reading.stamp, (reading.ax, reading.ay, reading.az), None)


class CanWheelDrive(DriveBackend):
    """The two wheel drives on the bus as a WheelDrive: feedback pairs in, torque frames out."""

    link: CanLink

    def __init__(self, settings: CanSettings, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """See :class:`CanLink`."""
        super().__init__()
        self.link = _own_link(settings, DRIVES, bus, clock, self._latest.put)
        self.cycle = command_cycle(self.link.protocol)
        self._sent_lock = threading.Lock()
        self._last = (0.0, 0.0, True)

    def _effort(self, right: WheelReading, left: WheelReading) -> tuple[float, float]:
        with self._sent_lock:
            tau_r, tau_l, hold = self._last
        return self._applied(DRIVE_RIGHT, right, tau_r, hold), self._applied(DRIVE_LEFT, left, tau_l, hold)

    def _applied(self, device: str, reading: WheelReading, tau: float, hold: bool) -> float:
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

    def _sent(self, driver: WalkerBus, tau_r: float, tau_l: float, hold: bool) -> None:
        """Keep what went out (the driver's last command, as sent) for the effort of the next feedback."""
        with self._sent_lock:
            cmd = driver.last_command
            self._last = (cmd[0], cmd[1], cmd[2]) if cmd is not None else (tau_r, tau_l, hold)
