"""mock_hardware on the CAN bus (``interface: bus`` or ``cia402``): the emulated drives and sensors, the exchange.

The emulators (:class:`~walkassist_ros.can.emulator.WalkerEmulator`, and for ``cia402``
:class:`~walkassist_ros.can.cia402_emulator.Cia402Emulator`) read the samples the mock
hands them and answer on the bus; their receive threads take the commands. In lock-step
the mock awaits, after each feedback exchange (a SYNC with CiA 402), both drives' answers:
:class:`MockBus` keeps that state under its own lock and wakes the executor once both came.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can
from rclpy.node import Node

from walkassist_ros.can.cia402_emulator import Cia402Emulator
from walkassist_ros.can.emulator import AppliedTorques, Command, EmulatorFaults, WalkerEmulator
from walkassist_ros.can.error_frames import error_frame
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.protocol import DEVICES, DRIVES, FORCE, SLOPE, Protocol
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.bus_attachment import ExecutorWaker
from walkassist_ros.nodes.bus_params import can_settings
from walkassist_ros.nodes.cia402_drive import cia402_config
from walkassist_ros.nodes.mock_params import fault_window
from walkassist_ros.sim.bus_faults import SendTap, can_fault_now, compose_faults, feedback_intact
from walkassist_ros.sim.devices import ForceSample, ImuSample, Sample, WheelSample
from walkassist_ros.sim.walker import SimulatedWalker

__all__ = ['MockBus']


class MockBus:
    """The bus side of the mock: emulated devices on a python-can bus, bus faults, the lock-step exchange.

    ``values()``: the mock's parameter values now (bus.*, drives.*, faults.can.*, command_timeout [s]);
    ``bus``: a bus to answer on instead of opening one from bus.* (it stays the caller's);
    ``injected``: the bus faults set by hand, merged each tick; ``on_answer``: runs on the
    executor once both drives answered an awaited exchange. Raises ParameterError (naming the
    parameter) for a bad DBC or EDS, or when the bus cannot be opened.
    """

    def __init__(self, node: Node, values: Callable[[], Mapping[str, Any]], bus: can.BusABC | None,
                 walker: SimulatedWalker, injected: EmulatorFaults, on_answer: Callable[[], None], *,
                 lock_step: bool, real_time: bool) -> None:
        """Open the bus (or take ``bus``) and put the emulated drives and sensors on it."""
        self._values = values
        self._walker = walker
        self._injected = injected
        self._log = node.get_logger()
        self._lock_step = lock_step
        self._real_time = real_time
        self._answer_lock = threading.Lock()
        self._answered: set[str] = set()
        #: An exchange is awaited (its answers not all in yet, or not taken by the tick).
        self.waiting = False
        self._bus_answered = False
        #: Wall time [s, time.monotonic] since the exchange is awaited.
        self.await_since = 0.0
        self._commands = 0
        self._expect_sync: int | None = None
        #: Cleared when a SYNC is awaited, set once that tick's samples are out: the drives sample them.
        self._samples_ready = threading.Event()
        self._samples_ready.set()
        self._latest: dict[str, Sample] = {}
        self._bus_off = False
        #: The CiA 402 drives (interface ``cia402``), else None.
        self.drives402: Cia402Emulator | None = None
        v = values()
        settings = can_settings(v, DEVICES)
        try:
            link_protocol = Protocol.load(settings.dbc)
        except CanLayerError as err:
            msg = f'parameter bus.dbc: {err}'
            raise ParameterError(msg) from err
        try:
            self._bus = bus if bus is not None else settings.bus.open()
        except CanLayerError as err:
            msg = f'mock_hardware cannot open its bus: {err}'
            raise ParameterError(msg) from err
        self._own_bus = bus is None
        self._protocol = link_protocol
        cia402 = v['interface'] == 'cia402'
        #: The emulated drives (DBC) and sensors.
        self.emulator = WalkerEmulator(
            self._bus, link_protocol, wheels=self._emu_wheels, force=self._emu_force,
            specific_force=self._emu_accel, on_command=self._on_bus_command, clock=lambda: walker.stamp,
            watchdog=float(v['command_timeout']), counts_per_rev=int(v['bus.counts_per_rev']),
            devices=(FORCE, SLOPE) if cia402 else DEVICES, listen=not cia402)
        if cia402:
            self._setup_cia402(v)
        # the emulator's Notifier reads the bus itself; its sends go through a tap that notes the ids
        self._sent_ids: set[int] = set()
        self.emulator.bus = SendTap(self._bus, self._sent_ids)
        lay = link_protocol.layout
        self._feedback_ids = {link_protocol.frame(lay.drive(d).feedback).frame_id for d in DRIVES}
        self._wake = ExecutorWaker(node, on_answer)

    def _setup_cia402(self, values: Mapping[str, Any]) -> None:
        """The drives as CiA 402 drives on the same bus (their receive thread reads it for both emulators)."""
        cfg = cia402_config(values, rpdo_deadline=0.1)
        walker = self._walker
        try:
            self.drives402 = Cia402Emulator(
                self._bus, wheels=self._emu_wheels, node_ids=cfg.node_ids, eds=cfg.eds, units=cfg.units,
                directions=cfg.directions, rated_torque=int(values['drives.rated_torque']), master_id=cfg.master_id,
                on_command=self._on_402_command, on_sync=self._on_402_sync, clock=lambda: walker.stamp)
        except CanLayerError as err:
            msg = f'parameter drives.eds: {err}'
            raise ParameterError(msg) from err
        self._sync_period = cfg.sync_period

    # -- the mock's side ------------------------------------------------------------------------
    @property
    def commands(self) -> int:
        """Valid commands the drives took so far."""
        with self._answer_lock:
            return self._commands

    def exchange(self) -> tuple[bool, bool]:
        """(an exchange is awaited, both drives answered it)."""
        with self._answer_lock:
            return self.waiting, self._bus_answered

    def stop_waiting(self) -> None:
        """Give up the awaited exchange (timed out)."""
        with self._answer_lock:
            self.waiting = False

    def take_answer(self) -> bool:
        """Whether both drives answered the awaited exchange; if so it is no longer awaited."""
        with self._answer_lock:
            if not self._bus_answered:
                return False
            self._bus_answered = False
            self.waiting = False
        return True

    def applied(self) -> AppliedTorques:
        """What the emulated drives apply now (DBC or CiA 402): torques [N m], holds, watchdogs."""
        if self.drives402 is not None:
            return self.drives402.applied(self._walker.stamp)
        return self.emulator.applied(self._walker.stamp)

    def before_tick(self, stamp: float) -> None:
        """Before the walker integrates to ``stamp`` [s]: the drives' torques into it; with CiA 402 arm a SYNC."""
        a = self.applied()
        self._walker.set_drive(a.tau_r, a.tau_l, a.hold_r, a.hold_l)
        if self.drives402 is not None:
            self._arm_exchange(stamp)

    def fault_now(self) -> tuple[str, tuple[str, ...]] | None:
        """The ``faults.can.*`` fault acting at the current walk time: (kind, devices), or None."""
        p = self._values()
        return can_fault_now(p['faults.can.kind'], p['faults.can.device'], fault_window(p, 'can', True),
                             self._walker.t)

    def set_watchdog(self, timeout: float) -> None:
        """The drives' command timeout [s] (parameter command_timeout)."""
        self.emulator.watchdog = timeout

    def emit(self, samples: list[tuple[str, Sample]], stamp: float) -> int:
        """Hand the samples to the emulator and send what is due at ``stamp`` [s]; the number of frames sent."""
        emitted = set()
        for topic, sample in samples:
            self._latest[topic] = sample
            emitted.add(topic)
        fault = self.fault_now()
        faults = compose_faults(self._injected, emitted, fault, self._protocol)
        self.emulator.faults = faults
        bus_off = fault is not None and fault[0] == 'bus_off'
        try:
            if bus_off:
                self._bus.send(error_frame(bus_off=True))
            elif self._bus_off:
                self._bus.send(error_frame(restarted=True, active=True))
        except Exception as exc:  # noqa: BLE001 - the mock keeps going
            self._log.debug(f'error frame not sent: {exc}')
        self._bus_off = bus_off
        dt = self._walker.dt
        if self.drives402 is not None:
            self._samples_ready.set()
            self.emulator.tick(stamp + 0.25 * dt)  # the sensors
            self.drives402.tick(stamp)  # heartbeats, the drives' watch of the master
            with self._answer_lock:
                return 1 if self.waiting else 0
        wait = self._lock_step and not self._real_time and feedback_intact(faults, self._protocol)
        with self._answer_lock:
            self._answered = set()
            self._bus_answered = False
            self.waiting = False
        self._sent_ids.clear()
        # a quarter tick late: the DBC cycles fall on the tick grid despite rounding
        sent = self.emulator.tick(stamp + 0.25 * dt)
        if wait and self._feedback_ids <= self._sent_ids:
            self.await_since = time.monotonic()
            with self._answer_lock:
                self.waiting = True
        return sent

    def close(self) -> None:
        """Stop the emulators, and shut the bus down if this opened it."""
        self._wake.closed = True
        self.emulator.stop()
        if self.drives402 is not None:
            self.drives402.stop()
        if self._own_bus:
            try:
                self._bus.shutdown()
            except Exception:  # noqa: BLE001, S110 - best effort at shutdown
                pass

    # -- the emulators' side (their threads) ----------------------------------------------------
    def _arm_exchange(self, stamp: float) -> None:
        """Before the clock reaches ``stamp`` [s]: if a SYNC falls there, await it and both drives' answers."""
        k = stamp / self._sync_period
        if abs(k - round(k)) > 1e-6 or not self._lock_step or self._real_time:
            return
        assert self.drives402 is not None
        with self._answer_lock:
            self._expect_sync = self.drives402.drive(DRIVES[0]).syncs + 1
            self._samples_ready.clear()
            self._answered = set()
            self._bus_answered = False
            self.waiting = True
            self.await_since = time.monotonic()

    def _answer_402(self, device: str) -> None:
        """A drive answered the awaited SYNC (an RPDO after it, or nothing to answer): once both did, wake."""
        with self._answer_lock:
            self._answered.add(device)
            done = self.waiting and not self._bus_answered and all(d in self._answered for d in DRIVES)
            if done:
                self._bus_answered = True
        if done:
            self._wake()

    def _on_402_sync(self, device: str, sent: bool, syncs: int) -> None:
        """A drive took a SYNC (receive thread); one that sent no TPDOs has nothing to be answered."""
        expect = self._expect_sync
        if not sent and expect is not None and syncs >= expect:
            self._answer_402(device)

    def _on_402_command(self, cmd: Any) -> None:
        """A drive accepted an RPDO (receive thread)."""
        with self._answer_lock:
            self._commands += 1
        expect = self._expect_sync
        if expect is not None and cmd.sync >= expect:
            self._answer_402(cmd.device)

    def _on_bus_command(self, cmd: Command) -> None:
        """A drive got a valid command (emulator's Notifier thread): the lock-step answer once both did."""
        with self._answer_lock:
            self._commands += 1
            self._answered.add(cmd.device)
            done = self.waiting and not self._bus_answered and all(d in self._answered for d in DRIVES)
            if done:
                self._bus_answered = True
        if done:
            self._wake()

    def _emu_wheels(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The wheels' (position [rad], speed [rad/s]) of the latest sample, right then left (NaN: none)."""
        if self.drives402 is not None:
            self._samples_ready.wait(1.0)  # a SYNC at this tick's instant samples this tick's wheels
        s = self._latest.get(topics.WHEEL_STATES)
        if not isinstance(s, WheelSample):
            return (math.nan, math.nan), (math.nan, math.nan)
        return (s.position[0], s.velocity[0]), (s.position[1], s.velocity[1])

    def _emu_force(self) -> float:
        """The handle force [N] of the latest sample (NaN: none)."""
        s = self._latest.get(topics.USER_FORCE)
        return s.force if isinstance(s, ForceSample) else math.nan

    def _emu_accel(self) -> tuple[float, float, float]:
        """The specific force [m/s^2] of the latest imu sample (NaN: none)."""
        s = self._latest.get(topics.IMU)
        return s.accel if isinstance(s, ImuSample) else (math.nan, math.nan, math.nan)
