"""Tests of the device emulator: cycle rates, the drives' watchdog, commands, sensor faults, a closed loop."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator

import can
import pytest
from can_rig import FakeClock, Rig, wait_for

from walkassist_ros.can.driver import WalkerBus
from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.emulator import Command, WalkerEmulator
from walkassist_ros.can.errors import CanLayerInitializationError
from walkassist_ros.can.protocol import Protocol
from walkassist_ros.control.params import RobotParams
from walkassist_ros.control.terrain import FlatGround
from walkassist_ros.sim.plant import Plant, PlantState


@pytest.fixture
def rig(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol, clock: FakeClock) -> Iterator[Rig]:
    """Driver and emulator on the test's channel; the rig commands the drives only when a test does."""
    r = Rig(*bus_pair, protocol, clock, keepalive=False)
    yield r
    r.close()


def test_frames_at_their_dbc_cycle_times(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol,
                                         clock: FakeClock) -> None:
    """Over 1 s of ticks every 1 ms: 100 frames of each 10 ms frame, 10 heartbeats (100 ms)."""
    a, b = bus_pair
    emu = WalkerEmulator(b, protocol, wheels=lambda: ((0.0, 0.0), (0.0, 0.0)), force=lambda: 0.0,
                         specific_force=lambda: (0.0, 0.0, 9.81), clock=clock, listen=False)
    sent = 0
    for _ in range(1000):
        sent += emu.tick(clock.advance(0.001))
    counts: Counter[int] = Counter()
    for _ in range(sent):
        msg = a.recv(1.0)
        assert msg is not None
        counts[msg.arbitration_id] += 1
    assert a.recv(0.0) is None
    assert counts == {0x120: 100, 0x130: 100, 0x140: 100, 0x141: 100, 0x160: 10, 0x161: 10}


def test_watchdog_zero_torque_and_holding_brake(rig: Rig) -> None:
    """No command: zero torque and brake; a command applies; 100 ms without one trips the watchdog again."""
    rig.run(0.02)
    a = rig.emu.applied()
    assert a.torques == (0.0, 0.0) and a.locked and a.watchdog_r and a.watchdog_l
    w = rig.driver.wheels()
    assert w.right.status['WatchdogTripped'] == 1 and w.right.status['BrakeEngaged'] == 1
    rig.run(0.1)
    assert rig.driver.wheel('drive_right').state == 'SafeStop'
    assert rig.command(1.5, -2.0)
    t0 = rig.clock.t
    a = rig.emu.applied()
    assert a.torques == pytest.approx((1.5, -2.0)) and not a.locked and not a.watchdog_r
    rig.run(0.1)
    assert rig.driver.wheel('drive_left').state == 'Operational'
    assert rig.driver.wheel('drive_left').status == {'Enabled': 1, 'BrakeEngaged': 0, 'WatchdogTripped': 0,
                                                     'TorqueLimited': 0, 'FaultOvercurrent': 0, 'FaultOvertemp': 0,
                                                     'FaultEncoder': 0, 'FaultUndervoltage': 0}
    assert rig.emu.applied(t0 + 0.099).torques == pytest.approx((1.5, -2.0))
    a = rig.emu.applied(t0 + 0.101)
    assert a.torques == (0.0, 0.0) and a.hold_r and a.hold_l and a.watchdog_r
    rig.run(0.02)
    assert rig.driver.wheel('drive_right').status['WatchdogTripped'] == 1


def test_hold_bit_brakes(rig: Rig) -> None:
    """A command with the hold bit: zero torque and the holding brake, watchdog not tripped."""
    assert rig.command(3.0, 3.0, hold=True)
    a = rig.emu.applied()
    assert a.torques == (0.0, 0.0) and a.locked and not a.watchdog_r


def test_commands_reported_and_invalid_ones_ignored(rig: Rig, protocol: Protocol) -> None:
    """Valid commands reach on_command; a corrupt or repeated one neither counts nor feeds the watchdog."""
    assert rig.command(0.25, 0.5)
    assert [(c.device, c.torque, c.hold) for c in rig.sim.commands] == [
        ('drive_right', 0.25, False), ('drive_left', 0.5, False)]
    assert all(isinstance(c, Command) and c.time == rig.clock.t for c in rig.sim.commands)
    spec = protocol.frame('DriveR_Cmd')
    bad = protocol.encode(spec, {'Torque': 5.0}, 1)
    data = bytearray(bad.data)
    data[3] ^= 0xFF
    bad.data = data
    repeat = protocol.encode(spec, {'Torque': 5.0}, 0)  # the counter the right drive already saw
    rig.clock.advance(0.09)
    for msg in (bad, repeat):
        rig.driver.bus.send(msg)
    assert wait_for(lambda: rig.emu.stats['rx_rejected'] == 2)
    assert len(rig.sim.commands) == 2
    assert rig.emu.applied(rig.clock.t + 0.02).watchdog_r


def test_encoder_counts_and_sensor_faults(rig: Rig) -> None:
    """Angles become counts; a NaN wheel sets FaultEncoder; too large a force and acceleration set the overload bits."""
    rig.sim.right = (2.0 * math.pi, 1.0)
    rig.sim.left = (math.nan, 0.0)
    rig.sim.force = 500.0
    rig.sim.acc = (0.0, 0.0, 45.0)
    rig.run(0.02)
    w = rig.driver.wheels()
    assert w.right.counts == 4096 and w.right.valid
    assert not w.left.valid and w.left.status['FaultEncoder'] == 1
    f, s = rig.driver.force(), rig.driver.slope()
    assert not f.valid and 'FaultOverload' in f.reason and f.force == 300.0
    assert not s.valid and 'FaultSaturated' in s.reason and s.az == 30.0


def test_emulator_parameters_are_checked(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol) -> None:
    """A non-positive watchdog is refused."""
    with pytest.raises(CanLayerInitializationError, match='watchdog must be a positive time'):
        WalkerEmulator(bus_pair[1], protocol, wheels=lambda: ((0, 0), (0, 0)), force=lambda: 0.0,
                       specific_force=lambda: (0, 0, 0), watchdog=0.0, listen=False)


def test_closed_loop_brakes_a_rolling_walker(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol,
                                             clock: FakeClock) -> None:
    """Plant + emulator + driver: a brake law over CAN at the feedback rate stops a walker rolling at 0.5 m/s."""
    robot = RobotParams()
    plant = Plant(robot, FlatGround(), lambda t: 0.0, PlantState(v=0.5), step=1e-3)
    r, b = robot.wheel_radius, robot.half_track
    angle = [0.0, 0.0]

    def wheel_speeds() -> tuple[float, float]:
        s = plant.state
        return (s.v + b * s.omega) / r, (s.v - b * s.omega) / r

    def wheels() -> tuple[tuple[float, float], tuple[float, float]]:
        w_r, w_l = wheel_speeds()
        return (angle[0], w_r), (angle[1], w_l)

    emu = WalkerEmulator(bus_pair[1], protocol, wheels=wheels, force=lambda: 0.0,
                         specific_force=lambda: (0.0, 0.0, robot.gravity), clock=clock)
    drv = WalkerBus(bus_pair[0], protocol, DriverConfig(monitor_period=None), clock=clock)
    gain = 0.12  # N m s/rad
    try:
        for _ in range(300):  # 3 s of 10 ms cycles
            before = drv.stats['rx']
            n = emu.tick(clock.t)
            assert wait_for(lambda k=before + n: drv.stats['rx'] >= k)
            w = drv.wheels()
            if w.valid:
                cmds = emu.stats['rx_commands']
                drv.send_torque(-gain * w.right.velocity, -gain * w.left.velocity, hold=abs(w.right.velocity) < 0.05)
                assert wait_for(lambda k=cmds + 2: emu.stats['rx_commands'] >= k)
            applied = emu.applied(clock.t)
            if applied.locked and abs(plant.state.v) < 0.01:
                plant.lock()
            w_r, w_l = wheel_speeds()
            plant.advance(0.01, lambda t, s, tau=applied.torques: tau)
            angle[0] += w_r * 0.01
            angle[1] += w_l * 0.01
            clock.advance(0.01)
    finally:
        drv.stop()
        emu.stop()
    assert abs(plant.state.v) < 0.01 and plant.state.locked
    assert 0.1 < plant.state.y or 0.1 < plant.state.x  # it rolled before it stopped
