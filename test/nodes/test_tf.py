"""TF: mpc_controller's odom -> base_link on /tf follows its odom, frame ids with ``frame_prefix``."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest

rclpy = pytest.importorskip('rclpy')
tf2_msgs_msg = pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs: scripts/env.sh builds it, ROS 2 has it')

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from walkassist_ros.control.errors import ParameterError  # noqa: E402
from walkassist_ros.control.params import Config  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import to_time_msg, yaw_quaternion  # noqa: E402
from walkassist_ros.nodes.mpc_controller import MpcController  # noqa: E402
from walkassist_ros.nodes.planner import Planner  # noqa: E402

TFMessage = tf2_msgs_msg.TFMessage
R = Config().robot.wheel_radius
DT = 0.005  # s, 200 Hz samples


@pytest.fixture
def ctx() -> Iterator[rclpy.context.Context]:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.shutdown(context=context)


class _Rig:
    """A controller on simulated time fed with wheel_states; records its odom and /tf."""

    def __init__(self, ctx: rclpy.context.Context, overrides: list[Parameter]) -> None:
        self.ctl = MpcController(context=ctx, parameter_overrides=[
            Parameter('use_sim_time', value=True), Parameter('pose_file', value=''), *overrides])
        self.node = rclpy.create_node('tf_listener', context=ctx)
        n = self.node
        self.clock = n.create_publisher(Clock, topics.CLOCK, 10)
        self.wheels = n.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS)
        self.initial = n.create_publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE, topics.CONTROL_QOS)
        self.odom: list[Odometry] = []
        self.tf: list[TFMessage] = []
        self.plans: list[Path] = []
        self.cmds: list[JointState] = []
        n.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self.cmds.append, topics.CONTROL_QOS)
        n.create_subscription(Odometry, topics.ODOM, self.odom.append, topics.CONTROL_QOS)
        n.create_subscription(TFMessage, topics.TF, self.tf.append, topics.TF_QOS)
        n.create_subscription(Path, topics.PLAN, self.plans.append, topics.CONTROL_QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.ctl)
        self.ex.add_node(n)
        self.t = 1.0
        self.spin_until(lambda: self.wheels.get_subscription_count() > 0 and self.clock.get_subscription_count() > 0)

    def spin_until(self, cond: object, timeout: float = 5.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():  # type: ignore[operator]
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return bool(cond())  # type: ignore[operator]

    positions = (0.0, 0.0)

    def walk(self, samples: int, w_r: float, w_l: float) -> None:
        """Publish ``samples`` wheel states at 200 Hz with wheel speeds w_r, w_l [rad/s]; wait for each answer."""
        for _ in range(samples):
            self.t += DT
            stamp = to_time_msg(self.t)
            self.clock.publish(Clock(clock=stamp))
            js = JointState()
            js.header.stamp = stamp
            js.name = list(topics.WHEEL_NAMES)
            js.velocity = [w_r, w_l]
            self.positions = [self.positions[0] + w_r * DT, self.positions[1] + w_l * DT]
            js.position = list(self.positions)  # the encoders turn with the wheels (odometry from positions)
            self.wheels.publish(js)
            assert self.spin_until(lambda s=stamp: any(c.header.stamp == s for c in self.cmds[-3:]))
        # the odom and /tf messages of the last samples
        self.spin_until(lambda: len(self.odom) == samples // 5 and (len(self.tf) == len(self.odom)
                                                                    or self.ctl.count_publishers(topics.TF) == 0))

    def close(self) -> None:
        self.ex.shutdown()
        self.ctl.destroy_node()
        self.node.destroy_node()


def _rig(ctx: rclpy.context.Context, *overrides: Parameter) -> Iterator[_Rig]:
    r = _Rig(ctx, list(overrides))
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def rig(ctx: rclpy.context.Context) -> Iterator[_Rig]:
    yield from _rig(ctx)


def test_tf_follows_odom_within_one_sample(rig: _Rig) -> None:
    """Every odom message has its odom -> base_link on /tf: same stamp, same position and orientation."""
    rig.walk(100, 0.3 / R, 0.25 / R)  # a left turn at about 0.28 m/s, 20 odom messages
    assert len(rig.odom) == 20
    assert len(rig.tf) == len(rig.odom)
    for odom, tf_msg in zip(rig.odom, rig.tf):
        assert len(tf_msg.transforms) == 1
        tf = tf_msg.transforms[0]
        assert (tf.header.frame_id, tf.child_frame_id) == ('odom', 'base_link')
        assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
        assert tf.header.stamp == odom.header.stamp
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        t, r = tf.transform.translation, tf.transform.rotation
        assert (t.x, t.y, t.z) == (p.x, p.y, p.z)
        assert (r.x, r.y, r.z, r.w) == (q.x, q.y, q.z, q.w)
    last = rig.tf[-1].transforms[0].transform
    assert last.translation.y > 0.1  # 0.5 s at 0.28 m/s: it moved: the transform is the odometry, not a constant
    assert rig.ctl.diagnostics.level('tf') == b'\x00'


def test_frame_prefix_goes_on_every_frame_id(ctx: rclpy.context.Context) -> None:
    """frame_prefix 'walker1/': odom, /tf, plan frames and the accepted initialpose frame carry it."""
    for r in _rig(ctx, Parameter('frame_prefix', value='walker1/')):
        r.walk(10, 1.0, 1.0)
        assert r.odom and r.tf
        assert (r.odom[-1].header.frame_id, r.odom[-1].child_frame_id) == ('walker1/odom', 'walker1/base_link')
        tf = r.tf[-1].transforms[0]
        assert (tf.header.frame_id, tf.child_frame_id) == ('walker1/odom', 'walker1/base_link')
        assert r.ctl._cmd_msg.header.frame_id == 'walker1/base_link'
        assert r.ctl._plan_msg.header.frame_id == 'walker1/odom'

        def initialpose(frame: str) -> None:
            msg = PoseWithCovarianceStamped()
            msg.header.frame_id = frame
            msg.pose.pose.position.x = 2.0
            msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = yaw_quaternion(0.5)[2:]
            r.initial.publish(msg)

        initialpose('odom')
        assert r.spin_until(lambda: "frame 'odom'" in (r.ctl.diagnostics.message('initialpose') or ''))
        assert r.ctl.pose[0] != 2.0
        initialpose('walker1/odom')
        assert r.spin_until(lambda: r.ctl.pose[0] == 2.0)


def test_publish_tf_false_publishes_no_tf(ctx: rclpy.context.Context) -> None:
    """odom.publish_tf false: odom as before, no /tf publisher at all."""
    for r in _rig(ctx, Parameter('odom.publish_tf', value=False)):
        r.walk(10, 1.0, 1.0)
        assert len(r.odom) == 2
        assert r.ctl.count_publishers(topics.TF) == 0 and not r.tf


@pytest.mark.parametrize('prefix', ['/walker1/', 'walker 1/', '1walker/', 'walker1//'])
def test_a_bad_frame_prefix_stops_the_node_with_a_reason(ctx: rclpy.context.Context, prefix: str) -> None:
    """A frame prefix with a leading '/', a space, a leading digit or '//' is refused at start."""
    with pytest.raises(ParameterError, match='frame_prefix'):
        MpcController(context=ctx, parameter_overrides=[Parameter('frame_prefix', value=prefix),
                                                        Parameter('pose_file', value='')])


def test_planner_stamps_and_accepts_the_prefixed_odom_frame(ctx: rclpy.context.Context) -> None:
    """The planner with frame_prefix: waypoints in walker1/odom, goals in walker1/odom accepted, odom refused."""
    planner = Planner(context=ctx, parameter_overrides=[Parameter('start.from_odom', value=False),
                                                        Parameter('frame_prefix', value='walker1/')])
    n = rclpy.create_node('goal_sender', context=ctx)
    got: list[Path] = []
    n.create_subscription(Path, topics.WAYPOINTS, got.append, topics.LATCHED_QOS)
    pub = n.create_publisher(PoseStamped, topics.GOAL_POSE, topics.GOAL_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(planner)
    ex.add_node(n)

    def spin_until(cond: object) -> bool:
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not cond():  # type: ignore[operator]
            ex.spin_once(timeout_sec=0.01)
        return bool(cond())  # type: ignore[operator]

    try:
        assert spin_until(lambda: pub.get_subscription_count() > 0)

        def goal(frame: str) -> None:
            g = PoseStamped()
            g.header.frame_id = frame
            g.pose.position.x, g.pose.position.y = 3.0, 4.0
            g.pose.orientation.z, g.pose.orientation.w = yaw_quaternion(math.pi / 2)[2:]
            pub.publish(g)

        goal('odom')
        assert spin_until(lambda: "goal in frame 'odom' refused: expected 'walker1/odom'"
                          in (planner.diagnostics.message('goal') or ''))
        goal('walker1/odom')
        assert spin_until(lambda: bool(got))
        assert len(got) == 1 and got[0].header.frame_id == 'walker1/odom'
        assert all(p.header.frame_id == 'walker1/odom' for p in got[0].poses)
    finally:
        ex.shutdown()
        planner.destroy_node()
        n.destroy_node()
