"""A driver and an emulator on one virtual channel, stepped by a hand-set clock (shared by the CAN tests)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from walkassist_ros.can.driver import WalkerBus
from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.emulator import Command, WalkerEmulator
from walkassist_ros.can.faults import Fault
from walkassist_ros.can.protocol import Protocol


class FakeClock:
    """A clock the test sets by hand [s]."""

    def __init__(self, t: float = 100.0) -> None:
        """Start at ``t``."""
        self.t = t

    def __call__(self) -> float:
        """The current time."""
        return self.t

    def advance(self, dt: float) -> float:
        """Move on by ``dt`` and return the new time."""
        self.t += dt
        return self.t


def wait_for(pred: Callable[[], bool], timeout: float = 3.0) -> bool:
    """Poll ``pred`` until true or ``timeout`` s of wall time passed."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.001)
    return pred()


@dataclass
class Sim:
    """The simulated values the emulator reports: wheel (angle rad, speed rad/s), force N, specific force m/s^2."""

    right: tuple[float, float] = (0.0, 0.0)
    left: tuple[float, float] = (0.0, 0.0)
    force: float = 0.0
    acc: tuple[float, float, float] = (0.0, 0.0, 9.81)
    commands: list[Command] = field(default_factory=list)


class Rig:
    """WalkerBus on bus a, WalkerEmulator on bus b, one FakeClock; :meth:`run` steps both.

    With ``keepalive`` the rig commands the drives as wheel_drives does: the latest command
    (initially zero torque with the holding brake) again once per DBC command cycle, so that
    the drives' watchdog stays clear unless a test stops the commands.
    """

    def __init__(self, a: can.BusABC, b: can.BusABC, protocol: Protocol, clock: FakeClock,
                 config: DriverConfig | None = None, *, keepalive: bool = True) -> None:
        """Build both sides; the driver's monitor thread is off (the rig calls check())."""
        self.sim = Sim()
        self.clock = clock
        self.keepalive = keepalive
        #: The command the keepalive repeats: (tau_r, tau_l, hold).
        self.held: tuple[float, float, bool] = (0.0, 0.0, True)
        self._last_tx = -math.inf
        self._cycle = protocol.frame(protocol.layout.drive('drive_right').command).cycle_time or 0.01
        self.reports: list[Fault] = []
        cfg = config or DriverConfig(monitor_period=None)
        self.driver = WalkerBus(a, protocol, cfg, clock=clock, on_fault=self.reports.append)
        self.emu = WalkerEmulator(b, protocol, wheels=lambda: (self.sim.right, self.sim.left),
                                  force=lambda: self.sim.force, specific_force=lambda: self.sim.acc,
                                  on_command=self.sim.commands.append, clock=clock)

    def step(self, dt: float = 0.001) -> None:
        """Advance the clock, let the emulator send what is due, wait until the driver has it, check."""
        self.clock.advance(dt)
        if self.keepalive and self.clock.t - self._last_tx >= self._cycle - 1e-9:
            self._send(*self.held)
        before = self.driver.stats['rx']
        n = self.emu.tick(self.clock.t)
        assert wait_for(lambda: self.driver.stats['rx'] >= before + n), 'driver did not receive the frames'
        self.driver.check()

    def run(self, duration: float, dt: float = 0.001) -> None:
        """Step for ``duration`` s."""
        for _ in range(max(1, round(duration / dt))):
            self.step(dt)

    def command(self, tau_r: float, tau_l: float, hold: bool = False) -> bool:
        """send_torque (the keepalive repeats it) and wait until the emulator has both frames if they went out."""
        self.held = (tau_r, tau_l, hold)
        return self._send(tau_r, tau_l, hold)

    def _send(self, tau_r: float, tau_l: float, hold: bool) -> bool:
        before = self.emu.stats['rx_commands']
        ok = self.driver.send_torque(tau_r, tau_l, hold)
        self._last_tx = self.clock.t
        if ok:
            assert wait_for(lambda: self.emu.stats['rx_commands'] >= before + 2), 'emulator missed the command'
        return ok

    def kinds(self, active: bool | None = True) -> list[tuple[str, str]]:
        """(source, kind) of the reports so far (only raised ones, only cleared ones, or all)."""
        return [(f.source, f.kind) for f in self.reports if active is None or f.active == active]

    def close(self) -> None:
        """Stop both sides."""
        self.driver.stop()
        self.emu.stop()


def finite(*xs: float) -> bool:
    """All finite."""
    return all(math.isfinite(x) for x in xs)
