"""mpc_controller's asynchronous guidance step: the slot sample answers with its torque alone, the step comes after.

The node is built in a private Context and fed by calling its subscriptions' callbacks (as a
replay does), its publishers replaced by a list of what went out, in order.
"""

from __future__ import annotations

import math
import os

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.time import Time  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from walkassist_ros.control.guidance import Guidance  # noqa: E402
from walkassist_ros.control.params import Config  # noqa: E402
from walkassist_ros.control.path import Pose2D  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import to_time_msg  # noqa: E402
from walkassist_ros.nodes.mpc_controller import STEP_DELAY, MpcController  # noqa: E402
from walkassist_ros.nodes.planner import route_message  # noqa: E402

CFG = Config()
START = Pose2D(0.0, 0.0, math.pi / 2)
GOAL = Pose2D(6.0, 6.0, math.pi / 2)


def _sample(t: float) -> tuple[WrenchStamped, Imu, JointState]:
    """A pushed, standing walker's force, imu and wheel states stamped t [s]."""
    stamp = to_time_msg(t)
    force = WrenchStamped()
    force.header.stamp = stamp
    force.wrench.force.x = 10.0
    imu = Imu()
    imu.header.stamp = stamp
    imu.linear_acceleration.z = CFG.robot.gravity
    imu.angular_velocity_covariance[0] = -1.0
    wheels = JointState()
    wheels.header.stamp = stamp
    wheels.name = list(topics.WHEEL_NAMES)
    wheels.velocity = [0.0, 0.0]
    wheels.position = [0.0, 0.0]
    return force, imu, wheels


def test_the_slot_sample_publishes_its_torque_alone_and_the_step_follows() -> None:
    """The slot sample's callback publishes the torque only; the mass step and the guidance run in the step callback."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    ctl = None
    try:
        ctl = MpcController(context=ctx, parameter_overrides=[
            Parameter('use_sim_time', value=True), Parameter('pose_file', value=''),
            Parameter('odom.publish_tf', value=False), Parameter('initial_pose.x', value=START.x),
            Parameter('initial_pose.y', value=START.y), Parameter('initial_pose.theta', value=START.theta)])
        out: list[str] = []
        for pub in ctl.publishers:
            pub.publish = lambda msg, name=pub.topic_name.lstrip('/'): out.append(name)  # type: ignore[method-assign]
        subs = {s.topic_name.lstrip('/'): s for s in ctl.subscriptions}
        g = Guidance(CFG)
        ctl.get_clock().set_ros_time_override(Time(seconds=1.0, clock_type=ctl.get_clock().clock_type))
        subs[topics.WAYPOINTS].callback(route_message(g.plan_route(START, GOAL), to_time_msg(1.0),
                                                      lambda y: g.terrain.eval_scalar(y)[0]))
        timer = ctl._step_timer  # noqa: SLF001
        for k in range(51):  # 0.25 s of samples: the first and the last start a guidance step
            t = 1.0 + 0.005 * k
            ctl.get_clock().set_ros_time_override(Time(nanoseconds=round(t * 1e9),
                                                       clock_type=ctl.get_clock().clock_type))
            force, imu, wheels = _sample(t)
            subs[topics.USER_FORCE].callback(force)
            subs[topics.IMU].callback(imu)
            steps = ctl._step_count  # noqa: SLF001
            out.clear()
            subs[topics.WHEEL_STATES].callback(wheels)
            if k < 50 and not timer.is_canceled():
                timer.callback()
        assert out[0] == topics.WHEEL_TORQUE_CMD and set(out) <= {topics.WHEEL_TORQUE_CMD, topics.ODOM}
        assert ctl._step_count == steps  # noqa: SLF001
        assert ctl._due is not None and ctl._due.mass is None  # noqa: SLF001
        assert not timer.is_canceled() and timer.timer_period_ns == round(STEP_DELAY * 1e9)
        out.clear()
        timer.callback()
        assert ctl._step_count == steps + 1 and ctl._due is None  # noqa: SLF001
        assert topics.LOAD in out and topics.GUIDANCE_STATUS in out and topics.WHEEL_TORQUE_CMD not in out
        assert timer.is_canceled()
    finally:
        if ctl is not None:
            ctl.destroy_node()
        rclpy.try_shutdown(context=ctx)
