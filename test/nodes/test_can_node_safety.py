"""wheel_drives on simulated time against drives crafted with cantools: cyclic frames, timeouts, governor, supervision.

The test owns /clock: it steps simulated time by 1 ms and, at each step, first waits until the
driver's clock has it. The drives are the test's own (dbc_frames.py: cantools on
config/walker.dbc, the CRC computed here): feedback every 10 ms, heartbeats every 100 ms, an
imu message every 10 ms; every command frame that reaches the bus is decoded and stamped with
the step's simulated time. Whenever a frame is due (one repeat period after the last), the step
spins until it arrived (bounded by a generous wall-clock deadline), so the recorded times are
the driver's timing on simulated time, not the machine's (no timing assertions on wall time).
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mock_rig import ros, spin_until  # type: ignore[import-not-found]
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'can'))
from dbc_frames import Frames, TorqueFrame  # noqa: E402

from walkassist_ros.control.errors import ParameterError  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import to_time_msg  # noqa: E402
from walkassist_ros.nodes.wheel_drives import WheelDrives  # noqa: E402
from walkassist_ros.session.can_graph import can_bus_parameters  # noqa: E402
from walkassist_ros.sim.devices import WheelSample  # noqa: E402

OK, WARN, ERROR = (DiagnosticStatus.OK[0], DiagnosticStatus.WARN[0], DiagnosticStatus.ERROR[0])
T0 = 100.0
STEP = 0.001
_seq = itertools.count()
#: The largest gap [s] between torque frames the tests accept: the 10 ms DBC cycle, the driver's repeat guard
#: (2 %) and one simulation step.
MAX_GAP = 0.0125
#: The compensation envelope on flat ground with the defaults: (1/2) m g r * slope_margin [N m].
ENVELOPE = 0.5 * 30.0 * 9.81 * 0.0605 * 0.02


Schedule = Callable[[float], 'tuple[float, float, bool] | None']


@dataclass
class Sent:
    """A pair of torque frames (right, left) and the simulated time [s] at which they reached the bus."""

    t: float
    right: TorqueFrame
    left: TorqueFrame

    @property
    def hold(self) -> bool:
        return self.right.hold and self.left.hold

    @property
    def torques(self) -> tuple[float, float]:
        return self.right.torque, self.left.torque


@dataclass
class SimRig:
    """The driver, the test's clock, drives, controller and imu; :meth:`run` steps simulated time."""

    ex: Any
    driver: WheelDrives
    clock_pub: Any
    cmd_pub: Any
    imu_pub: Any
    bus: can.BusABC
    k: int = 0
    frames: Frames = field(default_factory=Frames)
    sent: list[Sent] = field(default_factory=list)
    wheel_states: list[tuple[float, JointState]] = field(default_factory=list)
    diag: list[tuple[float, str, int, str, dict[str, str]]] = field(default_factory=list)
    speeds: tuple[float, float] = (2.0, 2.0)
    status: tuple[dict[str, int], dict[str, int]] = field(default_factory=lambda: ({}, {}))
    state: str = 'Operational'
    heartbeats: bool = True
    fx: float = 0.0
    schedule: Schedule | None = None
    commands_at: list[float] = field(default_factory=list)
    _pending: list[TorqueFrame] = field(default_factory=list)
    _fb_done: int = 0
    #: Simulated time [s] at which the test proper begins (after the warm-up); schedules and windows count from it.
    origin: float = T0
    #: Feedback frames the driver's receive thread has finished with (its on_update returned).
    _handled: int = 0

    @property
    def t(self) -> float:
        return T0 + self.k * STEP

    def _frames_in(self) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            f = self.frames.decode_command(msg)
            if f is None:
                continue
            self._pending.append(f)
            if len(self._pending) == 2:
                r, l = self._pending  # noqa: E741
                assert (r.wheel, l.wheel) == ('right', 'left'), self._pending
                self.sent.append(Sent(self.t, r, l))
                self._pending = []

    def _wait(self, cond: Callable[[], bool], what: str) -> None:
        assert spin_until(self.ex, cond, deadline=10.0), f'{what} at t = {self.t - T0:.3f} s'

    def publish_clock(self) -> None:
        self.clock_pub.publish(Clock(clock=to_time_msg(self.t)))
        ns = round(self.t * 1e9)
        self._wait(lambda: self.driver.get_clock().now().nanoseconds >= ns, 'the driver clock did not follow /clock')

    def feedback(self, valid: bool = True) -> None:
        """Both drives' feedback now (and the heartbeats every 100 ms); wait until the driver handled them."""
        msgs = []
        if self.heartbeats and self.k % 100 == 10:
            msgs += [self.frames.heartbeat('right', self.state), self.frames.heartbeat('left', self.state)]
        msgs += [self.frames.feedback('right', self.speeds[0], **self.status[0]),
                 self.frames.feedback('left', self.speeds[1], **self.status[1])]
        self._fb_done += 2
        n = self._fb_done
        for m in msgs:
            self.bus.send(m)
        self._wait(lambda: self._handled >= n, 'the driver did not handle the feedback')

    def tick(self) -> None:
        """One step of simulated time (see the module docstring)."""
        self.k += 1
        self.publish_clock()
        if self.k % 10 == 0:
            self.feedback()
        if self.k % 10 == 5:
            msg = Imu()
            msg.header.stamp = to_time_msg(self.t)
            msg.linear_acceleration.x, msg.linear_acceleration.z = self.fx, 9.81
            c = self.driver.counts
            n = c.get('imu', 0) + c.get('refused_imu', 0)
            self.imu_pub.publish(msg)
            if 'imu' in c:  # (a driver without an imu subscription has nothing to wait for)
                self._wait(lambda: c['imu'] + c['refused_imu'] > n, 'imu not taken')
        cmd = self.schedule(self.t - self.origin) if self.schedule is not None else None
        if cmd is not None:
            self.command(*cmd)
        for _ in range(3):
            self.ex.spin_once(timeout_sec=0.0)
        self._frames_in()
        period = getattr(self.driver, 'repeat_period', None)  # (None: a driver without cyclic frames)
        if period is not None and self.sent and self.t - self.sent[-1].t >= period - 1e-9:
            n = len(self.sent)

            def arrived() -> bool:
                self._frames_in()
                return len(self.sent) > n
            self._wait(arrived, 'no torque frame one repeat period after the last')

    def command(self, tau_r: float, tau_l: float, hold: bool = False, stamp: float | None = None) -> None:
        """Publish a wheel_torque_cmd (stamped now) and wait until the driver took it."""
        msg = JointState()
        msg.header.stamp = to_time_msg(self.t if stamp is None else stamp)
        msg.name = list(topics.WHEEL_NAMES)
        msg.effort = [float(tau_r), float(tau_l)]
        msg.position = [0.0, 0.0] if hold else []
        c = self.driver.counts
        n = c['commands'] + c['refused_commands'] + c.get('non_finite_commands', 0)
        self.cmd_pub.publish(msg)
        self.commands_at.append(self.t)
        self._wait(lambda: c['commands'] + c['refused_commands'] + c.get('non_finite_commands', 0) > n,
                   'command not taken')
        self._frames_in()

    def run(self, duration: float) -> None:
        for _ in range(round(duration / STEP)):
            self.tick()

    def frames_between(self, t0: float, t1: float = math.inf) -> list[Sent]:
        return [s for s in self.sent if self.origin + t0 <= s.t < self.origin + t1]

    def gaps(self, t0: float, t1: float = math.inf) -> list[float]:
        ts = [s.t for s in self.frames_between(t0, t1)]
        return [b - a for a, b in zip(ts, ts[1:])]

    def saw(self, name: str, level: int, text: str = '', since: float = -math.inf) -> bool:
        return any(n == name and lv == level and text in m for t, n, lv, m, _ in self.diag if t >= since)


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    return f'{request.node.name}-{os.getpid()}-{next(_seq)}'


@pytest.fixture
def make_rig(channel: str) -> Iterator[Callable[..., SimRig]]:
    """A factory of a SimRig with extra driver parameters (name=value, dots as '__')."""
    with ros() as (ctx, ex, nodes):
        buses: list[can.BusABC] = []

        def make(**params: Any) -> SimRig:
            sim = Node('sim', context=ctx)
            nodes.append(sim)
            clock_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            clock_pub = sim.create_publisher(Clock, '/clock', clock_qos)
            cmd_pub = sim.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)
            imu_pub = sim.create_publisher(Imu, topics.IMU, topics.CONTROL_QOS)
            bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
            buses.append(bus)
            clock_pub.publish(Clock(clock=to_time_msg(T0)))
            overrides = [Parameter('use_sim_time', value=True), *can_bus_parameters('virtual', channel),
                         *[Parameter(k.replace('__', '.'), value=v) for k, v in params.items()]]
            driver = WheelDrives(context=ctx, parameter_overrides=overrides)
            nodes.append(driver)
            rig = SimRig(ex, driver, clock_pub, cmd_pub, imu_pub, bus)
            sim.create_subscription(JointState, topics.WHEEL_STATES, lambda m: rig.wheel_states.append((rig.t, m)),
                                    topics.CONTROL_QOS)

            def on_diag(msg: DiagnosticArray) -> None:
                for s in msg.status:
                    rig.diag.append((rig.t, s.name, s.level[0], s.message, {kv.key: kv.value for kv in s.values}))
            sim.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, 50)
            link = driver.can_drive.link.driver  # type: ignore[union-attr]
            inner = link.on_update

            def counted(device: str, reading: Any) -> None:
                try:
                    inner(device, reading)
                finally:
                    rig._handled += 1
            link.on_update = counted
            ex.add_node(sim)
            ex.add_node(driver)
            assert spin_until(ex, lambda: driver.count_subscribers('/clock') > 0 and sim.count_subscribers(
                topics.WHEEL_TORQUE_CMD) > 0 and driver.count_publishers(topics.IMU) > 0)
            rig.publish_clock()
            # warm-up: the driver starts before its clock has the simulated time (a 'silent since start'
            # fault and its back-off); 0.3 s of feedback without commands, then the test proper
            rig.run(0.3)
            rig.origin = rig.t
            return rig

        try:
            yield make
        finally:
            for b in buses:
                b.shutdown()


def every(period: float, tau_r: float, tau_l: float, hold: bool = False, start: float = 0.05,
          stop: float = math.inf) -> Schedule:
    """A controller at 1/period Hz from ``start`` to ``stop`` [s of the run]."""
    n = round(period / STEP)

    def sched(t: float) -> tuple[float, float, bool] | None:
        k = round(t / STEP)
        if start - 1e-9 <= t < stop and (k - round(start / STEP)) % n == 0:
            return tau_r, tau_l, hold
        return None
    return sched


# ------------------------------------------------------------------------------------- timing

@pytest.mark.parametrize('rate', [50.0, 8.0])
def test_torque_frames_are_cyclic_whatever_the_controller_rate(make_rig: Callable[..., SimRig], rate: float) -> None:
    """A 50 Hz or an 8 Hz controller: a torque frame every 10 ms (the DBC cycle), the drive watchdog never trips."""
    rig = make_rig()
    rig.schedule = every(1.0 / rate, -0.5, -0.3)
    rig.run(0.8)
    gaps = rig.gaps(0.05)
    assert gaps and max(gaps) <= MAX_GAP, max(gaps)
    assert min(gaps) > 0.0
    after = rig.frames_between(0.05)
    if rate == 50.0:  # every command within the command timeout: the latest command, held, never the brake
        assert all(s.torques == pytest.approx((-0.5, -0.3)) and not s.hold for s in after)
    else:  # 125 ms between commands: the command while fresh, zero torque and hold after the 50 ms timeout
        assert {s.hold for s in after} == {True, False}
        assert all(s.hold or s.torques == pytest.approx((-0.5, -0.3)) for s in after)


def test_when_the_controller_stops_hold_frames_come_well_before_the_drive_watchdog(
        make_rig: Callable[..., SimRig]) -> None:
    """100 Hz commands, then none: the last command repeated, then zero torque + hold 50 ms after it (< 100 ms)."""
    rig = make_rig()
    rig.schedule = every(0.01, -0.5, -0.5, stop=0.3)
    rig.run(0.5)
    last = rig.commands_at[-1]
    first_hold = next(s for s in rig.sent if s.t > last and s.hold)
    assert first_hold.torques == (0.0, 0.0)
    assert first_hold.t - last <= 0.05 + MAX_GAP  # command_timeout + one cycle, well before the drives' 0.1 s
    between = [s for s in rig.sent if last <= s.t < first_hold.t]
    assert len(between) >= 4 and all(s.torques == pytest.approx((-0.5, -0.5)) and not s.hold for s in between)
    assert max(rig.gaps(0.05)) <= MAX_GAP
    assert all(s.hold for s in rig.sent if s.t >= first_hold.t)
    assert rig.saw('wheel_drives: command', ERROR, 'holding brake')


def test_command_timeout_parameters_keep_a_margin_below_the_drive_watchdog(make_rig: Callable[..., SimRig]) -> None:
    """command_timeout 0.05 s by default; a value leaving less than two cycles below drive_watchdog is refused."""
    rig = make_rig()
    d = rig.driver
    assert d.get_parameter('command_timeout').value == pytest.approx(0.05)
    assert d.get_parameter('drive_watchdog').value == pytest.approx(0.1)
    assert d.describe_parameter('drive_watchdog').read_only
    assert 'drives' in d.describe_parameter('drive_watchdog').description
    res = d.set_parameters([Parameter('command_timeout', value=0.09)])[0]
    assert not res.successful and 'drive_watchdog' in res.reason
    assert d.set_parameters([Parameter('command_timeout', value=0.08)])[0].successful
    assert not d.set_parameters([Parameter('drive_watchdog', value=0.5)])[0].successful
    for desc in (d.describe_parameter(n) for n in ('command_timeout', 'drive_watchdog', 'governor.slope_margin')):
        r = desc.floating_point_range[0]
        assert math.isfinite(r.from_value) and math.isfinite(r.to_value) and r.to_value < 1e6
    with pytest.raises(ParameterError, match='drive_watchdog'):
        WheelDrives(context=d.context, node_name='bad_driver', parameter_overrides=[
            Parameter('command_timeout', value=0.095), *can_bus_parameters('virtual', 'unused-bad')])


def test_a_non_finite_command_gives_zero_torque_and_hold_at_once(make_rig: Callable[..., SimRig]) -> None:
    """A NaN effort: the frames of that very instant are zero torque + hold, with an ERROR; a valid command releases."""
    rig = make_rig()
    rig.schedule = every(0.01, -0.5, -0.5, stop=0.2)
    rig.run(0.21)
    rig.schedule = None
    rig.command(math.nan, -0.5)
    now = [s for s in rig.sent if s.t == rig.t]
    assert now and now[-1].hold and now[-1].torques == (0.0, 0.0)
    assert rig.driver.counts['non_finite_commands'] == 1
    rig.run(0.02)
    assert all(s.hold for s in rig.frames_between(0.21))
    assert spin_until(rig.ex, lambda: rig.saw('wheel_drives: command', ERROR, 'non-finite'))
    rig.command(-0.5, -0.5)
    assert not rig.sent[-1].hold and rig.sent[-1].torques == pytest.approx((-0.5, -0.5))


def test_a_hold_request_with_an_effort_sends_zero_torque(make_rig: Callable[..., SimRig]) -> None:
    """Hold means zero torque: a braking effort (-2 N m, which the governor allows) with hold goes out as 0 + hold."""
    rig = make_rig()
    rig.schedule = every(0.01, -2.0, -2.0, hold=True)
    rig.run(0.2)
    after = rig.frames_between(0.06)
    assert after and all(s.hold and s.torques == (0.0, 0.0) for s in after)


# ------------------------------------------------------------------------------------- governor

def test_the_governor_limits_a_driving_command_to_the_envelope(make_rig: Callable[..., SimRig]) -> None:
    """+10 N m while both wheels turn forward on flat ground: at most the envelope (0.178 N m) leaves, counted."""
    rig = make_rig()
    rig.schedule = every(0.01, 10.0, 10.0)
    rig.run(1.2)
    after = rig.frames_between(0.1)
    assert after and all(0.0 < s.right.torque <= ENVELOPE and 0.0 < s.left.torque <= ENVELOPE for s in after)
    assert max(s.right.torque for s in after) == pytest.approx(ENVELOPE, abs=2e-3)
    c = rig.driver.governor.counts
    assert c['clipped'] >= len(after) - 2 and c['dissipative'] >= len(after)
    reports = [v for _, n, lv, _, v in rig.diag if n == 'wheel_drives: governor' and lv == WARN]
    assert reports and int(reports[-1]['clipped']) > 0


def test_passive_mode_gives_no_positive_torque_at_positive_speed(make_rig: Callable[..., SimRig]) -> None:
    """mode: passive: the same +10 N m command leaves as zero torque (brakes only)."""
    rig = make_rig(mode='passive')
    rig.schedule = every(0.01, 10.0, 10.0)
    rig.run(0.3)
    after = rig.frames_between(0.06)
    assert after and all(s.torques == (0.0, 0.0) for s in after)


def test_each_repeat_is_re_governed_with_the_freshest_speeds(make_rig: Callable[..., SimRig]) -> None:
    """A 20 Hz brake command (-1 N m) held while the wheels start to roll backwards is governed per repeat.

    The repeats stop braking the wheels into reverse (|tau| within the envelope) before the controller
    speaks again.
    """
    rig = make_rig()
    rig.schedule = every(0.05, -1.0, -1.0)
    rig.run(0.2)
    assert rig.sent[-1].torques == pytest.approx((-1.0, -1.0))
    n_cmd = len(rig.commands_at)
    rig.speeds = (-2.0, -2.0)
    rig.run(0.03)
    reversed_at = rig.origin + 0.21
    later = [s for s in rig.sent if s.t >= reversed_at]
    assert later and all(s.right.torque >= -ENVELOPE and s.left.torque >= -ENVELOPE for s in later)
    assert len(rig.commands_at) - n_cmd <= 1 and len(later) >= 2


# ------------------------------------------------------------------------------------- supervision

@pytest.mark.parametrize(('status', 'state', 'text', 'level'), [
    ({'Enabled': 0}, 'Operational', 'Enabled=0', ERROR),
    ({'BrakeEngaged': 1}, 'Operational', 'BrakeEngaged', ERROR),
    ({'WatchdogTripped': 1, 'BrakeEngaged': 1}, 'Operational', 'WatchdogTripped', ERROR),
    ({'FaultOvertemp': 1}, 'Operational', 'FaultOvertemp', ERROR),
    ({}, 'SafeStop', 'SafeStop', ERROR),
    ({}, 'Boot', 'Boot', ERROR),
    ({'TorqueLimited': 1}, 'Operational', 'TorqueLimited', WARN),
])
def test_drive_status_is_supervised(make_rig: Callable[..., SimRig], status: dict[str, int], state: str, text: str,
                                    level: int) -> None:
    """Each status of the right drive: a diagnostic naming it; ERROR: safe state (zero torque + hold) and effort 0."""
    rig = make_rig()
    rig.schedule = every(0.01, -0.5, -0.5)
    rig.run(0.3)
    assert not rig.sent[-1].hold and rig.driver.safe_state is None
    rig.status = (status, {})
    rig.state = state
    t_bad = rig.t
    rig.run(0.25)
    assert rig.saw('wheel_drives: can/drive_right', level, text), [d[1:4] for d in rig.diag if 'drive_right' in d[1]]
    assert any('drive_right' in m for _, n, _, m, _ in rig.diag if n == 'wheel_drives: can/drive_right')
    states = [m for t, m in rig.wheel_states if t > t_bad + 0.011]
    if level == ERROR:
        assert rig.saw('wheel_drives: safe_state', ERROR)
        # zero torque + hold from the frame that showed it, at least for the CAN layer's back-off (0.1 s; a
        # drive that still says so when the node tries again after it is held again, with a doubled back-off)
        first = next(s for s in rig.sent if s.t > t_bad and s.hold)
        assert first.t - t_bad <= 0.1 + MAX_GAP  # the heartbeat states show at the next heartbeat (100 ms)
        window = [s for s in rig.sent if first.t <= s.t < first.t + 0.09]
        assert len(window) >= 8 and all(s.hold and s.torques == (0.0, 0.0) for s in window)
        assert all(m.effort[0] == 0.0 for m in states)  # (a drive with a Fault bit publishes nothing at all)
    else:
        late = [s for s in rig.sent if s.t > t_bad + 0.11]
        assert not rig.saw('wheel_drives: safe_state', ERROR, since=t_bad)
        assert late and all(s.torques == pytest.approx((-0.5, -0.5)) for s in late)
        assert states and all(m.effort[0] == pytest.approx(-0.5) for m in states)


def test_effort_is_zero_at_once_when_the_drive_says_it_does_not_apply_torque(make_rig: Callable[..., SimRig]) -> None:
    """The wheel_states of the very feedback frame that reports Enabled=0 (or BrakeEngaged, WatchdogTripped) say 0."""
    rig = make_rig()
    rig.schedule = every(0.01, -0.5, -0.4)
    rig.run(0.2)
    for bits in ({'Enabled': 0}, {'WatchdogTripped': 1}, {'BrakeEngaged': 1}):
        rig.status = ({}, bits)
        n = len(rig.wheel_states)
        rig.run(0.01)
        assert spin_until(rig.ex, lambda n=n: len(rig.wheel_states) > n)  # type: ignore[misc]
        m = rig.wheel_states[n][1]
        assert m.effort[1] == 0.0, (bits, list(m.effort))
        rig.status = ({}, {})
        rig.run(0.3)


def test_heartbeat_silence_puts_the_driver_in_its_safe_state(make_rig: Callable[..., SimRig]) -> None:
    """No heartbeat for 5 cycles: ERROR naming the drive, zero torque + hold."""
    rig = make_rig()
    rig.schedule = every(0.01, -0.5, -0.5)
    rig.run(0.2)
    rig.heartbeats = False
    rig.run(0.7)
    assert rig.saw('wheel_drives: can/drive_right', ERROR, 'Heartbeat')
    assert rig.sent[-1].hold


# ------------------------------------------------------------------------------------- external drives

class ScriptedDrive:
    """An external WheelDrive: both wheels at ``speed`` rad/s; records the commands it gets."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self.commands: list[tuple[float, float, bool]] = []
        self.angle = 0.0

    def read(self) -> WheelSample:
        self.angle += 0.005 * self.speed
        return WheelSample(None, (self.angle, self.angle), (self.speed, self.speed), (0.0, 0.0))

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        self.commands.append((tau_r, tau_l, hold))


def test_an_external_drive_gets_governed_commands_and_repeats() -> None:
    """With ``source: external``, +10 N m at a positive speed reaches the drive in the envelope; repeats follow."""
    drive = ScriptedDrive(2.0)
    with ros() as (ctx, ex, nodes):
        driver = WheelDrives(drive, context=ctx)
        sim = Node('sim', context=ctx)
        pub = sim.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)
        nodes += [driver, sim]
        for n in nodes:
            ex.add_node(n)
        assert spin_until(ex, lambda: driver.count_publishers(topics.WHEEL_TORQUE_CMD) > 0)

        def send() -> None:
            msg = JointState(name=list(topics.WHEEL_NAMES), effort=[10.0, 10.0])
            msg.header.stamp = driver.get_clock().now().to_msg()
            pub.publish(msg)
        for _ in range(3):
            n = driver.counts['commands']
            send()
            assert spin_until(ex, lambda n=n: driver.counts['commands'] > n)  # type: ignore[misc]
        n_cmd, n_out = driver.counts['commands'], len(drive.commands)
        assert spin_until(ex, lambda: len(drive.commands) >= n_out + 2 or driver.timed_out)
        assert driver.counts['commands'] == n_cmd
        driving = [c for c in drive.commands if not c[2]]
        assert driving and all(0.0 <= c[0] <= ENVELOPE + 1e-9 and 0.0 <= c[1] <= ENVELOPE + 1e-9 for c in driving)
        assert driver.governor.counts['clipped'] >= 3
        assert spin_until(ex, lambda: driver.timed_out and drive.commands[-1] == (0.0, 0.0, True))
