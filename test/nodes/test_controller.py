"""mpc_controller at topic level: parameters, torques from wheel states, and its safety behaviour.

Pattern of rclpy's test_executor.py: a private Context per test, the nodes built on it,
executor.shutdown() and rclpy.shutdown(context=ctx) in finally. The harness owns the
simulated time (it publishes /clock), so that message ages are exact.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from walkassist_ros.control.guidance import Guidance  # noqa: E402
from walkassist_ros.control.law import gravity_torque  # noqa: E402
from walkassist_ros.control.params import Config  # noqa: E402
from walkassist_ros.control.path import Pose2D  # noqa: E402
from walkassist_ros.control.slope import specific_force  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import to_time_msg  # noqa: E402
from walkassist_ros.nodes.diagnostics import ERROR, OK  # noqa: E402
from walkassist_ros.nodes.mpc_controller import MpcController  # noqa: E402
from walkassist_ros.nodes.planner import route_message  # noqa: E402

CFG = Config()
R, B = CFG.robot.wheel_radius, CFG.robot.half_track
START = Pose2D(0.0, 0.0, math.pi / 2)
GOAL = Pose2D(6.0, 6.0, math.pi / 2)
DT = 0.005  # s, sample period of the harness (200 Hz)


class Harness:
    """Drives the controller: /clock, user_force, imu, wheel_states, waypoints; records its outputs."""

    def __init__(self, ctx: rclpy.context.Context, overrides: list[Parameter] | None = None) -> None:
        self.ctl = MpcController(context=ctx, parameter_overrides=[
            Parameter('use_sim_time', value=True), Parameter('initial_pose.x', value=START.x),
            Parameter('initial_pose.y', value=START.y), Parameter('initial_pose.theta', value=START.theta),
            *(overrides or [])])
        self.node = rclpy.create_node('harness', context=ctx)
        n = self.node
        self.clock = n.create_publisher(Clock, topics.CLOCK, 10)
        self.wheels = n.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS)
        self.force = n.create_publisher(WrenchStamped, topics.USER_FORCE, topics.CONTROL_QOS)
        self.imu = n.create_publisher(Imu, topics.IMU, topics.CONTROL_QOS)
        self.route = n.create_publisher(Path, topics.WAYPOINTS, topics.LATCHED_QOS)
        self.cmds: list[JointState] = []
        self.status: list[DiagnosticStatus] = []
        self.diags: list[DiagnosticArray] = []
        self.odom: list[Odometry] = []
        n.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self.cmds.append, topics.CONTROL_QOS)
        n.create_subscription(DiagnosticStatus, topics.GUIDANCE_STATUS, self.status.append, topics.CONTROL_QOS)
        n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.diags.append, 100)
        n.create_subscription(Odometry, topics.ODOM, self.odom.append, topics.CONTROL_QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.ctl)
        self.ex.add_node(n)
        self.t = 1.0
        self.v = 0.0
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (self.wheels.get_subscription_count() < 1
                                               or self.clock.get_subscription_count() < 1):
            self.ex.spin_once(timeout_sec=0.01)

    def send_route(self) -> None:
        g = Guidance(CFG)
        path = g.plan_route(START, GOAL)
        self.route.publish(route_message(path, to_time_msg(self.t), lambda y: g.terrain.eval_scalar(y)[0]))
        deadline = time.monotonic() + 5.0
        while not self.ctl.guidance.route and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.01)
        assert self.ctl.guidance.route

    def tick(self, *, force: float | None = 10.0, imu: bool = True, wheels: bool = True,
             alpha: float = 0.0, w: tuple[float, float] | None = None) -> JointState | None:
        """Advance the clock by DT and publish the samples of that instant; return the answering command."""
        self.t += DT
        stamp = to_time_msg(self.t)
        self.clock.publish(Clock(clock=stamp))
        if force is not None:
            f = WrenchStamped()
            f.header.stamp = stamp
            f.wrench.force.x = force
            self.force.publish(f)
        if imu:
            msg = Imu()
            msg.header.stamp = stamp
            theta = self.ctl.pose[2]
            msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = specific_force(
                alpha, theta, 0.0, self.v, 0.0, CFG.robot.gravity)
            msg.orientation_covariance[0] = -1.0
            self.imu.publish(msg)
        n_before = len(self.cmds)
        if wheels:
            js = JointState()
            js.header.stamp = stamp
            js.name = list(topics.WHEEL_NAMES)
            wr, wl = w if w is not None else (self.v / R, self.v / R)
            js.velocity = [wr, wl]
            js.position = []  # no encoder positions: the odometry dead-reckons from the speeds
            self.wheels.publish(js)
        deadline = time.monotonic() + (2.0 if wheels else 0.02)
        while time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.005)
            if wheels and any(c.header.stamp == stamp for c in self.cmds[n_before:]):
                break
        for c in self.cmds[n_before:]:
            if c.header.stamp == stamp:
                return c
        return self.cmds[-1] if len(self.cmds) > n_before else None

    def diag(self, what: str) -> tuple[int, str] | None:
        """Latest (level, message) of status '<mpc_controller>: what' seen on /diagnostics."""
        end = time.monotonic() + 0.05  # let the diagnostics published with the last command arrive
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)
        name = f'mpc_controller: {what}'
        for arr in reversed(self.diags):
            for st in arr.status:
                if st.name == name:
                    return st.level[0] if isinstance(st.level, bytes) else int(st.level), st.message
        return None

    def last_action(self) -> str:
        kv = {k.key: k.value for k in self.status[-1].values}
        return kv['action']


def run_harness(cls: type[Harness] = Harness, overrides: list[Parameter] | None = None) -> Iterator[Harness]:
    """A harness of ``cls`` on a private Context, torn down after the ``yield``."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    h: Harness | None = None
    try:
        h = cls(ctx, overrides)
        yield h
    finally:
        if h is not None:
            h.ex.shutdown()
            h.ctl.destroy_node()
            h.node.destroy_node()
        rclpy.shutdown(context=ctx)


@pytest.fixture
def harness() -> Iterator[Harness]:
    yield from run_harness()


def _level(code: bytes) -> int:
    return code[0]


# -- parameters ---------------------------------------------------------------------------------------

@pytest.mark.parametrize(('name', 'value', 'words'), [
    ('robot.mass', -1.0, 'mass'),
    ('guidance.p_min', 0.5, 'p_min'),
    ('guidance.beta', 0.4, 'beta'),
    ('mode', 'sporty', 'mode'),
    ('max_age.imu', 0.0, 'max_age.imu'),
    ('guidance.torque_limit', math.nan, 'torque_limit'),
    ('terrain.kind', 'hills', 'terrain'),
])
def test_bad_parameter_is_refused_with_a_reason(harness: Harness, name: str, value: object, words: str) -> None:
    old = harness.ctl.get_parameter(name).value
    result = harness.ctl.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert words in result.reason, result.reason
    assert harness.ctl.get_parameter(name).value == old


def test_good_parameter_is_taken_and_rebuilds_the_guidance(harness: Harness) -> None:
    result = harness.ctl.set_parameters([Parameter('guidance.v_bar', value=0.25)])[0]
    assert result.successful, result.reason
    assert harness.ctl.config.guidance.v_bar == 0.25
    assert harness.ctl.guidance.params.v_bar == 0.25


def test_descriptors_carry_units_and_ranges(harness: Harness) -> None:
    d = harness.ctl.describe_parameter('guidance.period')
    assert '[s]' in d.description
    assert d.floating_point_range
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (0.01, 10.0)
    assert '[N m s/rad]' in harness.ctl.describe_parameter('fault.brake_gain').description


# -- torques --------------------------------------------------------------------------------------------

def test_torques_follow_the_wheel_states(harness: Harness) -> None:
    harness.send_route()
    harness.v = 0.3
    cmds = [harness.tick() for _ in range(60)]
    assert all(c is not None for c in cmds)
    last = cmds[-1]
    assert last is not None
    assert list(last.name) == list(topics.WHEEL_NAMES)
    assert len(last.effort) == 2 and all(math.isfinite(e) for e in last.effort)
    assert last.header.stamp == to_time_msg(harness.t)  # the command answers the sample
    assert harness.last_action() == 'guide'
    # torque_law: tau = -K w (flat: no active part), with the gains of the moment, K >= 0
    out = harness.ctl.last_output
    assert out is not None
    k_r, k_l = out.schedule.gains(harness.t)
    w = harness.v / R
    assert last.effort[0] == pytest.approx(-k_r * w, abs=1e-9)
    assert last.effort[1] == pytest.approx(-k_l * w, abs=1e-9)
    assert len(last.position) == 0  # no holding brake while guiding
    # odometry moved along the heading (pi/2: +y)
    # (published every odom.decimation-th sample: the last one is that many samples old at most)
    last = harness.odom[-1]
    t_last = last.header.stamp.sec + last.header.stamp.nanosec * 1e-9
    travelled = 0.3 * (t_last - (harness.odom[0].header.stamp.sec + harness.odom[0].header.stamp.nanosec * 1e-9))
    assert harness.odom and last.pose.pose.position.y - harness.odom[0].pose.pose.position.y == pytest.approx(
        travelled, rel=0.05)
    assert last.pose.pose.position.y == pytest.approx(0.3 * 60 * DT, rel=0.15)
    assert harness.odom[-1].pose.covariance[0] > harness.odom[0].pose.covariance[0]
    assert harness.odom[-1].header.frame_id == 'odom' and harness.odom[-1].child_frame_id == 'base_link'


def test_odom_covariance_grows_with_the_calibrations_radius_uncertainty() -> None:
    """odom.wheel_radius_std (O12): the published along-track variance is sigma_p^2 s + (sigma_r s / r)^2 + floor."""
    sigma_r = 0.002
    for h in run_harness(overrides=[Parameter('odom.wheel_radius_std', value=sigma_r)]):
        h.v = 0.3
        for _ in range(200):
            h.tick()
        last = h.odom[-1]
        s = last.pose.pose.position.y - START.y  # straight along the heading pi/2
        assert s == pytest.approx(0.3 * 200 * DT, rel=0.05)
        sigma_p = h.ctl.get_parameter('odom.position_noise').value
        predicted = sigma_p ** 2 * s + (sigma_r * s / R) ** 2 + 1e-6
        assert last.pose.covariance[7] == pytest.approx(predicted, rel=1e-3)
        assert h.ctl.describe_parameter('odom.wheel_radius_std').floating_point_range[0].to_value == 0.5


def test_no_route_brakes_with_the_release_gain(harness: Harness) -> None:
    harness.v = 0.2
    for _ in range(5):
        cmd = harness.tick()
    assert cmd is not None
    assert cmd.effort[0] == pytest.approx(-CFG.guidance.release_gain * 0.2 / R, abs=1e-9)


# -- safety ----------------------------------------------------------------------------------------------

def test_stale_force_brakes_within_one_period_and_recovers(harness: Harness) -> None:
    harness.send_route()
    harness.v = 0.3
    for _ in range(60):
        harness.tick()
    assert harness.last_action() == 'guide'
    t_fault = harness.t
    braked_at = None
    for _ in range(int(CFG.guidance.period / DT) + 20):
        cmd = harness.tick(force=None)  # the force sensor falls silent
        if harness.last_action() == 'released' and braked_at is None:
            braked_at = harness.t
            assert cmd is not None
    max_age = harness.ctl.get_parameter('max_age.user_force').value
    assert braked_at is not None, 'no braking after the force went stale'
    assert braked_at - t_fault <= max_age + CFG.guidance.period  # detected, then braking at once
    lvl, text = harness.diag('user_force')
    assert lvl == _level(ERROR) and 'stale' in text
    # braking: tau = -release_gain w
    assert cmd.effort[0] == pytest.approx(-CFG.guidance.release_gain * harness.v / R, abs=1e-9)
    # recovery: fresh force again -> OK, guidance resumes
    for _ in range(3):
        harness.tick()
    assert harness.diag('user_force')[0] == _level(OK)
    assert harness.last_action() in ('guide', 'start')


def test_nan_force_means_released(harness: Harness) -> None:
    harness.send_route()
    harness.v = 0.3
    for _ in range(10):
        harness.tick()
    harness.tick(force=math.nan)
    harness.tick(force=math.nan)
    lvl, text = harness.diag('user_force')
    assert lvl == _level(ERROR) and 'not finite' in text
    assert harness.last_action() == 'released'


def test_released_at_standstill_holds(harness: Harness) -> None:
    harness.send_route()
    harness.v = 0.0
    for _ in range(3):
        cmd = harness.tick(force=0.0)
    assert cmd is not None
    assert len(cmd.position) == 2  # the holding brake is requested at standstill


def test_stale_imu_ramps_out_the_active_torque_and_recovers(harness: Harness) -> None:
    harness.send_route()
    harness.v = 0.3
    alpha = 0.15
    for _ in range(20):
        harness.tick(alpha=alpha)
    ramp = harness.ctl.get_parameter('fault.ramp_time').value
    gain = harness.ctl.get_parameter('fault.brake_gain').value
    n = int((ramp + 0.2) / DT)
    taus = [harness.tick(imu=False) for _ in range(n)]
    lvl, text = harness.diag('imu')
    assert lvl == _level(ERROR) and 'stale' in text
    w = harness.v / R
    # after the ramp: only the fixed brake gain, no active torque
    assert taus[-1].effort[0] == pytest.approx(-gain * w, abs=1e-9)
    # during the ramp the active part lay between full and zero
    theta = harness.ctl.pose[2]
    full = gravity_torque(theta, math.atan(harness.ctl.guidance.terrain.eval_scalar(harness.ctl.pose[1])[1]),
                          CFG.robot)
    mid = taus[len(taus) // 4].effort[0] + gain * w
    assert -1e-9 <= mid <= abs(full) + 1e-9 or full <= mid <= 1e-9
    for _ in range(int(ramp / DT) + 5):
        cmd = harness.tick(alpha=alpha)
    assert harness.diag('imu')[0] == _level(OK)
    assert cmd.effort[0] != pytest.approx(-gain * w, abs=1e-6)  # back to the guidance gains


def test_wheel_state_dropout_brakes_and_holds_then_recovers(harness: Harness) -> None:
    harness.send_route()
    harness.v = 0.3
    for _ in range(20):
        harness.tick()
    n_before = len(harness.cmds)
    for _ in range(60):  # 0.3 s without wheel states, clock and other sensors go on
        harness.tick(wheels=False)
    lvl, text = harness.diag('wheel_states')
    assert lvl == _level(ERROR) and 'stale' in text
    watchdog = harness.cmds[n_before:]
    assert watchdog, 'the watchdog sent no safe command'
    assert all(len(c.position) == 2 for c in watchdog[-3:])  # holding brake requested
    assert all(c.effort[0] < 0 and c.effort[1] < 0 for c in watchdog[-3:])  # braking the last known motion
    for _ in range(5):
        cmd = harness.tick()
    assert harness.diag('wheel_states')[0] == _level(OK)
    assert cmd is not None and len(cmd.position) == 0


def test_invalid_wheel_states_are_refused(harness: Harness) -> None:
    harness.send_route()
    harness.v = 0.3
    for _ in range(5):
        harness.tick()
    cmd = harness.tick(w=(math.nan, 1.0))
    lvl, text = harness.diag('wheel_states')
    assert lvl == _level(ERROR) and 'not finite' in text
    assert cmd is not None and all(math.isfinite(e) for e in cmd.effort) and len(cmd.position) == 2
    harness.tick()
    assert harness.diag('wheel_states')[0] == _level(OK)


def test_overspeed_raises_the_brake_gain(harness: Harness) -> None:
    harness.ctl.set_parameters([Parameter('speed_limit', value=0.5)])
    harness.send_route()
    harness.v = 0.8
    for _ in range(3):
        cmd = harness.tick()
    lvl, text = harness.diag('speed')
    assert lvl == 1 and 'above the limit' in text
    gain = harness.ctl.get_parameter('fault.brake_gain').value
    assert cmd.effort[0] <= -gain * 0.8 / R + 1e-9 or cmd.effort[0] == pytest.approx(-CFG.guidance.torque_limit)
