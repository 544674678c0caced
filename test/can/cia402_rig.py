"""A CiA 402 master and two emulated drives on one virtual channel, on the wall clock (shared by the CiA 402 tests).

The rig plays wheel_drives's part: a thread hands the master the command (torques or the
hold) once per SYNC period, as the node's cyclic stream does. Tests wait for outcomes with
generous wall-clock bounds and assert on what happened, never on how fast.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Any, Self

import can
from can_rig import wait_for

from walkassist_ros.can.cia402 import Cia402Master
from walkassist_ros.can.cia402_config import Cia402Config
from walkassist_ros.can.cia402_emulator import Cia402Emulator
from walkassist_ros.can.cia402_profile import State
from walkassist_ros.can.emulated_drive import Cia402Command
from walkassist_ros.can.faults import Fault, Level

__all__ = ['Rig', 'wait_for']


class Rig:
    """Master (controller side bus) and emulator (device side bus); see the module doc."""

    def __init__(self, buses: tuple[can.BusABC, can.BusABC], config: Cia402Config | None = None, *,
                 start_master: bool = True, emulator: dict[str, Any] | None = None,
                 before_start: Callable[[Cia402Emulator], None] | None = None) -> None:
        """Build the emulator (ticking on its own thread), then the master; start commanding."""
        self.config = config or Cia402Config()
        self.wheels = [(0.0, 0.0), (0.0, 0.0)]
        self.commands: list[Cia402Command] = []
        self.faults: list[Fault] = []
        self.updates: list[tuple[str, Any]] = []
        self.torques = (0.0, 0.0)
        self.hold = False
        self.commanding = True
        self._lock = threading.Lock()
        kw = {'node_ids': self.config.node_ids, 'units': self.config.units, 'directions': self.config.directions,
              'master_id': self.config.master_id, **(emulator or {})}
        self.emu = Cia402Emulator(buses[1], wheels=lambda: tuple(self.wheels), on_command=self.commands.append, **kw)
        if before_start is not None:
            before_start(self.emu)
        self.emu.start(0.002)
        self.master = Cia402Master(buses[0], self.config, on_fault=self.faults.append,
                                   on_update=lambda d, r: self.updates.append((d, r)), start=start_master)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._command_loop, daemon=True)
        self._thread.start()

    def _command_loop(self) -> None:
        while not self._stop.wait(self.config.sync_period):
            if self.commanding:
                self.master.send_torque(*self.torques, hold=self.hold)

    def states(self) -> tuple[State | None, State | None]:
        """Both drives' states as the master sees them."""
        return self.master.axis_state('drive_right'), self.master.axis_state('drive_left')

    def enabled(self) -> bool:
        """Both drives in Operation Enabled (master's view) and the emulator agrees."""
        return self.master.operation_enabled() and all(
            d.state == State.OPERATION_ENABLED for d in self.emu.drives.values())

    def active(self, source: str, kind: str) -> Fault | None:
        """The active condition (source, kind), or None."""
        for f in self.master.active_faults():
            if f.source == source and f.kind == kind:
                return f
        return None

    def errors(self) -> list[Fault]:
        """Active ERROR conditions."""
        return [f for f in self.master.active_faults() if f.level >= Level.ERROR]

    def stop(self) -> None:
        """Stop commanding, the master and the emulator."""
        self._stop.set()
        self._thread.join(1.0)
        self.master.stop()
        self.emu.stop()

    def __enter__(self) -> Self:
        """Context manager."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop."""
        self.stop()


def fast(**changes: Any) -> Cia402Config:
    """The default configuration with ``changes`` (short back-offs for recovery tests)."""
    return dataclasses.replace(Cia402Config(backoff_initial=0.02, backoff_max=0.2), **changes)


def settle(pred: Callable[[], bool], timeout: float = 5.0) -> bool:
    """:func:`wait_for` with the CiA 402 tests' bound."""
    return wait_for(pred, timeout)
