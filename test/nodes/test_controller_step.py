"""mpc_controller's asynchronous guidance step: the slot sample answers with its torque alone, the step comes after.

The node is built in a private Context and fed by calling its subscriptions' callbacks (as a
replay does), its publishers replaced by a list of what went out, in order.
"""

from __future__ import annotations

import math
import os

import pytest

rclpy = pytest.importorskip('rclpy')

from controller_samples import sample  # type: ignore[import-not-found]  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.time import Time  # noqa: E402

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
            force, imu, wheels = sample(t)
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


def _tapped_controller(ctx: rclpy.Context, async_step: bool) -> tuple[MpcController, list[tuple[str, object]]]:
    """A controller on simulated time with its route; each publish but /diagnostics is kept as (topic, stamp ns)."""
    ctl = MpcController(context=ctx, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('pose_file', value=''),
        Parameter('async_step', value=async_step),
        Parameter('odom.publish_tf', value=False), Parameter('initial_pose.x', value=START.x),
        Parameter('initial_pose.y', value=START.y), Parameter('initial_pose.theta', value=START.theta)])
    out: list[tuple[str, object]] = []
    for pub in ctl.publishers:
        name = pub.topic_name.lstrip('/')
        pub.publish = (  # type: ignore[method-assign]
            (lambda msg: None) if name == 'diagnostics'
            else lambda msg, name=name: out.append((name, msg.header.stamp.nanosec if hasattr(msg, 'header')
                                                    else None)))
    g = Guidance(CFG)
    ctl.get_clock().set_ros_time_override(Time(seconds=1.0, clock_type=ctl.get_clock().clock_type))
    subs = {s.topic_name.lstrip('/'): s for s in ctl.subscriptions}
    subs[topics.WAYPOINTS].callback(route_message(g.plan_route(START, GOAL), to_time_msg(1.0),
                                                  lambda y: g.terrain.eval_scalar(y)[0]))
    return ctl, out


def _feed(ctl: MpcController, t: float) -> None:
    """The force, imu and wheel states of instant ``t`` [s], the node clock set to it."""
    ctl.get_clock().set_ros_time_override(Time(nanoseconds=round(t * 1e9), clock_type=ctl.get_clock().clock_type))
    subs = {s.topic_name.lstrip('/'): s for s in ctl.subscriptions}
    force, imu, wheels = sample(t)
    subs[topics.USER_FORCE].callback(force)
    subs[topics.IMU].callback(imu)
    subs[topics.WHEEL_STATES].callback(wheels)


@pytest.mark.parametrize('async_step', [True, False])
def test_odometry_leaves_the_sample_path_with_async_step(async_step: bool) -> None:
    """async_step: a sample's callback publishes only its torque, odom follows in the deferred callback; else inline."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    ctl = None
    try:
        ctl, out = _tapped_controller(ctx, async_step)
        timer = ctl._step_timer  # noqa: SLF001
        every = ctl.get_parameter('odom.decimation').value
        inline, deferred, late = [], [], False
        for n in range(1, 4 * every + 1):  # the n-th sample, stamped 5 ms apart
            t_ns = 5_000_000 * n
            armed_before = not timer.is_canceled()
            out.clear()
            _feed(ctl, 1.0 + t_ns * 1e-9)
            names = [name for name, _ in out]
            inline += [stamp for name, stamp in out if name == topics.ODOM]
            if not async_step:  # inline: the odometry after the torque, in the sample's callback
                assert timer.is_canceled() and (topics.WHEEL_TORQUE_CMD, t_ns) in out
                assert topics.ODOM not in names or names.index(topics.ODOM) > names.index(topics.WHEEL_TORQUE_CMD)
                continue
            assert out == [(topics.WHEEL_TORQUE_CMD, t_ns)]
            # armed by an odometry sample, the first slot's step (n == 1), or still from the sample before
            assert (not timer.is_canceled()) == (n % every == 0 or n == 1 or armed_before)
            if not timer.is_canceled() and n % every == 0 and not late:
                late = True  # the next sample comes before the deferred callback: its odometry is published
                continue
            if not timer.is_canceled():
                out.clear()
                timer.callback()
                deferred += [stamp for name, stamp in out if name == topics.ODOM]
        due = [5_000_000 * n for n in range(1, 4 * every + 1) if n % every == 0]
        if async_step:
            assert inline == [] and deferred == [due[0] + 5_000_000, *due[1:]]
        else:
            assert inline == due and deferred == []
    finally:
        if ctl is not None:
            ctl.destroy_node()
        rclpy.try_shutdown(context=ctx)
