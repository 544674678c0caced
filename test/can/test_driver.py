"""Tests of the bus driver: readings, timeouts, error frames, send failures, malformed frames, fuzzing."""

from __future__ import annotations

import errno
import math
import random
from collections.abc import Iterator
from typing import Any

import can
import pytest
from can.interfaces.virtual import VirtualBus
from can_rig import FakeClock, Rig, finite, wait_for

from walkassist_ros.can.driver import WalkerBus
from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.error_frames import classify_error_frame, error_frame
from walkassist_ros.can.errors import (
    CanLayerInitializationError,
    CanLayerOperationError,
)
from walkassist_ros.can.faults import Level
from walkassist_ros.can.protocol import Protocol
from walkassist_ros.can.readings import WheelReading

TWO_PI = 2.0 * math.pi


@pytest.fixture
def rig(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol, clock: FakeClock) -> Iterator[Rig]:
    """Driver and emulator on the test's channel, warmed up for 0.2 s with valid data."""
    r = Rig(*bus_pair, protocol, clock)
    r.sim.right, r.sim.left, r.sim.force, r.sim.acc = (1.0, 2.0), (-0.5, -1.5), 42.0, (0.5, 0.1, 9.7)
    r.run(0.2)
    yield r
    r.close()


def test_readings_with_stamps_and_validity(rig: Rig) -> None:
    """Wheel feedback, force and slope arrive decoded, valid, stamped with the driver's clock; drives Operational."""
    w = rig.driver.wheels()
    assert w.valid and w.right.valid and w.left.valid
    assert w.right.velocity == pytest.approx(2.0, abs=1e-3) and w.left.velocity == pytest.approx(-1.5, abs=1e-3)
    assert w.right.position == pytest.approx(1.0, abs=TWO_PI / 4096)
    assert w.left.position == pytest.approx(-0.5, abs=TWO_PI / 4096)
    assert w.right.state == 'Operational' and w.right.status['WatchdogTripped'] == 0
    assert w.right.status['BrakeEngaged'] == 1  # the rig's keepalive asks for the holding brake
    assert rig.clock.t - 0.011 < w.right.stamp <= rig.clock.t
    f, s = rig.driver.force(), rig.driver.slope()
    assert f.valid and f.force == pytest.approx(42.0, abs=0.005)
    assert s.valid and (s.ax, s.ay, s.az) == pytest.approx((0.5, 0.1, 9.7), abs=5e-4)
    assert rig.driver.healthy() and rig.reports == []


def test_nothing_before_the_first_frame(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol,
                                        clock: FakeClock) -> None:
    """Before any frame every reading is invalid and NaN, with the reason."""
    with WalkerBus(bus_pair[0], protocol, DriverConfig(monitor_period=None), clock=clock) as drv:
        f = drv.force()
        assert not f.valid and math.isnan(f.force) and f.reason == 'no force data yet'
        assert not drv.wheels().valid


def test_device_timeout_and_recovery_with_backoff(rig: Rig) -> None:
    """A silent force sensor times out (ERROR), and counts again only after the back-off of good frames."""
    rig.emu.faults.silent.add('force')
    rig.run(0.06)
    f = rig.driver.force()
    assert not f.valid and 'force silent: no HandleForce frame for 0.0' in f.reason and 'timeout 0.05 s' in f.reason
    assert rig.kinds() == [('force', 'timeout')]
    raised = rig.reports[0]
    assert raised.level == Level.ERROR and raised.frame == 'HandleForce'
    assert rig.driver.wheels().valid and rig.driver.slope().valid and not rig.driver.healthy()
    rig.emu.faults.silent.clear()
    rig.run(0.05)
    assert not rig.driver.force().valid, 'valid before the back-off of 0.1 s elapsed'
    rig.run(0.06)
    assert rig.driver.force().valid and rig.driver.healthy()
    cleared = [f for f in rig.reports if not f.active]
    assert len(cleared) == 1 and cleared[0].level == Level.OK and 'back-off 0.1 s' in cleared[0].message
    # the same fault again soon: the back-off doubles
    rig.emu.faults.silent.add('force')
    rig.run(0.06)
    rig.emu.faults.silent.clear()
    rig.run(0.15)
    assert not rig.driver.force().valid
    rig.run(0.06)
    assert rig.driver.force().valid
    assert 'back-off 0.2 s' in [f for f in rig.reports if not f.active][-1].message


def test_heartbeat_timeout_invalidates_the_drive(rig: Rig) -> None:
    """A drive whose heartbeat stops (100 ms cycle, 0.5 s timeout) is invalid though its feedback flows."""
    rig.emu.faults.silent.add('DriveL_Heartbeat')
    rig.run(0.6)
    w = rig.driver.wheels()
    assert w.right.valid and not w.left.valid and 'DriveL_Heartbeat' in w.left.reason
    assert ('drive_left', 'timeout') in rig.kinds()


def test_repeated_reports_are_rate_limited(rig: Rig) -> None:
    """A condition that keeps occurring is reported once, then at most once per report_interval, with a count."""
    rig.emu.faults.bad_checksum.add('force')
    rig.run(1.5, dt=0.005)
    raised = [f for f in rig.reports if f.kind == 'checksum']
    assert [f.active for f in raised] == [True, True]
    assert raised[1].count > 50


@pytest.mark.parametrize(('kind', 'flags', 'level'), [
    ('bus_off', {'bus_off': True}, Level.ERROR),
    ('error_passive', {'passive': True}, Level.ERROR),
])
def test_error_frames_fault_and_recovery(rig: Rig, kind: str, flags: dict, level: Level) -> None:
    """Bus-off / error passive from error frames: all readings invalid, no torque sent; recovery after back-off."""
    assert rig.command(1.0, 1.0)
    before = rig.driver.stats['rx']
    rig.emu.send_error_frame(**flags)
    assert wait_for(lambda: rig.driver.stats['rx'] > before)
    assert (('bus', kind)) in rig.kinds()
    assert [f.level for f in rig.reports if f.kind == kind] == [level]
    assert not rig.driver.wheels().valid and not rig.driver.force().valid and not rig.driver.slope().valid
    assert not rig.driver.healthy()
    if kind == 'bus_off':
        n = rig.emu.stats['rx_commands']
        assert rig.driver.send_torque(1.0, 1.0) is False
        assert rig.emu.stats['rx_commands'] == n
    rig.run(0.05)
    assert not rig.driver.force().valid
    rig.run(0.06)
    assert rig.driver.force().valid and rig.driver.wheels().valid
    if kind == 'bus_off':  # 100 ms without a command: the drives' watchdog tripped meanwhile, and is reported
        assert ('drive_right', 'watchdog_tripped') in rig.kinds() and not rig.driver.healthy()
        rig.run(0.25)  # the next Operational heartbeat (100 ms cycle), then the back-off
    assert rig.driver.healthy()
    assert ('bus', kind) in rig.kinds(active=False)
    assert rig.command(1.0, 1.0)
    # again soon: the back-off doubles to 0.2 s
    rig.emu.send_error_frame(**flags)
    rig.run(0.15)
    assert not rig.driver.force().valid
    rig.run(0.06)
    assert rig.driver.force().valid


def test_error_warning_is_a_warning(rig: Rig) -> None:
    """Error-warning and protocol error frames are WARN: reported, readings stay valid."""
    rig.emu.send_error_frame(warning=True, protocol=True)
    rig.run(0.01)
    f = [f for f in rig.reports if f.kind == 'bus_error']
    assert f and f[0].level == Level.WARN and 'error warning' in f[0].message and 'protocol' in f[0].message
    assert rig.driver.wheels().valid and rig.driver.healthy()


def test_classify_socketcan_error_frames() -> None:
    """Error classes and controller bits of SocketCAN map to bus_off, error_passive, bus_error, restarted."""
    kinds = [k for k, _, _ in classify_error_frame(error_frame(bus_off=True, restarted=True))]
    assert kinds == ['bus_off', 'restarted']
    ack = classify_error_frame(can.Message(arbitration_id=0x20, is_error_frame=True, data=bytes(8)))
    assert ack == [('bus_error', Level.WARN, 'error frame: no ACK')]
    assert classify_error_frame(error_frame(active=True))[0][0] == 'error_active'


class FailingBus(VirtualBus):
    """A virtual bus whose send raises ENOBUFS while ``fail`` is set."""

    fail = False
    attempts = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Raise like socketcan with a full transmit queue, or send."""
        self.attempts += 1
        if self.fail:
            raise can.CanOperationError('Failed to transmit: No buffer space available', errno.ENOBUFS)
        super().send(msg, timeout)


def test_send_failure_backoff_and_recovery(channel: str, protocol: Protocol, clock: FakeClock) -> None:
    """ENOBUFS on send: reported, False returned, retried only after a growing back-off, then recovered."""
    a = FailingBus(channel=channel)
    b = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    rig = Rig(a, b, protocol, clock)
    try:
        rig.run(0.1)
        assert rig.command(0.5, 0.5)
        a.fail = True
        assert rig.driver.send_torque(0.5, 0.5) is False
        f = [f for f in rig.reports if f.kind == 'send_failed']
        assert len(f) == 1 and f[0].level == Level.ERROR and 'No buffer space' in f[0].message
        assert f'errno {errno.ENOBUFS}' in f[0].message
        assert not rig.driver.healthy() and rig.driver.wheels().valid
        n = a.attempts
        rig.run(0.05)
        assert rig.driver.send_torque(0.5, 0.5) is False and a.attempts == n, 'retried inside the back-off'
        rig.run(0.06)
        assert rig.driver.send_torque(0.5, 0.5) is False and a.attempts == n + 1
        rig.run(0.15)
        assert rig.driver.send_torque(0.5, 0.5) is False and a.attempts == n + 1, 'back-off did not double'
        a.fail = False
        rig.run(0.06)
        assert rig.command(0.5, 0.5)
        assert ('bus', 'send_failed') in rig.kinds(active=False)
        # the drive saw a gap in commands longer than its watchdog (reported), and then torque again
        assert ('drive_right', 'watchdog_tripped') in rig.kinds()
        assert rig.emu.applied().tau_r == pytest.approx(0.5)
        rig.run(0.15)
        assert rig.driver.healthy()
    finally:
        rig.close()
        a.shutdown()
        b.shutdown()


def test_checksum_and_length_faults_invalidate_the_device(rig: Rig) -> None:
    """Bad checksums on the force frames and a short left feedback frame: those devices invalid, reported."""
    rig.emu.faults.bad_checksum.add('force')
    rig.emu.faults.wrong_dlc.add('DriveL_Feedback')
    rig.run(0.02)
    assert not rig.driver.force().valid and 'checksum' in rig.driver.force().reason
    assert not rig.driver.wheel('drive_left').valid and 'DLC 7' in rig.driver.wheel('drive_left').reason
    assert rig.driver.wheel('drive_right').valid and rig.driver.slope().valid
    assert {('force', 'checksum'), ('drive_left', 'length')} <= set(rig.kinds())
    rig.emu.faults.bad_checksum.clear()
    rig.emu.faults.wrong_dlc.clear()
    rig.run(0.12)
    assert rig.driver.force().valid and rig.driver.wheels().valid


def test_counter_jump_is_a_warning(rig: Rig) -> None:
    """One skipped counter value: the frame is dropped and a WARN reported; the reading stays valid."""
    rig.emu.faults.counter_jump.add('slope')
    rig.step(0.01)
    rig.emu.faults.counter_jump.clear()
    rig.run(0.02)
    f = [f for f in rig.reports if f.kind == 'counter']
    assert len(f) == 1 and f[0].level == Level.WARN and '1 frame(s) lost' in f[0].message
    assert rig.driver.slope().valid and rig.driver.stats['rx_dropped'] == 1


def test_unknown_ids_are_reported_and_ignored(rig: Rig) -> None:
    """Frames with unknown ids are a WARN of the bus; nothing else changes."""
    before = rig.driver.stats['rx']
    for i in range(5):
        rig.emu.bus.send(can.Message(arbitration_id=0x555 + i, data=bytes(8), is_extended_id=False))
    assert wait_for(lambda: rig.driver.stats['rx'] >= before + 5)
    f = [f for f in rig.reports if f.kind == 'unknown_id']
    assert len(f) == 1 and f[0].source == 'bus' and f[0].level == Level.WARN
    assert rig.driver.healthy() and rig.driver.wheels().valid
    rig.run(0.12)
    assert ('bus', 'unknown_id') in rig.kinds(active=False)


def test_device_fault_bits(rig: Rig) -> None:
    """A drive reporting a Fault* bit (and Fault in its heartbeat) is invalid until the bit clears."""
    rig.emu.faults.fault_bits['drive_left'] = {'FaultOvertemp'}
    rig.run(0.12)
    left = rig.driver.wheel('drive_left')
    assert not left.valid and 'FaultOvertemp' in left.reason and left.status['FaultOvertemp'] == 1
    assert left.state == 'Fault'
    assert rig.driver.wheel('drive_right').valid
    rig.emu.faults.fault_bits.clear()
    rig.run(0.25)
    assert rig.driver.wheel('drive_left').valid


def test_nan_sensor_value_becomes_a_fault(rig: Rig) -> None:
    """A NaN force in the simulation is sent as the sensor's fault bit: the force is invalid, never NaN-valid."""
    rig.sim.force = math.nan
    rig.run(0.02)
    f = rig.driver.force()
    assert not f.valid and 'FaultSensor' in f.reason and math.isfinite(f.force)


def test_non_finite_and_out_of_range_commands(rig: Rig) -> None:
    """A NaN torque is sent as zero torque with the holding brake (ERROR); too large a one is limited (WARN)."""
    assert rig.command(math.nan, 1.0)
    right, left = rig.sim.commands[-2:]
    assert (right.torque, right.hold, left.torque, left.hold) == (0.0, True, 0.0, True)
    assert ('command', 'non_finite') in rig.kinds()
    assert rig.command(50.0, -50.0)
    right, left = rig.sim.commands[-2:]
    assert (right.torque, left.torque, right.hold) == (20.0, -20.0, False)
    assert [f.level for f in rig.reports if f.kind == 'range'] == [Level.WARN]


def test_position_unwraps_across_the_24_bit_counter(rig: Rig) -> None:
    """Encoder counts wrapping at 2^23 are unwrapped into a continuous position."""
    top = (1 << 23) - 5
    rig.sim.right = (top * TWO_PI / 4096 + 1e-9, 0.0)
    rig.run(0.3)  # the jump to the top (at zero speed) is refused as implausible, then re-based
    assert ('drive_right', 'implausible') in rig.kinds() and rig.driver.wheel('drive_right').valid
    start = rig.driver.wheel('drive_right').counts
    rig.sim.right = ((top + 20) * TWO_PI / 4096 + 1e-9, 0.0)
    rig.run(0.02)
    w = rig.driver.wheel('drive_right')
    assert w.counts - start == 20 and w.valid


def test_callbacks_that_raise_do_not_stop_the_driver(bus_pair: tuple[can.BusABC, can.BusABC],
                                                     protocol: Protocol, clock: FakeClock) -> None:
    """on_fault and on_update raising: the driver keeps receiving."""
    def boom(*_: Any) -> None:
        raise RuntimeError('callback bug')

    rig = Rig(*bus_pair, protocol, clock)
    try:
        rig.driver.on_fault = boom
        rig.driver.on_update = boom
        rig.emu.faults.silent.add('slope')
        rig.run(0.1)
        assert rig.driver.wheels().valid and not rig.driver.slope().valid
        assert [f.kind for f in rig.driver.drain_faults()] == ['timeout']
    finally:
        rig.close()


class FlakyRecvBus(VirtualBus):
    """A virtual bus whose recv raises once."""

    raised = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Raise the first time, then receive."""
        if not self.raised:
            self.raised = True
            raise can.CanOperationError('connection reset')
        return super().recv(timeout)


def test_receive_errors_are_reported_and_survived(channel: str, protocol: Protocol, clock: FakeClock) -> None:
    """A bus whose recv raises: a 'receive' ERROR report, and the Notifier goes on receiving."""
    a = FlakyRecvBus(channel=channel)
    b = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    rig = Rig(a, b, protocol, clock)
    try:
        assert wait_for(lambda: ('bus', 'receive') in rig.kinds())
        rig.run(0.15)
        assert rig.driver.wheels().valid and rig.driver.healthy()
        assert ('bus', 'receive') in rig.kinds(active=False)
    finally:
        rig.close()
        a.shutdown()
        b.shutdown()


def test_sensor_only_driver(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol, clock: FakeClock) -> None:
    """A driver watching only the force sensor ignores the rest and refuses to command torques."""
    drv = WalkerBus(bus_pair[0], protocol, DriverConfig(monitor_period=None, devices=('force',)), clock=clock)
    try:
        with pytest.raises(CanLayerOperationError, match='cannot command torques'):
            drv.send_torque(0.0, 0.0)
        assert drv.wheel('drive_right').reason == 'drive_right not watched by this driver'
    finally:
        drv.stop()


def test_config_validation() -> None:
    """Bad driver parameters are refused with the parameter's name."""
    with pytest.raises(CanLayerInitializationError, match='counts_per_rev must be a positive'):
        DriverConfig(counts_per_rev=0)
    with pytest.raises(CanLayerInitializationError, match='devices must be a non-empty subset'):
        DriverConfig(devices=('wheel',))
    with pytest.raises(CanLayerInitializationError, match=r"timeouts\['HandleForce'\]"):
        DriverConfig(timeouts={'HandleForce': -1.0})


# ----------------------------------------------------------------------------- fuzzing

RANGES = {'force': (-300.0, 300.0), 'acc': (-30.0, 30.0), 'velocity': (-30.0, 30.0)}


def _reading_ok(device: str, r: Any) -> bool:
    """A valid reading is finite and inside the DBC range."""
    if not r.valid:
        return True
    if isinstance(r, WheelReading):
        lo, hi = RANGES['velocity']
        return finite(r.position, r.velocity, r.stamp) and lo <= r.velocity <= hi
    if device == 'force':
        lo, hi = RANGES['force']
        return finite(r.force, r.stamp) and lo <= r.force <= hi
    lo, hi = RANGES['acc']
    return finite(r.ax, r.ay, r.az, r.stamp) and all(lo <= x <= hi for x in (r.ax, r.ay, r.az))


def _fuzz_frames(p: Protocol, rng: random.Random, n: int) -> Iterator[can.Message]:
    """Random frames, valid frames, and valid frames mutated in every way the protocol checks."""
    specs = [s for s in p.frames if p.role(s.name)[1] != 'command']
    counters = {s.name: 0 for s in specs}
    for _ in range(n):
        r = rng.random()
        spec = rng.choice(specs)
        if r < 0.08:  # pure noise: any id, any length
            dlc = rng.randint(0, 8)
            yield can.Message(arbitration_id=rng.choice([rng.randrange(0x800), spec.frame_id]),
                              data=bytes(rng.randrange(256) for _ in range(dlc)), is_extended_id=rng.random() < 0.1)
            continue
        if r < 0.16:  # random payload with a correct checksum and counter: exercises the range checks
            data = bytearray(rng.randrange(256) for _ in range(spec.length))
            data[spec.checksum_byte] = p.checksum(spec, data)
            yield can.Message(arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False)
            continue
        values = {}
        for s in spec.signals:
            if s in (spec.counter, spec.checksum):
                continue
            lo, hi = spec.ranges[s]
            sig = spec.message.get_signal_by_name(s)
            v = rng.uniform(lo, hi)
            values[s] = round(v) if sig.scale == 1 else v
        if rng.random() < 0.9:  # mostly healthy devices, so that valid readings get out
            for s in spec.fault_signals:
                values[s] = 0
            if 'State' in values:
                values['State'] = 1
        msg = p.encode(spec, values, counters[spec.name])
        counters[spec.name] += 1
        m = rng.random()
        if r < 0.7:
            pass  # valid
        elif m < 0.2:
            data = bytearray(msg.data)
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            msg.data = data
        elif m < 0.35:
            k = rng.randint(0, 8)
            msg.data = bytearray((bytes(msg.data) + bytes(8))[:k])
            msg.dlc = k if rng.random() < 0.7 else rng.randint(0, 8)
        elif m < 0.5:
            counters[spec.name] += rng.randint(1, 14)
        elif m < 0.6:
            msg.arbitration_id = rng.choice(specs).frame_id
        elif m < 0.7:
            msg.is_remote_frame = True
        elif m < 0.73:
            msg.is_error_frame = True
            msg.arbitration_id = rng.randrange(0x800)
        elif m < 0.9:
            msg.is_fd = True
        else:
            msg.is_extended_id = True
        yield msg


def test_fuzz_receive_path(bus_pair: tuple[can.BusABC, can.BusABC], protocol: Protocol) -> None:
    """12,000 seeded random and mutated frames: nothing escapes, no invalid value is ever valid."""
    rng = random.Random(20240611)
    seen: list[tuple[str, Any]] = []
    bad: list[tuple[str, Any]] = []

    def on_update(device: str, reading: Any) -> None:
        seen.append((device, reading))
        if not _reading_ok(device, reading):
            bad.append((device, reading))

    # a tiny back-off, so that devices become valid again between bad frames and valid values do get out
    cfg = DriverConfig(backoff_initial=1e-6, backoff_max=1e-6, monitor_period=0.001)
    drv = WalkerBus(bus_pair[0], protocol, cfg, on_update=on_update)
    n = 12_000
    try:
        for i, msg in enumerate(_fuzz_frames(protocol, rng, n)):
            bus_pair[1].send(msg)
            if i % 500 == 0:
                assert wait_for(lambda i=i: drv.stats['rx'] >= i)
                for dev in ('drive_right', 'drive_left', 'force', 'slope'):
                    r = drv.reading(dev)
                    assert _reading_ok(dev, r), r
        assert wait_for(lambda: drv.stats['rx'] >= n, timeout=10.0)
        assert drv._notifier is not None and drv._notifier.exception is None
    finally:
        drv.stop()
    kinds = {f.kind for f in drv.drain_faults()}
    assert 'internal' not in kinds, 'the receive path raised'
    assert {'checksum', 'length', 'counter', 'range', 'unknown_id', 'format', 'bus_off'} <= kinds
    assert bad == []
    valid = [d for d, r in seen if r.valid]
    assert len(valid) > 500, 'too few valid readings for the fuzz test to mean much'
    assert drv.stats['rx'] == n and drv.stats['rx_valid'] > 1000
