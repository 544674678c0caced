"""Benchmarks of the topic-level node graph: wheel state -> torque latency, and a whole run on simulated time."""

from __future__ import annotations

import math
import os
from typing import Any

import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import Executor
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.bench.paced import WARMUP, StampClock, run_paced, wheel_speeds, wheel_state
from walkassist_ros.control.flatness import wheel_to_body
from walkassist_ros.control.guidance import Guidance
from walkassist_ros.control.params import Config, load_config
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.mpc_controller import MpcController
from walkassist_ros.nodes.planner import route_message
from walkassist_ros.nodes.spin import make_executor, parameters_of
from walkassist_ros.session.graph import run_graph
from walkassist_ros.sim.walk import SCENARIOS


def bench_latency(samples: int = 2000, rate: float = 200.0, executor: str = 'events',
                  config: Config | None = None) -> dict[str, Any]:
    """Latency [ms] from a wheel_states message to the wheel_torque_cmd it causes, in one process.

    A driver node publishes wheel_states (with force and imu) from its own thread at ``rate``
    Hz of wall time on the system clock, a 0.3 m/s walk along the S-shaped route; the
    controller, on ``executor`` in the main thread, answers each with a torque command.
    Returns p50/p99/max over all samples and over the samples that ran a guidance step
    (the harness of bench/paced.py, as the echo floor of bench/echo.py).
    """
    config = config or load_config()
    sc = SCENARIOS['s_shape']
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    ex: Executor | None = None
    nodes: list[Node] = []
    try:
        controller = MpcController(context=ctx, parameter_overrides=parameters_of(
            config, initial_pose__x=sc.start.x, initial_pose__y=sc.start.y, initial_pose__theta=sc.start.theta,
            pose_file=''))
        driver = Node('bench_driver', context=ctx)
        nodes = [controller, driver]
        clock = StampClock(WARMUP)
        steps_before = [-math.inf]
        pub_w = driver.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS)
        pub_f = driver.create_publisher(WrenchStamped, topics.USER_FORCE, topics.CONTROL_QOS)
        pub_i = driver.create_publisher(Imu, topics.IMU, topics.CONTROL_QOS)

        def stepped() -> bool:
            # a sample that started a guidance step moved the next slot on (inline or asynchronous step
            # alike, whenever the step itself runs)
            before, steps_before[0] = steps_before[0], controller._next_step  # noqa: SLF001
            return before != steps_before[0]

        driver.create_subscription(JointState, topics.WHEEL_TORQUE_CMD,
                                   lambda msg: clock.answered(msg.header.stamp, stepped), topics.CONTROL_QOS)
        g = Guidance(config)
        path = g.plan_route(sc.start, sc.goal)
        controller._on_waypoints(route_message(path, driver.get_clock().now().to_msg(),  # noqa: SLF001
                                               lambda y: g.terrain.eval_scalar(y)[0]))
        w = 0.3 / config.robot.wheel_radius
        ex = make_executor(executor, ctx)
        for node in nodes:
            ex.add_node(node)

        walked = {'t': math.nan, 'angles': (0.0, 0.0)}
        # one message per topic, filled in place for each sample, as the sensor and drive nodes do
        f = WrenchStamped()
        f.wrench.force.x = 10.0
        i = Imu()
        i.linear_acceleration.z = config.robot.gravity
        i.orientation_covariance[0] = -1.0

        def send(k: int) -> None:
            now = driver.get_clock().now()
            stamp = now.to_msg()
            # the wheel angles integrate the speeds over the stamps: the walker moves, as the odometry
            # (from the encoders' positions) and the progress monitor expect of a walk
            t = now.nanoseconds * 1e-9
            dt = t - walked['t'] if math.isfinite(walked['t']) else 0.0
            w_r, w_l = wheel_speeds(k, w)
            walked['t'], walked['angles'] = t, (walked['angles'][0] + w_r * dt, walked['angles'][1] + w_l * dt)
            f.header.stamp = stamp
            pub_f.publish(f)
            i.header.stamp = stamp
            i.angular_velocity.z = wheel_to_body(w_r, w_l, config.robot)[1]  # the gyro agrees with the wheels
            pub_i.publish(i)
            m = wheel_state(stamp, k, w, walked['angles'])
            clock.sent(stamp)
            pub_w.publish(m)

        run_paced(ex, WARMUP + samples, rate, send)
        return {'executor': executor, 'rate_hz': rate, **clock.figures(samples)}
    finally:
        if ex is not None:
            ex.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def bench_graph(scenario: str = 's_shape', executor: str = 'events', config: Config | None = None) -> dict[str, Any]:
    """Wall time and real-time factor of a whole graph run on simulated time."""
    res = run_graph(scenario, config, executor=executor)
    return {'scenario': scenario, 'executor': executor, 'sim_duration_s': res.duration, 'wall_s': res.wall_time,
            'real_time_factor': res.real_time_factor, 'goal_reached': res.goal_reached}
