"""Two emulated CiA 402 wheel drives on a CAN bus, for the tests and the mock walker (``walk --hardware cia402``).

The bus side of the drives of :mod:`walkassist_ros.can.emulated_drive`: one
``canopen.Network`` on the caller's bus, received through a ``can.Notifier``;
NMT, SYNC, RPDOs and the master's heartbeat are handed to the drives as they
arrive, on the receive thread. Heartbeats and the master watch run in
:meth:`Cia402Emulator.tick` with the caller's clock (the mock's simulated time), or
from a thread of its own (:meth:`Cia402Emulator.start`, wall clock). The wheel
model (``wheels`` callback: (angle rad, speed rad/s) per wheel) is sampled on
every SYNC; :meth:`Cia402Emulator.applied` gives the wheel torques [N m].
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Self

import can
import canopen

from walkassist_ros.can.cia402_profile import Units, default_eds
from walkassist_ros.can.emulated_drive import Cia402Command, DriveFaults, EmulatedDrive
from walkassist_ros.can.emulator import AppliedTorques, WheelsFn
from walkassist_ros.can.errors import CanLayerInitializationError
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT, DRIVES
from walkassist_ros.can.worker import BusWorker

#: The emulator, and the types of its callbacks and fault injection (defined in emulated_drive).
__all__ = ['Cia402Command', 'Cia402Emulator', 'DriveFaults', 'EmulatedDrive']

log = logging.getLogger(__name__)


class Cia402Emulator(BusWorker):
    """Both wheel drives on ``bus`` (see the module doc); the bus stays the caller's.

    ``on_command(cmd)`` gets every RPDO a drive accepted (:class:`Cia402Command`),
    ``on_sync(device, sent, syncs)`` every SYNC (``sent``: the drive's TPDOs went out);
    both on the receive thread. ``listen=False``: no Notifier (the caller feeds
    :meth:`receive`).
    """

    def __init__(self, bus: can.BusABC, *, wheels: WheelsFn, node_ids: tuple[int, int] = (1, 2),
                 eds: str | Path | None = None, units: Units | None = None, directions: tuple[int, int] = (1, 1),
                 rated_torque: int = 100, supported_modes: int = 0x208, device_type: int = 0x00020192,
                 position_offsets: tuple[int, int] = (0, 0), master_id: int = 127,
                 on_command: Callable[[Cia402Command], None] | None = None,
                 on_sync: Callable[[str, bool, int], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, listen: bool = True,
                 devices: tuple[str, ...] = DRIVES) -> None:
        """Put the drives on the bus (pre-operational after their boot-up, which goes out at once)."""
        if not (isinstance(rated_torque, int) and rated_torque > 0):
            msg = f'emulated rated torque must be a positive integer in mN m, got {rated_torque!r}'
            raise CanLayerInitializationError(msg)
        self.bus = bus
        self.wheels_fn = wheels
        self.on_command = on_command
        self.on_sync = on_sync
        self.clock = clock
        self.units = units or Units()
        self.network = canopen.Network(bus)
        self.faults: dict[str, DriveFaults] = {d: DriveFaults() for d in DRIVES}
        self.drives: dict[str, EmulatedDrive] = {}
        path = Path(eds) if eds is not None else default_eds()
        for i, dev in enumerate(DRIVES):
            if dev not in devices:
                continue
            self.drives[dev] = EmulatedDrive(
                dev, node_ids[i], self.network, path, units=self.units, direction=directions[i],
                rated_torque=rated_torque, supported_modes=supported_modes, device_type=device_type,
                position_offset=position_offsets[i], master_id=master_id, faults=self.faults[dev])
        self.network.subscribe(0x000, self._on_nmt)
        self.network.subscribe(0x080, self._on_sync)
        self.network.subscribe(0x700 + master_id, self._on_master_heartbeat)
        for drv in self.drives.values():
            self.network.subscribe(0x200 + drv.node_id, self._rpdo_handler(drv))
        self._init_worker()
        if listen:
            self._listen(self.network.listeners, self.network)
        for drv in self.drives.values():
            drv._send(0x700 + drv.node_id, b'\x00')  # noqa: SLF001 - boot-up

    def receive(self, msg: can.Message) -> None:
        """Hand a frame to the drives (with ``listen=False``)."""
        if not msg.is_error_frame:
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) >= 2:
            for drv in self.drives.values():
                drv.on_nmt(data[0], data[1])

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        try:
            wheels = self.wheels_fn()
        except Exception:  # noqa: BLE001 - a broken source: the wheels stand
            wheels = ((0.0, 0.0), (0.0, 0.0))
        for i, dev in enumerate(DRIVES):
            drv = self.drives.get(dev)
            if drv is None:
                continue
            angle, speed = wheels[i]
            if not (math.isfinite(angle) and math.isfinite(speed)):
                angle, speed = drv.wheel[0], 0.0
            try:
                sent = drv.on_sync((angle, speed))
            except Exception:
                log.exception('emulated %s: SYNC failed', dev)
                sent = False
            if self.on_sync is not None:
                self.on_sync(dev, sent, drv.syncs)

    def _rpdo_handler(self, drv: EmulatedDrive) -> Callable[[int, bytearray, float], None]:
        def handle(can_id: int, data: bytearray, timestamp: float) -> None:
            try:
                cmd = drv.on_rpdo(bytes(data), self.clock())
            except Exception:
                log.exception('emulated %s: RPDO failed', drv.device)
                return
            if cmd is not None and self.on_command is not None:
                self.on_command(Cia402Command(cmd.device, cmd.torque, cmd.hold, cmd.time, cmd.sync, float(timestamp)))
        return handle

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        now = self.clock()
        for drv in self.drives.values():
            drv.on_master_heartbeat(now)

    def tick(self, now: float | None = None) -> None:
        """Heartbeats and the master watch at ``now`` (the caller's clock)."""
        t = self.clock() if now is None else now
        for drv in self.drives.values():
            drv.tick(t)

    def start(self, period: float = 0.005) -> Self:
        """Tick from a thread of its own every ``period`` s (wall clock; tests)."""
        self._start_ticking(self.tick, period, 'Cia402Emulator')
        return self

    def applied(self, now: float | None = None) -> AppliedTorques:
        """The wheel torques [N m] and brakes now (the brake in every state but Operation Enabled)."""
        out = {}
        for dev in DRIVES:
            drv = self.drives.get(dev)
            out[dev] = drv.applied() if drv is not None else (0.0, True, False)
        (tr, hr, wr), (tl, hl, wl) = out[DRIVE_RIGHT], out[DRIVE_LEFT]
        return AppliedTorques(tr, tl, hr, hl, wr, wl)

    def drive(self, device: str) -> EmulatedDrive:
        """One drive."""
        return self.drives[device]
