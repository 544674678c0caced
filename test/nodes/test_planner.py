"""planner at topic level: goal by parameters or goal_pose, waypoints latched, replanning, refusals."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from walkassist_ros.control.guidance import Guidance  # noqa: E402
from walkassist_ros.control.params import Config  # noqa: E402
from walkassist_ros.control.path import Pose2D  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import quaternion_yaw, yaw_quaternion  # noqa: E402
from walkassist_ros.nodes.planner import Planner  # noqa: E402


@pytest.fixture
def ctx() -> Iterator[rclpy.context.Context]:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.shutdown(context=context)


def _spin_until(ex: SingleThreadedExecutor, cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        ex.spin_once(timeout_sec=0.01)
    return cond()


def _poses(msg: Path) -> list[tuple[float, float, float]]:
    out = []
    for p in msg.poses:
        q = p.pose.orientation
        out.append((p.pose.position.x, p.pose.position.y, quaternion_yaw(q.x, q.y, q.z, q.w)))
    return out


def test_goal_parameters_give_the_library_route_latched(ctx: rclpy.context.Context) -> None:
    planner = Planner(context=ctx, parameter_overrides=[
        Parameter('goal.enabled', value=True), Parameter('start.from_odom', value=False)])
    late = rclpy.create_node('late_listener', context=ctx)
    got: list[Path] = []
    ex = SingleThreadedExecutor(context=ctx)
    try:
        ex.add_node(planner)
        ex.spin_once(timeout_sec=0.05)
        late.create_subscription(Path, topics.WAYPOINTS, got.append, topics.LATCHED_QOS)  # joins after the plan
        ex.add_node(late)
        assert _spin_until(ex, lambda: bool(got))
        expected = Guidance(Config()).plan_route(Pose2D(0.0, 0.0, math.pi / 2), Pose2D(6.0, 6.0, math.pi / 2))
        poses = _poses(got[-1])
        assert len(poses) == len(expected.waypoints) == 3
        for (x, y, th), w in zip(poses, expected.waypoints):
            assert (x, y) == pytest.approx((w.x, w.y), abs=1e-9)
            assert th == pytest.approx(w.theta, abs=1e-9)
        assert got[-1].header.frame_id == 'odom'
        assert got[-1].poses[-1].pose.position.z == pytest.approx(0.3, abs=0.01)  # top of the sigmoid
    finally:
        ex.shutdown()
        planner.destroy_node()
        late.destroy_node()


def test_goal_pose_with_odom_start_replans(ctx: rclpy.context.Context) -> None:
    planner = Planner(context=ctx)
    n = rclpy.create_node('driver', context=ctx)
    got: list[Path] = []
    n.create_subscription(Path, topics.WAYPOINTS, got.append, topics.LATCHED_QOS)
    goal_pub = n.create_publisher(PoseStamped, topics.GOAL_POSE, topics.LATCHED_QOS)
    odom_pub = n.create_publisher(Odometry, topics.ODOM, topics.CONTROL_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    try:
        ex.add_node(planner)
        ex.add_node(n)
        _spin_until(ex, lambda: odom_pub.get_subscription_count() > 0 and goal_pub.get_subscription_count() > 0)

        def goal(x: float, y: float, th: float, frame: str = 'odom') -> None:
            g = PoseStamped()
            g.header.frame_id = frame
            g.pose.position.x, g.pose.position.y = x, y
            g.pose.orientation.x, g.pose.orientation.y, g.pose.orientation.z, g.pose.orientation.w = \
                yaw_quaternion(th)
            goal_pub.publish(g)

        goal(3.0, 4.0, math.pi / 2)
        ex.spin_once(timeout_sec=0.05)
        assert not got  # no odometry yet: nothing to plan from
        o = Odometry()
        o.header.stamp = planner.get_clock().now().to_msg()
        o.pose.pose.position.x, o.pose.pose.position.y = 1.0, 0.5
        o.pose.pose.orientation.z, o.pose.pose.orientation.w = yaw_quaternion(math.pi / 2)[2:]
        odom_pub.publish(o)
        assert _spin_until(ex, lambda: len(got) == 1)
        first = _poses(got[-1])
        assert first[-1][:2] == pytest.approx((3.0, 4.0))
        assert planner.path is not None and planner.path.start.x == pytest.approx(1.0)
        goal(5.0, 1.0, 0.0)
        assert _spin_until(ex, lambda: len(got) == 2)
        assert _poses(got[-1])[-1] == pytest.approx((5.0, 1.0, 0.0), abs=1e-9)
        goal(9.0, 9.0, 0.0, frame='map')  # refused: not the odom frame
        assert _spin_until(ex, lambda: "frame 'map' refused" in (planner.diagnostics.message('goal') or ''))
        assert len(got) == 2
    finally:
        ex.shutdown()
        planner.destroy_node()
        n.destroy_node()


@pytest.mark.parametrize('durability', [DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL],
                         ids=['volatile', 'transient_local'])
def test_goal_pose_matches_volatile_and_transient_local_publishers(ctx: rclpy.context.Context,
                                                                   durability: DurabilityPolicy) -> None:
    """A goal from a volatile publisher (``ros2 topic pub``, RViz's 2D Goal Pose) or a transient-local one plans."""
    planner = Planner(context=ctx, parameter_overrides=[Parameter('start.from_odom', value=False)])
    n = rclpy.create_node('rviz_like', context=ctx)
    got: list[Path] = []
    n.create_subscription(Path, topics.WAYPOINTS, got.append, topics.LATCHED_QOS)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=durability)
    pub = n.create_publisher(PoseStamped, topics.GOAL_POSE, qos)
    ex = SingleThreadedExecutor(context=ctx)
    try:
        ex.add_node(planner)
        ex.add_node(n)
        assert _spin_until(ex, lambda: pub.get_subscription_count() == 1), 'goal_pose QoS does not match'
        g = PoseStamped()
        g.header.frame_id = 'odom'
        g.pose.position.x, g.pose.position.y = 3.0, 4.0
        g.pose.orientation.z, g.pose.orientation.w = yaw_quaternion(math.pi / 2)[2:]
        pub.publish(g)
        assert _spin_until(ex, lambda: bool(got))
        assert _poses(got[-1])[-1] == pytest.approx((3.0, 4.0, math.pi / 2), abs=1e-9)
    finally:
        ex.shutdown()
        planner.destroy_node()
        n.destroy_node()


def test_planner_parameters_refuse_bad_values(ctx: rclpy.context.Context) -> None:
    planner = Planner(context=ctx)
    try:
        r = planner.set_parameters([Parameter('guidance.turn_radius', value=-2.0)])[0]
        assert not r.successful and 'turn_radius' in r.reason
        r = planner.set_parameters([Parameter('guidance.max_arc_angle', value=0.0)])[0]
        assert not r.successful and 'max_arc_angle' in r.reason
        assert planner.get_parameter('guidance.max_arc_angle').value == pytest.approx(math.pi / 2)
        r = planner.set_parameters([Parameter('goal.theta', value=100.0)])[0]
        assert not r.successful
    finally:
        planner.destroy_node()


# -- bounded goals and guarded callbacks (issue 9, point 3) -------------------------------------------

class _Log:
    """Stands in for the node's logger: records every line."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def _record(self, msg: str, *args: object, **kw: object) -> bool:
        self.lines.append(str(msg))
        return True

    debug = info = warning = warn = error = fatal = _record


class _Rig:
    """A planner with a goal_pose publisher, odom publisher and a waypoints listener, spun by hand."""

    def __init__(self, ctx: rclpy.context.Context, overrides: list[Parameter]) -> None:
        self.planner = Planner(context=ctx, parameter_overrides=overrides)
        self.log = _Log()
        self.planner.get_logger = lambda: self.log  # type: ignore[method-assign]
        self.node = rclpy.create_node('goal_sender', context=ctx)
        self.got: list[Path] = []
        self.node.create_subscription(Path, topics.WAYPOINTS, self.got.append, topics.LATCHED_QOS)
        self.goal_pub = self.node.create_publisher(PoseStamped, topics.GOAL_POSE, topics.LATCHED_QOS)
        self.odom_pub = self.node.create_publisher(Odometry, topics.ODOM, topics.CONTROL_QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.planner)
        self.ex.add_node(self.node)

    def goal(self, x: float, y: float, th: float = 0.0) -> None:
        # the subscription is volatile: a goal sent before it matched would not arrive
        assert self.spin_until(lambda: self.goal_pub.get_subscription_count() > 0)
        g = PoseStamped()
        g.header.frame_id = 'odom'
        g.pose.position.x, g.pose.position.y = x, y
        g.pose.orientation.x, g.pose.orientation.y, g.pose.orientation.z, g.pose.orientation.w = yaw_quaternion(th)
        self.goal_pub.publish(g)

    def odom(self, x: float, y: float, th: float) -> None:
        o = Odometry()
        o.header.stamp = self.planner.get_clock().now().to_msg()
        o.pose.pose.position.x, o.pose.pose.position.y = x, y
        o.pose.pose.orientation.z, o.pose.pose.orientation.w = yaw_quaternion(th)[2:]
        self.odom_pub.publish(o)

    def status(self, what: str) -> tuple[bytes | None, str | None]:
        d = self.planner.diagnostics
        return d.level(what), d.message(what)

    def spin_until(self, cond: Callable[[], bool]) -> bool:
        return _spin_until(self.ex, cond)

    def close(self) -> None:
        self.ex.shutdown()
        self.planner.destroy_node()
        self.node.destroy_node()


@pytest.fixture
def rig(ctx: rclpy.context.Context) -> Iterator[_Rig]:
    r = _Rig(ctx, [Parameter('start.from_odom', value=False)])
    try:
        yield r
    finally:
        r.close()


def _finite_route(msg: Path) -> bool:
    return all(math.isfinite(v) for p in msg.poses for v in (
        p.pose.position.x, p.pose.position.y, p.pose.position.z, p.pose.orientation.z, p.pose.orientation.w))


def test_the_reported_goal_is_refused_and_the_route_stays(rig: _Rig) -> None:
    """Goal (1e300, 6): refused naming the value and route.max_length, once in the log; the old route stays."""
    from walkassist_ros.nodes.diagnostics import ERROR, OK
    rig.goal(6.0, 6.0, math.pi / 2)
    assert rig.spin_until(lambda: len(rig.got) == 1)
    path = rig.planner.path
    assert rig.status('goal')[0] == OK
    rig.log.lines.clear()
    rig.goal(1e300, 6.0)
    assert rig.spin_until(lambda: rig.status('goal')[0] == ERROR)
    level, message = rig.status('goal')
    assert message is not None and '1e+300' in message and 'route.max_length = 100 m' in message
    assert 'current route stays' in message
    rig.ex.spin_once(timeout_sec=0.05)
    assert len(rig.got) == 1 and rig.planner.path is path and rig.planner.guidance.route == path.waypoints
    assert len([line for line in rig.log.lines if '1e+300' in line]) == 1
    assert all(_finite_route(m) for m in rig.got)


def test_goals_beyond_the_route_length_are_refused(rig: _Rig) -> None:
    """A goal farther than route.max_length, or whose planned route is longer, is refused; a good one plans."""
    from walkassist_ros.nodes.diagnostics import ERROR, OK
    rig.goal(101.0, 0.0)
    assert rig.spin_until(lambda: rig.status('goal')[0] == ERROR)
    assert 'beyond route.max_length = 100 m' in (rig.status('goal')[1] or '')
    r = rig.planner.set_parameters([Parameter('route.max_length', value=8.6)])[0]
    assert r.successful
    rig.goal(6.0, 6.0, math.pi / 2)  # 8.49 m away, but the route is 8.925 m long
    assert rig.spin_until(lambda: '8.925 m' in (rig.status('goal')[1] or ''))
    assert rig.status('goal')[0] == ERROR and 'route.max_length = 8.6 m' in (rig.status('goal')[1] or '')
    assert not rig.got
    rig.goal(3.0, 4.0, math.pi / 2)
    assert rig.spin_until(lambda: len(rig.got) == 1)
    assert rig.status('goal')[0] == OK and _finite_route(rig.got[0])


def test_route_length_bound_is_bounded(rig: _Rig) -> None:
    """route.max_length has finite bounds and may not exceed the library's guidance.max_route_length."""
    r = rig.planner.set_parameters([Parameter('route.max_length', value=1e9)])[0]
    assert not r.successful and 'route.max_length' in r.reason
    r = rig.planner.set_parameters([Parameter('route.max_length', value=150.0)])[0]
    assert not r.successful and 'guidance.max_route_length' in r.reason


def test_a_goal_parameter_beyond_the_route_length_is_refused(ctx: rclpy.context.Context) -> None:
    """goal.x set at run time beyond the bound: the goal is refused, the route stays."""
    from walkassist_ros.nodes.diagnostics import ERROR
    r = _Rig(ctx, [Parameter('start.from_odom', value=False), Parameter('goal.enabled', value=True)])
    try:
        assert r.spin_until(lambda: len(r.got) == 1)
        assert r.planner.set_parameters([Parameter('goal.x', value=500.0)])[0].successful
        assert r.status('goal')[0] == ERROR and '500' in (r.status('goal')[1] or '')
        r.ex.spin_once(timeout_sec=0.05)
        assert len(r.got) == 1
    finally:
        r.close()


def _boom(*args: object, **kw: object) -> None:
    msg = 'boom'
    raise RuntimeError(msg)


def test_an_exception_in_the_goal_callback_is_reported_and_the_node_goes_on(
        rig: _Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    """plan_route raising in goal_pose: an ERROR diagnostic and one log line; the next goal plans."""
    from walkassist_ros.nodes.diagnostics import ERROR, OK
    monkeypatch.setattr(Guidance, 'plan_route', _boom)
    rig.goal(3.0, 4.0, math.pi / 2)
    assert rig.spin_until(lambda: rig.status('goal_pose callback')[0] == ERROR)
    assert 'RuntimeError: boom' in (rig.status('goal_pose callback')[1] or '')
    assert len([line for line in rig.log.lines if 'boom' in line]) == 1
    monkeypatch.undo()
    rig.goal(3.0, 4.0, math.pi / 2)
    assert rig.spin_until(lambda: len(rig.got) == 1)
    assert rig.status('goal_pose callback')[0] == OK


def test_an_exception_in_the_odom_callback_is_reported(ctx: rclpy.context.Context,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """plan_route raising when odom arrives for a waiting goal: ERROR, and the node goes on."""
    from walkassist_ros.nodes.diagnostics import ERROR
    r = _Rig(ctx, [])
    try:
        r.spin_until(lambda: r.odom_pub.get_subscription_count() > 0)
        monkeypatch.setattr(Guidance, 'plan_route', _boom)
        r.goal(3.0, 4.0, math.pi / 2)
        r.ex.spin_once(timeout_sec=0.05)
        r.odom(1.0, 0.5, math.pi / 2)
        assert r.spin_until(lambda: r.status('odom callback')[0] == ERROR)
        monkeypatch.undo()
        r.goal(3.0, 4.0, math.pi / 2)
        r.ex.spin_once(timeout_sec=0.05)
        r.odom(1.0, 0.5, math.pi / 2)
        assert r.spin_until(lambda: len(r.got) == 1)
    finally:
        r.close()


def test_an_exception_in_the_parameter_callback_is_reported(ctx: rclpy.context.Context,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """plan_route raising after a goal parameter change: the set succeeds, ERROR diagnostic, node goes on."""
    from walkassist_ros.nodes.diagnostics import ERROR
    r = _Rig(ctx, [Parameter('start.from_odom', value=False), Parameter('goal.enabled', value=True)])
    try:
        assert r.spin_until(lambda: len(r.got) == 1)
        monkeypatch.setattr(Guidance, 'plan_route', _boom)
        assert r.planner.set_parameters([Parameter('goal.x', value=5.0)])[0].successful
        assert r.status('parameters callback')[0] == ERROR
        monkeypatch.undo()
        assert r.planner.set_parameters([Parameter('goal.x', value=4.0)])[0].successful
        assert r.spin_until(lambda: len(r.got) == 2)
    finally:
        r.close()
