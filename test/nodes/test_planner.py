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

from walkassist_ros.control.guidance import Guidance  # noqa: E402
from walkassist_ros.control.params import Config  # noqa: E402
from walkassist_ros.control.path import Pose2D  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.common import quaternion_yaw, yaw_quaternion  # noqa: E402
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
        _spin_until(ex, lambda: odom_pub.get_subscription_count() > 0)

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
        ex.spin_once(timeout_sec=0.05)
        assert len(got) == 2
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
