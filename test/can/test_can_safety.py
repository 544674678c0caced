"""The bus driver against independently crafted frames: hold, supervision, plausibility, counters, CANopen, ids.

Frames are built and read with cantools on config/walker.dbc and a CRC of the test's own
(dbc_frames.py); the driver runs on a hand-set clock with its monitor off (the bench calls
``check()``), so every time in these tests is exact. A HandleForce frame after each batch is
the marker that the driver's receive thread has handled the batch (frames are handled in order).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import can
import pytest
from can_rig import FakeClock, wait_for
from dbc_frames import DBC, Frames

from walkassist_ros.can.driver import WalkerBus
from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.faults import Fault, Level
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT, FORCE, Protocol


class Bench:
    """A WalkerBus (both drives and the force sensor) fed crafted frames on a virtual bus."""

    def __init__(self, a: can.BusABC, b: can.BusABC, clock: FakeClock, config: DriverConfig | None = None) -> None:
        """The driver on ``a``; the test's frames go out on ``b``."""
        self.frames = Frames()
        self.clock = clock
        self.bus = b
        self.reports: list[Fault] = []
        self.updates: list[tuple[str, Any]] = []
        cfg = config or DriverConfig(monitor_period=None, devices=(DRIVE_RIGHT, DRIVE_LEFT, FORCE))
        self.drv = WalkerBus(a, Protocol.load(), cfg, clock=clock, on_fault=self.reports.append,
                             on_update=lambda d, r: self.updates.append((d, r)))
        self._markers = 0
        self._hb_at = -math.inf

    def send(self, *msgs: can.Message) -> None:
        """Put ``msgs`` on the bus, then a force frame, and wait until the driver has handled all of them."""
        for m in msgs:
            self.bus.send(m)
        self.bus.send(self.frames.encode('HandleForce', Force=1.0))
        self._markers += 1
        n = self._markers
        assert wait_for(lambda: sum(1 for d, _ in self.updates if d == FORCE) >= n), 'driver did not handle the frames'

    def step(self, dt: float = 0.01, w_r: float = 1.0, w_l: float = 1.0, *, state: str = 'Operational',
             right: dict[str, int] | None = None, left: dict[str, int] | None = None,
             extra: tuple[can.Message, ...] = ()) -> None:
        """Advance ``dt`` s; both drives' feedback (status bits per wheel), heartbeats every 0.1 s; check."""
        self.clock.advance(dt)
        msgs: list[can.Message] = []
        if self.clock.t - self._hb_at >= 0.1 - 1e-9:
            self._hb_at = self.clock.t
            msgs += [self.frames.heartbeat('right', state), self.frames.heartbeat('left', state)]
        msgs += [self.frames.feedback('right', w_r, dt=dt, **(right or {})),
                 self.frames.feedback('left', w_l, dt=dt, **(left or {})), *extra]
        self.send(*msgs)
        self.drv.check()

    def run(self, duration: float, **kw: Any) -> None:
        """Steps of 10 ms for ``duration`` s."""
        for _ in range(round(duration / 0.01)):
            self.step(**kw)

    def raised(self, source: str | None = None) -> list[tuple[str, str, Level]]:
        """(source, kind, level) of the reports that raised or repeated a condition."""
        return [(f.source, f.kind, f.level) for f in self.reports
                if f.active and (source is None or f.source == source)]

    def close(self) -> None:
        """Stop the driver."""
        self.drv.stop()


@pytest.fixture
def bench(bus_pair: tuple[can.BusABC, can.BusABC], clock: FakeClock) -> Iterator[Bench]:
    """A bench warmed up for 0.2 s of nominal frames (both wheels at 1 rad/s)."""
    b = Bench(*bus_pair, clock)
    b.run(0.2)
    assert b.drv.healthy() and b.reports == [], b.reports
    yield b
    b.close()


def _commands(bus: can.BusABC, frames: Frames) -> list[Any]:
    out = []
    while (msg := bus.recv(0.0)) is not None:
        cmd = frames.decode_command(msg)
        if cmd is not None:
            out.append(cmd)
    return out


# --------------------------------------------------------------------------- hold, quantisation

def test_a_hold_request_goes_out_as_zero_torque_with_hold(bench: Bench) -> None:
    """Hold means zero torque: send_torque(-2, 1.5, hold=True) puts Torque=0, Hold=1 on both frames."""
    _commands(bench.bus, bench.frames)
    assert bench.drv.send_torque(-2.0, 1.5, hold=True)
    cmds = _commands(bench.bus, bench.frames)
    assert [(c.wheel, c.torque, c.hold) for c in cmds] == [('right', 0.0, True), ('left', 0.0, True)]
    assert bench.drv.last_command is not None and bench.drv.last_command[:3] == (0.0, 0.0, True)


def test_a_frame_never_carries_more_torque_than_commanded(bench: Bench) -> None:
    """The DBC's 1e-3 N m steps are taken toward zero: |frame torque| <= |command|."""
    _commands(bench.bus, bench.frames)
    assert bench.drv.send_torque(0.1787, -0.1787)
    r, l = _commands(bench.bus, bench.frames)  # noqa: E741
    assert r.torque == pytest.approx(0.178) and l.torque == pytest.approx(-0.178)
    assert bench.drv.send_torque(1.5, -0.003)
    r, l = _commands(bench.bus, bench.frames)  # noqa: E741
    assert r.torque == pytest.approx(1.5) and l.torque == pytest.approx(-0.003)  # exact steps stay exact


# --------------------------------------------------------------------------- drive status supervision

@pytest.mark.parametrize(('bits', 'kind', 'level', 'text'), [
    ({'Enabled': 0}, 'disabled', Level.ERROR, 'Enabled=0'),
    ({'WatchdogTripped': 1, 'BrakeEngaged': 1}, 'watchdog_tripped', Level.ERROR, 'WatchdogTripped'),
    ({'TorqueLimited': 1}, 'torque_limited', Level.WARN, 'TorqueLimited'),
    ({'FaultOvercurrent': 1}, 'device_fault', Level.ERROR, 'FaultOvercurrent'),
])
def test_drive_status_bits_raise_a_condition_naming_the_drive(bench: Bench, bits: dict[str, int], kind: str,
                                                              level: Level, text: str) -> None:
    """Each status bit of the right drive's feedback: a condition of drive_right with the bit's name."""
    bench.step(right=bits)
    got = [f for f in bench.reports if f.active and f.kind == kind]
    assert len(got) == 1 and got[0].source == DRIVE_RIGHT and got[0].level == level, bench.reports
    assert 'drive_right' in got[0].message and text in got[0].message
    assert bench.raised(DRIVE_LEFT) == []
    assert bench.drv.healthy() is (level < Level.ERROR)
    if kind != 'device_fault':  # the measurement itself is good: position and speed stay valid
        assert bench.drv.wheel(DRIVE_RIGHT).valid
    bench.run(0.15)
    assert bench.drv.healthy() and (DRIVE_RIGHT, kind) in [(f.source, f.kind) for f in bench.reports if not f.active]


def test_brake_engaged_is_a_fault_only_when_no_hold_was_asked(bench: Bench) -> None:
    """``BrakeEngaged`` after a hold request is expected; after a release it is an ERROR once the grace has passed."""
    assert bench.drv.send_torque(0.0, 0.0, hold=True)
    bench.run(0.05, right={'BrakeEngaged': 1}, left={'BrakeEngaged': 1})
    assert bench.reports == []
    assert bench.drv.send_torque(-0.5, -0.5, hold=False)
    bench.step(right={'BrakeEngaged': 1}, left={'BrakeEngaged': 1})  # 10 ms after the release: still releasing
    assert bench.reports == []
    bench.run(0.03, right={'BrakeEngaged': 1})
    got = [f for f in bench.reports if f.active]
    assert [(f.source, f.kind, f.level) for f in got] == [(DRIVE_RIGHT, 'brake_engaged', Level.ERROR)]
    assert 'no hold was asked' in got[0].message and not bench.drv.healthy()


@pytest.mark.parametrize('state', ['Boot', 'SafeStop', 'Fault'])
def test_heartbeat_states_other_than_operational_raise_an_error(bench: Bench, state: str) -> None:
    """A heartbeat saying Boot, SafeStop or Fault: an ERROR of both drives naming the state."""
    bench.run(0.1, state=state)
    for dev in (DRIVE_RIGHT, DRIVE_LEFT):
        got = [f for f in bench.reports if f.active and f.source == dev]
        assert got and all(f.level == Level.ERROR for f in got), bench.reports
        assert any(state in f.message and dev in f.message for f in got)
    assert not bench.drv.healthy()
    bench.run(0.35)
    assert bench.drv.healthy()


def test_heartbeat_silence_is_an_error_of_that_drive(bench: Bench) -> None:
    """No heartbeat of the left drive for 5 cycles (0.5 s): a timeout ERROR of drive_left."""
    for _ in range(60):
        bench.clock.advance(0.01)
        bench.send(bench.frames.feedback('right', 1.0), bench.frames.feedback('left', 1.0))
        if round(bench.clock.t * 100) % 10 == 0:
            bench.send(bench.frames.heartbeat('right'))
        bench.drv.check()
    assert (DRIVE_LEFT, 'timeout', Level.ERROR) in bench.raised()
    assert not any(f.source == DRIVE_RIGHT for f in bench.reports if f.active)


# --------------------------------------------------------------------------- position plausibility

def test_a_position_jump_the_velocity_cannot_explain_is_refused(bench: Bench) -> None:
    """17 rad in one 10 ms frame while the velocity says 2.5 rad/s: refused (ERROR), the position does not jump."""
    bench.run(0.05, w_r=2.5, w_l=2.5)
    before = bench.drv.wheel(DRIVE_RIGHT).position
    n = len(bench.updates)
    bench.frames.position['right'] += 17.0
    bench.step(w_r=2.5, w_l=2.5)
    got = [f for f in bench.reports if f.active and f.kind == 'implausible']
    assert [(f.source, f.level) for f in got] == [(DRIVE_RIGHT, Level.ERROR)]
    assert 'drive_right' in got[0].message
    assert not any(d == DRIVE_RIGHT for d, _ in bench.updates[n:]), 'the implausible frame was handed on'
    assert bench.drv.wheel(DRIVE_RIGHT).position == pytest.approx(before, abs=1e-3)
    assert not bench.drv.wheel(DRIVE_RIGHT).valid
    # a glitch: the next frames continue where the wheel was; accepted (two frame intervals), valid after the back-off
    bench.frames.position['right'] -= 17.0
    bench.run(0.12, w_r=2.5, w_l=2.5)
    w = bench.drv.wheel(DRIVE_RIGHT)
    assert w.valid and w.position == pytest.approx(before + 2.5 * 0.13, abs=0.01)


def test_a_lasting_position_offset_is_rebased_without_a_jump(bench: Bench) -> None:
    """An encoder that restarted elsewhere (three consistent frames): re-based, the unwrapped position goes on."""
    bench.run(0.05, w_r=2.5, w_l=2.5)
    before = bench.drv.wheel(DRIVE_RIGHT).position
    bench.frames.position['right'] += 17.0
    bench.run(0.2, w_r=2.5, w_l=2.5)
    w = bench.drv.wheel(DRIVE_RIGHT)
    assert w.valid and w.position == pytest.approx(before + 2.5 * 0.2, abs=0.05)
    assert (DRIVE_RIGHT, 'implausible', Level.ERROR) in bench.raised()


def test_after_a_rejected_burst_the_first_good_frame_is_used(bench: Bench) -> None:
    """Three frames with a bad CRC, then a good one: no counter warning, the good frame is handed on at once.

    The checksum condition's back-off counts from the good frame.
    """
    for _ in range(3):
        bench.clock.advance(0.01)
        bench.send(bench.frames.feedback('right', 1.0, corrupt=True), bench.frames.feedback('left', 1.0))
    assert (DRIVE_RIGHT, 'checksum', Level.ERROR) in bench.raised()
    n = len(bench.updates)
    t_good = bench.clock.advance(0.01)
    bench.send(bench.frames.feedback('right', 1.234), bench.frames.feedback('left', 1.0))
    rights = [r for d, r in bench.updates[n:] if d == DRIVE_RIGHT]
    assert len(rights) == 1 and rights[0].velocity == pytest.approx(1.234)
    assert not [f for f in bench.reports if f.kind == 'counter'], 'the first good frame was taken for a counter jump'
    bench.run(0.09)
    bench.drv.check(t_good + 0.105)
    assert bench.drv.wheel(DRIVE_RIGHT).valid, 'the back-off did not count from the first good frame'


# --------------------------------------------------------------------------- ids and CANopen neighbours

def test_dbc_ids_sit_where_cia_301_leaves_the_bus_free() -> None:
    """Every frame of the shipped DBC has a standard id in 0x101-0x17F; the DBC's version says so (2)."""
    frames = Frames()
    ids = {m.name: m.frame_id for m in frames.db.messages}
    assert all(0x101 <= i <= 0x17F and not m.is_extended_frame for i, m in zip(ids.values(), frames.db.messages))
    assert frames.db.version == 'walkassist_ros walker 2'
    assert DBC.read_text().startswith('VERSION "walkassist_ros walker 2"')


def _canopen_frames() -> list[can.Message]:
    """What CANopen nodes 1 and 2 (and a master) put on a bus: NMT, SYNC, EMCY, TPDOs, SDOs, heartbeats."""
    def m(fid: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)
    out = [m(0x000, b'\x01\x00'), m(0x080, b'')]
    for node in (1, 2):
        out += [m(0x700 + node, b'\x00'),  # boot-up
                m(0x700 + node, b'\x05'),  # heartbeat: operational
                m(0x080 + node, bytes(8)),  # EMCY
                m(0x180 + node, bytes(range(node, node + 8))),  # TPDO1
                m(0x280 + node, bytes(8)),  # TPDO2
                m(0x580 + node, b'\x43\x00\x10\x00\x92\x01\x02\x00')]  # SDO response
    return out


def test_canopen_nodes_1_and_2_on_the_same_bus_do_not_disturb_the_driver(bench: Bench) -> None:
    """Heartbeats of CANopen nodes (1 byte at 0x701/0x702) and TPDOs of nodes 1 and 2: at most an unknown-id WARN."""
    for _ in range(20):
        bench.step(extra=tuple(_canopen_frames()))
    assert {(s, k, lv) for s, k, lv in bench.raised()} == {('bus', 'unknown_id', Level.WARN)}
    assert bench.drv.healthy() and bench.drv.wheels().valid
