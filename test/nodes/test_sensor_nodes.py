"""force_sensor, slope_sensor and wheel_drives: topic side over scripted sources, and over the mock's devices.

Each node publishes valid data, refuses invalid values (nothing invalid reaches a topic),
reports a silent device on /diagnostics and recovers. The scripted sources switch mode; the
test spins until the expected effect shows (bounded by a generous deadline, no timing assertions).
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from mock_rig import Probe, mock, ros, spin_until  # type: ignore[import-not-found]
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import to_sec
from walkassist_ros.nodes.force_sensor import ForceSensor
from walkassist_ros.nodes.slope_sensor import SlopeSensor
from walkassist_ros.nodes.sources import ForceSource, ImuSource, WheelDrive
from walkassist_ros.nodes.wheel_drives import WheelDrives
from walkassist_ros.nodes.wheel_messages import parse_torque_command, torque_command
from walkassist_ros.sim.devices import ForceSample, ImuSample, WheelSample
from walkassist_ros.sim.user import UserForce

ERROR = DiagnosticStatus.ERROR[0]
OK = DiagnosticStatus.OK[0]


class Scripted:
    """A source whose reading depends on ``mode``: a dict of mode -> sample (None: silent)."""

    def __init__(self, samples: dict[str, Any], mode: str = 'valid') -> None:
        self.samples = samples
        self.mode = mode
        self.reads = 0
        self.commands: list[tuple[float, float, bool]] = []

    def read(self) -> Any:
        self.reads += 1
        return self.samples[self.mode]

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        self.commands.append((tau_r, tau_l, hold))


def statuses(probe: Probe, name: str) -> list[tuple[int, str]]:
    return [(lvl, text) for n, lvl, text in probe.diag if n == name]


def saw(probe: Probe, name: str, level: int, text: str) -> bool:
    return any(lvl == level and text in msg for lvl, msg in statuses(probe, name))


def _sensor_cycle(ex: Any, probe: Probe, source: Scripted, name: str, received: list[Any],
                  bad_modes: tuple[str, ...]) -> None:
    """Valid -> each bad mode (refused, nothing published) -> silent (reported) -> valid (recovered)."""
    assert spin_until(ex, lambda: len(received) >= 5)
    for mode in bad_modes:
        source.mode = mode
        reads, n_before = source.reads, len(received)
        assert spin_until(ex, lambda r=reads: source.reads >= r + 5)  # type: ignore[misc]
        assert spin_until(ex, lambda: saw(probe, name, ERROR, 'refused'))
        source.mode = 'valid'
        assert spin_until(ex, lambda n=n_before: len(received) > n + 2)  # type: ignore[misc]
    source.mode = 'silent'
    assert spin_until(ex, lambda: saw(probe, name, ERROR, 'silent'))
    n_silent = len(received)
    source.mode = 'valid'
    assert spin_until(ex, lambda: len(received) > n_silent and statuses(probe, name)[-1][0] == OK)


def test_force_sensor_publishes_valid_readings_refuses_bad_ones_and_reports_silence() -> None:
    src = Scripted({'valid': ForceSample(None, 12.5), 'nan': ForceSample(None, math.nan),
                    'inf': ForceSample(None, math.inf), 'range': ForceSample(None, 5000.0), 'silent': None})
    assert isinstance(src, ForceSource)
    with ros() as (ctx, ex, nodes):
        node = ForceSensor(src, context=ctx)
        probe = Probe(ctx)
        nodes += [node, probe]
        ex.add_node(node)
        ex.add_node(probe)
        _sensor_cycle(ex, probe, src, 'force_sensor: device', probe.force, ('nan', 'inf', 'range'))
        assert all(f.wrench.force.x == 12.5 for f in probe.force)  # nothing invalid reached the topic
        assert all(f.header.frame_id == topics.FRAME_BASE and to_sec(f.header.stamp) > 0 for f in probe.force)
        assert node.counts['refused'] >= 15
        # a run-time parameter change is validated
        res = node.set_parameters([Parameter('max_force', value=-1.0)])
        assert not res[0].successful and 'max_force' in res[0].reason
        assert node.get_parameter('max_force').value == 300.0


def test_slope_sensor_publishes_imu_refuses_bad_readings_and_reports_silence() -> None:
    g = 9.81
    src = Scripted({'valid': ImuSample(None, (0.5, 0.0, g), (0.0, 0.0, 0.1)),
                    'nan': ImuSample(None, (math.nan, 0.0, g), (0.0, 0.0, 0.0)),
                    'range': ImuSample(None, (0.0, 0.0, 100.0), (0.0, 0.0, 0.0)),
                    'gyro': ImuSample(None, (0.0, 0.0, g), (0.0, 0.0, 50.0)), 'silent': None})
    assert isinstance(src, ImuSource)
    with ros() as (ctx, ex, nodes):
        node = SlopeSensor(src, context=ctx)
        probe = Probe(ctx)
        nodes += [node, probe]
        ex.add_node(node)
        ex.add_node(probe)
        _sensor_cycle(ex, probe, src, 'slope_sensor: device', probe.imu, ('nan', 'range', 'gyro'))
        for imu in probe.imu:
            assert (imu.linear_acceleration.x, imu.linear_acceleration.z, imu.angular_velocity.z) == (0.5, g, 0.1)
            assert imu.orientation_covariance[0] == -1.0 and imu.linear_acceleration_covariance[0] > 0.0
        # an accelerometer-only device: angular velocity marked as not measured
        src.samples['valid'] = ImuSample(None, (0.0, 0.0, g))
        n = len(probe.imu)
        assert spin_until(ex, lambda: len(probe.imu) > n + 1)
        assert probe.imu[-1].angular_velocity_covariance[0] == -1.0


class Commander(Node):
    """Publishes torque commands stamped with its clock (or as given)."""

    def __init__(self, ctx: Any) -> None:
        super().__init__('commander', context=ctx)
        self.pub = self.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)

    def send(self, tau_r: float, tau_l: float, hold: bool = False, *, stamp: Any = None, **fields: Any) -> None:
        msg = torque_command(stamp if stamp is not None else self.get_clock().now().to_msg(), tau_r, tau_l, hold)
        for key, value in fields.items():
            setattr(msg, key, value)
        self.pub.publish(msg)


def test_torque_command_helpers_round_trip_and_refuse_malformed_messages() -> None:
    msg = torque_command(12.5, 1.0, -2.0, hold=True)
    req = parse_torque_command(msg)
    assert not isinstance(req, str) and (req.tau_r, req.tau_l, req.hold, req.stamp) == (1.0, -2.0, True, 12.5)
    swapped = JointState(name=['wheel_left', 'wheel_right'], effort=[3.0, 4.0])
    req = parse_torque_command(swapped)
    assert not isinstance(req, str) and (req.tau_r, req.tau_l, req.hold) == (4.0, 3.0, False)
    for bad in (JointState(name=['wheel_right'], effort=[1.0]),
                JointState(name=list(topics.WHEEL_NAMES), effort=[1.0]),
                JointState(name=list(topics.WHEEL_NAMES), effort=[1.0, math.nan]),
                JointState(name=['wheel_right', 'wheel_right'], effort=[1.0, 1.0]),
                JointState(name=list(topics.WHEEL_NAMES), effort=[1.0, 1.0], position=[0.0])):
        assert isinstance(parse_torque_command(bad), str)


def test_wheel_drives_limits_commands_holds_on_timeout_and_publishes_checked_feedback() -> None:
    # the right wheel turns backwards, the left forwards: the safety governor lets a positive right and a
    # negative left torque through (each brakes or stays within the limit)
    feedback = WheelSample(None, (1.0, 2.0), (-0.5, 0.6), (0.1, 0.2))
    drive = Scripted({'valid': feedback, 'nan': WheelSample(None, (1.0, math.nan), (-0.5, 0.6), (0.1, 0.2)),
                      'range': WheelSample(None, (1.0, 2.0), (500.0, 0.6), (0.1, 0.2)), 'silent': None})
    assert isinstance(drive, WheelDrive)
    with ros() as (ctx, ex, nodes):
        node = WheelDrives(drive, context=ctx)
        probe = Probe(ctx)
        cmd = Commander(ctx)
        nodes += [node, probe, cmd]
        for n in nodes:
            ex.add_node(n)
        assert drive.commands[0] == (0.0, 0.0, True)  # safe before any command
        # commands: limited, hold passed on
        assert spin_until(ex, lambda: node.count_publishers(topics.WHEEL_TORQUE_CMD) > 0
                          and cmd.pub.get_subscription_count() > 0)
        cmd.send(25.0, -3.0)
        assert spin_until(ex, lambda: drive.commands[-1] == (10.0, -3.0, False))
        cmd.send(1.0, -1.0, hold=True)
        assert spin_until(ex, lambda: drive.commands[-1] == (1.0, -1.0, True))
        # malformed, unstamped and stale commands are refused and not applied; a non-finite one holds at once
        n_cmds = len(drive.commands)
        cmd.send(math.nan, 1.0)
        cmd.send(1.0, 1.0, name=['wheel_right', 'caster'])
        cmd.send(2.0, 2.0, stamp=torque_command(0.0, 0, 0).header.stamp)
        cmd.send(3.0, 3.0, stamp=torque_command(1.0, 0, 0).header.stamp)
        assert spin_until(ex, lambda: node.counts['refused_commands'] == 3 and node.counts['non_finite_commands'] == 1)
        assert all(c[2] or abs(c[0]) <= 10.0 for c in drive.commands[n_cmds:])
        assert (2.0, 2.0, False) not in drive.commands and (3.0, 3.0, False) not in drive.commands
        # the watchdog: no valid command for 0.1 s gives zero torque and the holding brake
        assert spin_until(ex, lambda: node.timed_out and drive.commands[-1] == (0.0, 0.0, True))
        assert spin_until(ex, lambda: saw(probe, 'wheel_drives: command', ERROR, 'holding brake'))
        cmd.send(0.5, -0.5)
        assert spin_until(ex, lambda: drive.commands[-1] == (0.5, -0.5, False) and not node.timed_out)

        def commanding() -> bool:  # a controller that goes on (one command alone times out after 0.05 s)
            cmd.send(0.5, -0.5)
            return statuses(probe, 'wheel_drives: command')[-1][0] == OK
        assert spin_until(ex, commanding)
        # feedback: published when valid, refused when not, silence reported, recovery
        _sensor_cycle(ex, probe, drive, 'wheel_drives: drive', probe.wheel, ('nan', 'range'))
        assert all(tuple(w.position) == (1.0, 2.0) and tuple(w.velocity) == (-0.5, 0.6) for w in probe.wheel)
        assert all(list(w.name) == list(topics.WHEEL_NAMES) for w in probe.wheel)


class WheelAnswerer(Node):
    """Answers each wheel state with zero torque, stamped like it (on sim time)."""

    def __init__(self, ctx: Any) -> None:
        super().__init__('answerer', context=ctx, parameter_overrides=[Parameter('use_sim_time', value=True)])
        self.pub = self.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)
        self.create_subscription(JointState, topics.WHEEL_STATES,
                                 lambda m: self.pub.publish(torque_command(m.header.stamp, 0.0, 0.0)),
                                 topics.CONTROL_QOS)


def test_driver_and_sensor_nodes_on_the_mock_devices_with_a_dropout() -> None:
    """The real force_sensor, slope_sensor and wheel_drives read the mock's devices on sim time."""
    sim = [Parameter('use_sim_time', value=True)]
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, interface='devices', real_time=True)
        force = ForceSensor(m.force_source(), context=ctx, parameter_overrides=sim)
        slope = SlopeSensor(m.imu_source(), context=ctx, parameter_overrides=sim)
        driver = WheelDrives(m.wheel_drive(), context=ctx, parameter_overrides=sim)
        answerer = WheelAnswerer(ctx)
        probe = Probe(ctx, sim_time=True)
        nodes += [m, force, slope, driver, answerer, probe]
        for n in nodes:
            ex.add_node(n)
        assert spin_until(ex, lambda: m.walker.t >= 0.5 and len(probe.force) > 20)
        assert len(probe.imu) > 20 and len(probe.wheel) > 20
        assert m.counts['commands'] > 20 and not m.walker.watchdog_tripped()
        f = probe.force[-1]
        assert f.wrench.force.x == pytest.approx(UserForce()(to_sec(f.header.stamp) - 1.0))
        assert probe.imu[-1].linear_acceleration.z == pytest.approx(9.81, rel=1e-2)
        s = m.true_state()
        assert not s.locked and s.y > 0.0  # the user pushes, the driver passes zero torque on
        assert probe.wheel[-1].velocity[0] > 0.0
        # the force sensor falls silent for 0.3 s of walk time: reported, then recovered
        t0 = m.walker.t + 0.05
        res = m.set_parameters([Parameter('faults.dropout.topic', value='user_force'),
                                Parameter('faults.dropout.start', value=t0),
                                Parameter('faults.dropout.duration', value=0.3)])
        assert all(r.successful for r in res)
        assert spin_until(ex, lambda: saw(probe, 'force_sensor: device', ERROR, 'silent'))
        assert spin_until(ex, lambda: m.walker.t > t0 + 0.4)
        assert spin_until(ex, lambda: statuses(probe, 'force_sensor: device')[-1][0] == OK)
        gap = [to_sec(x.header.stamp) - 1.0 for x in probe.force]
        assert not [t for t in gap if t0 + 1e-6 < t < t0 + 0.3 - 1e-6]


def test_the_old_executable_warns_and_runs_the_node_under_its_old_name() -> None:
    """``can_driver`` (deprecated alias of wheel_drives): a deprecation warning, the node named can_driver."""
    import os
    import selectors
    import signal
    import subprocess
    import sys
    import time

    code = 'import sys; from walkassist_ros.nodes.wheel_drives import deprecated_main; sys.exit(deprecated_main())'
    proc = subprocess.Popen([sys.executable, '-c', code, '--ros-args', '-p', 'source:=can',
                             '-p', 'bus.interface:=virtual', '-p', f'bus.channel:=alias-{os.getpid()}'],
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    err = ''
    try:
        assert proc.stderr is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stderr, selectors.EVENT_READ)
        deadline = time.monotonic() + 60.0  # generous: only what it prints is asserted
        while time.monotonic() < deadline and not ('deprecated' in err and '[can_driver]' in err):
            if sel.select(timeout=0.5):
                line = proc.stderr.readline()
                if not line:
                    break
                err += line
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=20)
        err += rest or ''
    finally:
        if proc.poll() is None:
            proc.kill()
    assert 'can_driver: warning: the executable can_driver is deprecated' in err, err
    assert '[can_driver]' in err, err  # the node's own log lines carry its (old) name
    assert '`ros2 run walkassist_ros wheel_drives`' in err
