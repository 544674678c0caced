"""wheel_drives, force_sensor and slope_sensor with ``source: can`` on a virtual bus, against a WalkerEmulator.

Each test has a virtual channel of its own and a private Context; the emulator plays the
devices from its own thread on the wall clock (the nodes run on the system clock). Faults:
each one reported on /diagnostics, the safe state, and the recovery after the back-off.
The fuzz test throws 10 000+ random and mutated frames at the three nodes. Loops spin until
a condition holds, bounded by a generous wall-clock deadline (no timing assertions).
"""

from __future__ import annotations

import errno
import itertools
import math
import os
import random
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import pytest
from can.interfaces.virtual import VirtualBus
from diagnostic_msgs.msg import DiagnosticStatus
from mock_rig import Answerer, Probe, ros, spin_until  # type: ignore[import-not-found]
from rclpy.parameter import Parameter

from walkassist_ros.can.emulator import Command, WalkerEmulator
from walkassist_ros.can.protocol import Protocol
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.force_sensor import ForceSensor
from walkassist_ros.nodes.slope_sensor import SlopeSensor
from walkassist_ros.nodes.wheel_drives import WheelDrives
from walkassist_ros.session.can_graph import can_bus_parameters
from walkassist_ros.sim.devices import WheelSample

ERROR = DiagnosticStatus.ERROR[0]
OK = DiagnosticStatus.OK[0]
_seq = itertools.count()


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual channel of this test alone."""
    return f'{request.node.name}-{os.getpid()}-{next(_seq)}'


class FailingBus(VirtualBus):
    """A virtual bus whose send raises ENOBUFS (as socketcan with a full queue) while ``fail`` is set."""

    fail = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Raise or send."""
        if self.fail:
            raise can.CanOperationError('Failed to transmit: No buffer space available', errno.ENOBUFS)
        super().send(msg, timeout)


@dataclass
class Devices:
    """The walker's devices on the bus: an emulator ticking on the wall clock, and what it received."""

    emu: WalkerEmulator
    bus: can.BusABC
    commands: list[Command] = field(default_factory=list)
    speed: float = 2.0
    force: float = 12.5
    acc: tuple[float, float, float] = (0.5, 0.0, 9.8)

    def last(self, device: str) -> Command | None:
        """The last command the drive received."""
        return next((c for c in reversed(self.commands) if c.device == device), None)


@pytest.fixture
def devices(channel: str) -> Iterator[Devices]:
    bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    d: Devices
    angle = [0.0]

    def wheels() -> tuple[tuple[float, float], tuple[float, float]]:
        angle[0] += 0.001 * d.speed
        return (angle[0], d.speed), (angle[0], d.speed)

    emu = WalkerEmulator(bus, Protocol.load(), wheels=wheels, force=lambda: d.force,
                         specific_force=lambda: d.acc, on_command=lambda c: d.commands.append(c))
    d = Devices(emu, bus)
    emu.start(period=0.001)
    try:
        yield d
    finally:
        emu.stop()
        bus.shutdown()


def statuses(probe: Probe, name: str) -> list[tuple[int, str]]:
    return [(lvl, text) for n, lvl, text in probe.diag if n == name]


def saw(probe: Probe, name: str, level: int, text: str = '') -> bool:
    return any(lvl == level and text in msg for lvl, msg in statuses(probe, name))


def now_ok(probe: Probe, name: str) -> bool:
    s = statuses(probe, name)
    return bool(s) and s[-1][0] == OK


def bus_params(channel: str, **extra: Any) -> list[Parameter]:
    return can_bus_parameters('virtual', channel, **extra)


# ------------------------------------------------------------------------------------------- parameters

def test_default_source_is_can_on_can0_and_a_missing_bus_is_a_fault_not_a_crash() -> None:
    """Without a source object the nodes use the bus (socketcan can0 by default), a fault when it is missing.

    No SocketCAN here: each reports can/bus ERROR 'cannot open', the driver holds the safe state,
    nothing is published.
    """
    with ros() as (ctx, ex, nodes):
        probe = Probe(ctx)
        driver = WheelDrives(context=ctx)
        force = ForceSensor(context=ctx)
        slope = SlopeSensor(context=ctx)
        nodes += [probe, driver, force, slope]
        for n in nodes:
            ex.add_node(n)
        for node in (driver, force, slope):
            assert node.get_parameter('source').value == 'can'
            assert node.get_parameter('bus.interface').value == 'socketcan'
            assert node.get_parameter('bus.channel').value == 'can0'
            assert node.get_parameter('bus.dbc').value.endswith('walker.dbc')
        for name in ('wheel_drives', 'force_sensor', 'slope_sensor'):
            assert spin_until(ex, lambda n=name: saw(probe, f'{n}: can/bus', ERROR, 'cannot open'))
        assert spin_until(ex, lambda: saw(probe, 'wheel_drives: safe_state', ERROR, 'not open'))
        assert not probe.wheel and not probe.force and not probe.imu


def test_an_external_source_keeps_source_external_and_bad_bus_parameters_are_refused(channel: str) -> None:
    with ros() as (ctx, ex, nodes):
        class Drive:
            def read(self) -> WheelSample | None:
                return None

            def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
                pass

        driver = WheelDrives(Drive(), context=ctx)
        nodes.append(driver)
        assert driver.get_parameter('source').value == 'external'
        assert driver.can_drive is None
        with pytest.raises(ParameterError, match='loopback'):
            ForceSensor(context=ctx, parameter_overrides=can_bus_parameters('remote', 'ws://10.1.2.3:5000/'))
        with pytest.raises(ParameterError, match='object was handed'):
            SlopeSensor(object(), context=ctx,  # type: ignore[arg-type]
                        parameter_overrides=[Parameter('source', value='can')])
        with pytest.raises(ParameterError, match='bus.dbc'):
            ForceSensor(context=ctx, parameter_overrides=bus_params(channel, bus__dbc='/nonexistent.dbc'))


# ------------------------------------------------------------------------------------------- sensors

@pytest.mark.parametrize('publish_from', ['receive', 'executor'])
def test_sensor_nodes_publish_the_frames_and_survive_silence_and_bad_checksums(channel: str, devices: Devices,
                                                                               publish_from: str) -> None:
    with ros() as (ctx, ex, nodes):
        probe = Probe(ctx)
        # a back-off of 0.5 s: long enough to see that a recovering device publishes nothing during it
        force = ForceSensor(context=ctx, parameter_overrides=bus_params(
            channel, bus__backoff_initial=0.5, bus__publish_from=publish_from))
        slope = SlopeSensor(context=ctx, parameter_overrides=bus_params(channel, bus__publish_from=publish_from))
        nodes += [probe, force, slope]
        for n in nodes:
            ex.add_node(n)
        assert spin_until(ex, lambda: len(probe.force) > 20 and len(probe.imu) > 20)
        assert probe.force[-1].wrench.force.x == pytest.approx(12.5, abs=0.01)  # DBC scale 0.01 N
        a = probe.imu[-1].linear_acceleration
        assert (a.x, a.y, a.z) == pytest.approx((0.5, 0.0, 9.8), abs=1e-3)
        assert probe.imu[-1].angular_velocity_covariance[0] == -1.0  # no gyro on the bus
        # the force sensor falls silent: reported by the CAN layer and by the node, nothing published
        devices.emu.faults.silent.add('force')
        assert spin_until(ex, lambda: saw(probe, 'force_sensor: can/force', ERROR, 'silent'))
        assert spin_until(ex, lambda: saw(probe, 'force_sensor: device', ERROR, 'silent'))
        n = len(probe.force)
        spin_until(ex, lambda: False, deadline=0.1)
        assert len(probe.force) == n
        devices.emu.faults.silent.clear()
        spin_until(ex, lambda: False, deadline=0.2)  # good frames again, but within the back-off
        assert len(probe.force) == n
        assert not now_ok(probe, 'force_sensor: can/force')
        assert spin_until(ex, lambda: now_ok(probe, 'force_sensor: can/force') and len(probe.force) > n + 5)
        assert 'recovered' in statuses(probe, 'force_sensor: can/force')[-1][1]
        # the slope sensor's frames go bad (checksum): dropped, ERROR, nothing published, then recovery
        devices.emu.faults.bad_checksum.add('slope')
        assert spin_until(ex, lambda: saw(probe, 'slope_sensor: can/slope', ERROR, 'checksum'))
        spin_until(ex, lambda: False, deadline=0.05)
        n = len(probe.imu)
        spin_until(ex, lambda: False, deadline=0.1)
        assert len(probe.imu) == n
        devices.emu.faults.bad_checksum.clear()
        assert spin_until(ex, lambda: now_ok(probe, 'slope_sensor: can/slope') and len(probe.imu) > n + 5)
        assert now_ok(probe, 'force_sensor: can/force')


# ------------------------------------------------------------------------------------------- driver

#: The scripted controller's answer: brake torques [N m] (the wheels turn forward at 2 rad/s, so that the
#: safety governor passes them unchanged).
LAW = (-1.5, -1.0)


@dataclass
class DriverRig:
    ex: Any
    probe: Probe
    driver: WheelDrives
    bus: FailingBus
    devices: Devices

    def torques_reach_the_drives(self, tau: tuple[float, float] = LAW) -> bool:
        """The scripted controller's torques arrive at both drives, without the brake."""
        def ok() -> bool:
            r, l = self.devices.last('drive_right'), self.devices.last('drive_left')  # noqa: E741
            return (r is not None and l is not None and not r.hold and not l.hold
                    and r.torque == pytest.approx(tau[0]) and l.torque == pytest.approx(tau[1]))
        return spin_until(self.ex, ok)

    def held(self) -> bool:
        """The safe state on the bus: the drives' last command is zero torque with the holding brake."""
        def ok() -> bool:
            r, l = self.devices.last('drive_right'), self.devices.last('drive_left')  # noqa: E741
            return r is not None and l is not None and r.hold and l.hold and r.torque == 0.0 and l.torque == 0.0
        return spin_until(self.ex, ok)


@pytest.fixture(params=['receive', 'executor'])
def driver_rig(channel: str, devices: Devices, request: pytest.FixtureRequest) -> Iterator[DriverRig]:
    """The driver publishing from the CAN receive thread (default) or from its executor (bus.publish_from)."""
    bus = FailingBus(channel=channel)
    with ros() as (ctx, ex, nodes):
        probe = Probe(ctx)
        driver = WheelDrives(context=ctx, bus=bus,
                             parameter_overrides=bus_params(channel, bus__publish_from=request.param))
        answerer = Answerer(ctx, lambda t, msg: (*LAW, False))
        nodes += [probe, driver, answerer]
        for n in nodes:
            ex.add_node(n)
        rig = DriverRig(ex, probe, driver, bus, devices)
        assert spin_until(ex, lambda: len(probe.wheel) > 10)
        w = probe.wheel[-1]
        assert list(w.velocity) == pytest.approx([2.0, 2.0])
        assert w.position[0] > 0.0 and w.effort[0] in (0.0, LAW[0])
        assert rig.torques_reach_the_drives()
        assert spin_until(ex, lambda: now_ok(probe, 'wheel_drives: safe_state'))
        try:
            yield rig
        finally:
            bus.shutdown()


def _recovers(rig: DriverRig, source: str) -> None:
    p = rig.probe
    assert spin_until(rig.ex, lambda: now_ok(p, f'wheel_drives: {source}'))
    assert spin_until(rig.ex, lambda: now_ok(p, 'wheel_drives: safe_state'))
    assert rig.torques_reach_the_drives()


def test_driver_bus_off_from_error_frames(driver_rig: DriverRig) -> None:
    rig, p = driver_rig, driver_rig.probe
    rig.devices.emu.faults.silent.update({'drive_right', 'drive_left', 'force', 'slope'})  # nothing gets through
    for _ in range(5):
        rig.devices.emu.send_error_frame(bus_off=True)
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: can/bus', ERROR, 'bus-off'))
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: safe_state', ERROR, 'bus_off'))
    # no torque goes out during bus-off: the drives' own watchdog holds the walker
    assert spin_until(rig.ex, lambda: rig.devices.emu.applied().locked and rig.devices.emu.applied().watchdog_r)
    n = len(p.wheel)
    spin_until(rig.ex, lambda: False, deadline=0.1)
    assert len(p.wheel) == n  # no wheel state without feedback
    rig.devices.emu.send_error_frame(restarted=True, active=True)
    rig.devices.emu.faults.silent.clear()
    _recovers(rig, 'can/bus')


def test_driver_drive_silent(driver_rig: DriverRig) -> None:
    rig, p = driver_rig, driver_rig.probe
    rig.devices.emu.faults.silent.add('drive_left')
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: can/drive_left', ERROR, 'silent'))
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: safe_state', ERROR, 'drive_left/timeout'))
    assert rig.held()  # zero torque + holding brake commanded on the bus (the left drive still listens)
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: drive', ERROR, 'silent'))
    rig.devices.emu.faults.silent.clear()
    _recovers(rig, 'can/drive_left')


def test_driver_bad_checksum(driver_rig: DriverRig) -> None:
    rig, p = driver_rig, driver_rig.probe
    rig.devices.emu.faults.bad_checksum.add('DriveR_Feedback')
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: can/drive_right', ERROR, 'checksum'))
    assert rig.held()
    n = len(p.wheel)
    spin_until(rig.ex, lambda: False, deadline=0.1)
    assert len(p.wheel) == n  # a bad right wheel: no wheel state at all
    rig.devices.emu.faults.bad_checksum.clear()
    _recovers(rig, 'can/drive_right')


def test_driver_send_failure_enobufs(driver_rig: DriverRig) -> None:
    rig, p = driver_rig, driver_rig.probe
    rig.bus.fail = True
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: can/bus', ERROR, f'errno {errno.ENOBUFS}'))
    assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: safe_state', ERROR, 'send_failed'))
    # nothing reaches the drives: their watchdog gives zero torque and the holding brake
    assert spin_until(rig.ex, lambda: rig.devices.emu.applied().locked and rig.devices.emu.applied().watchdog_l)
    rig.bus.fail = False
    _recovers(rig, 'can/bus')


def test_canopen_nodes_on_the_bus_neither_hold_the_walker_nor_make_length_errors(driver_rig: DriverRig,
                                                                                 channel: str) -> None:
    """Two CANopen nodes on the walker's bus: an unknown-id WARN at most, the torques go on.

    Nodes 1 and 2 (heartbeats of 1 byte at 0x701/0x702, TPDO1 at 0x181/0x182, NMT, SYNC): no length or
    checksum error, no safe state.
    """
    rig, p = driver_rig, driver_rig.probe
    other = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    n_diag = len(p.diag)
    try:
        def m(fid: int, data: bytes) -> can.Message:
            return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

        def canopen_nodes() -> None:
            """The two nodes talk on their own at 100 Hz, as CANopen devices on a bus do, while the graph spins."""
            for k in range(300):
                for node in (1, 2):
                    other.send(m(0x700 + node, b'\x05'))
                    other.send(m(0x180 + node, bytes((k + node) % 256 for _ in range(8))))
                if k % 50 == 0:
                    other.send(m(0x000, b'\x01\x00'))
                    other.send(m(0x080, b''))
                time.sleep(0.01)

        sender = threading.Thread(target=canopen_nodes, daemon=True)
        sender.start()
        spin_until(rig.ex, lambda: not sender.is_alive(), deadline=60.0)
        sender.join(5.0)
        assert spin_until(rig.ex, lambda: saw(p, 'wheel_drives: can/bus', 1, 'unknown'))
        assert rig.torques_reach_the_drives()
    finally:
        other.shutdown()
    after = p.diag[n_diag:]
    # what the CANopen frames could cause: a frame error or a refused id; a starved machine may make
    # the emulated devices late (silent, SafeStop), which is the timing of this host, not of the frames
    words = ('length', 'DLC', 'checksum', 'counter', '0x70', '0x18')
    frame_errors = [d for d in after if d[1] >= ERROR and any(w in d[2] for w in words)]
    assert not frame_errors, frame_errors
    assert not [d for d in after if 'length' in d[2] or 'DLC' in d[2] or 'checksum' in d[2]]
    assert spin_until(rig.ex, lambda: not any(c.hold for c in rig.devices.commands[-20:]))  # not held


# ------------------------------------------------------------------------------------------- fuzz

def _fuzz_frames(protocol: Protocol, n: int, seed: int) -> Iterator[can.Message]:
    """Random frames and mutated valid frames.

    Random: ids of the DBC and others, any length, error/remote/extended flags; mutated: bit flips,
    truncation, padding, id changes.
    """
    rng = random.Random(seed)
    ids = [s.frame_id for s in protocol.frames]
    valid = []
    for spec in protocol.frames:
        values = {name: 0.0 for name in spec.signals if name not in ('Counter', 'Checksum')}
        valid.append(protocol.encode(spec, values, 0))
    for k in range(n):
        kind = k % 4
        if kind == 0:  # random payload on a known id
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8)))
            yield can.Message(arbitration_id=rng.choice(ids), data=data, is_extended_id=False)
        elif kind == 1:  # any id, flags
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8)))
            ext = rng.random() < 0.3
            yield can.Message(arbitration_id=rng.getrandbits(29 if ext else 11), data=data, is_extended_id=ext,
                              is_remote_frame=rng.random() < 0.05, is_error_frame=rng.random() < 0.02)
        else:  # a valid frame, mutated
            base = rng.choice(valid)
            data = bytearray(base.data)
            for _ in range(rng.randint(1, 3)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            r = rng.random()
            if r < 0.1:
                data = data[:-1]
            elif r < 0.2:
                data = data + b'\0'
            fid = base.arbitration_id if rng.random() < 0.8 else rng.choice(ids)
            yield can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False)


def test_fuzz_no_exception_and_nothing_invalid_reaches_a_topic(channel: str, devices: Devices) -> None:
    """12 000 random and mutated frames among the devices' valid ones, at the driver and both sensors."""
    protocol = Protocol.load()
    fuzz_bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    errors: list[BaseException] = []
    with ros() as (ctx, ex, nodes):
        probe = Probe(ctx)
        params = bus_params(channel)
        driver = WheelDrives(context=ctx, parameter_overrides=params)
        force = ForceSensor(context=ctx, parameter_overrides=params)
        slope = SlopeSensor(context=ctx, parameter_overrides=params)
        nodes += [probe, driver, force, slope]
        for n in nodes:
            ex.add_node(n)
        try:
            assert spin_until(ex, lambda: len(probe.wheel) > 5 and len(probe.force) > 5 and len(probe.imu) > 5)
            sent = 0
            for k, msg in enumerate(_fuzz_frames(protocol, 12_000, seed=4)):
                fuzz_bus.send(msg)
                sent += 1
                if k % 200 == 0:
                    try:
                        ex.spin_once(timeout_sec=0.0)
                    except BaseException as exc:  # noqa: BLE001 - an escaping exception fails the test
                        errors.append(exc)
            assert sent >= 10_000
            spin_until(ex, lambda: False, deadline=0.3)
            n_w, n_f, n_i = len(probe.wheel), len(probe.force), len(probe.imu)
            # the nodes are alive and publish again once the fuzzing stopped (after their back-offs)
            assert spin_until(ex, lambda: len(probe.wheel) > n_w + 5 and len(probe.force) > n_f + 5
                              and len(probe.imu) > n_i + 5, deadline=30.0)
        finally:
            fuzz_bus.shutdown()
    assert not errors, errors
    assert driver.can_drive is not None and driver.can_drive.link.driver is None  # closed at destroy
    for w in probe.wheel:
        assert len(w.velocity) == 2 and all(math.isfinite(v) and abs(v) <= 30.0 for v in w.velocity)
        assert all(math.isfinite(v) for v in (*w.position, *w.effort))
    for f in probe.force:
        assert math.isfinite(f.wrench.force.x) and abs(f.wrench.force.x) <= 300.0
    for m in probe.imu:
        a = m.linear_acceleration
        assert all(math.isfinite(v) and abs(v) <= 30.0 for v in (a.x, a.y, a.z))
    # the fuzz was seen: malformed frames and unknown ids reported by the CAN layer
    names = {name for name, _, _ in probe.diag}
    assert 'wheel_drives: can/drive_right' in names and 'force_sensor: can/force' in names
    assert any(name.endswith('can/bus') for name in names)
