"""The echo floor: what rclpy itself costs for one JointState in and one out, and our latencies as ratios to it.

A trivial node answers every wheel_states message by publishing it again on
wheel_torque_cmd, on the same executor and with the same harness and clock as the
``latency`` section (bench/paced.py): a sender thread at 200 Hz of wall time, answers
matched by stamp, latencies on ``time.perf_counter``. Its p99 is the floor the controller's
sample path is measured against (issue 13: at most 2x the echo floor).
"""

from __future__ import annotations

import os
from typing import Any

import rclpy
from rclpy.executors import Executor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from walkassist_ros.bench.paced import WARMUP, StampClock, run_paced, wheel_state
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.spin import make_executor

__all__ = ['RATIO_FIGURES', 'EchoNode', 'bench_echo', 'echo_ratios']

#: The latency figures of each section reported as ratios to the echo floor's p99.
RATIO_FIGURES = {
    'latency': ('all_ms', 'with_guidance_step_ms'),
    'can_latency': ('bus_ms', 'bus_with_guidance_step_ms', 'all_ms', 'with_guidance_step_ms'),
}


class EchoNode(Node):
    """Publishes every JointState of wheel_states unchanged on wheel_torque_cmd (control QoS both ways)."""

    def __init__(self, **kwargs: Any) -> None:
        """Subscribe wheel_states, publish wheel_torque_cmd (``kwargs``: Node's, e.g. ``context``)."""
        super().__init__('bench_echo', **kwargs)
        self._pub = self.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)
        self.create_subscription(JointState, topics.WHEEL_STATES, self._pub.publish, topics.CONTROL_QOS)


def bench_echo(samples: int = 2000, rate: float = 200.0, executor: str = 'events') -> dict[str, Any]:
    """Latency [ms] from a wheel_states message to its echo on wheel_torque_cmd, in one process.

    The sender publishes the same JointState as the ``latency`` section's driver (two wheels,
    velocity and position, stamped on the system clock) at ``rate`` Hz; the echo node runs on
    ``executor`` in the main thread. p50/p99/max over all samples (none starts a guidance step).
    """
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    ex: Executor | None = None
    nodes: list[Node] = []
    try:
        echo = EchoNode(context=ctx)
        driver = Node('bench_echo_driver', context=ctx)
        nodes = [echo, driver]
        clock = StampClock(WARMUP)
        pub = driver.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS)
        driver.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, lambda msg: clock.answered(msg.header.stamp),
                                   topics.CONTROL_QOS)
        ex = make_executor(executor, ctx)
        for node in nodes:
            ex.add_node(node)

        def send(k: int) -> None:
            stamp = driver.get_clock().now().to_msg()
            m = wheel_state(stamp, k, 3.0)  # 0.3 m/s on 0.1 m wheels; the echo does not look
            clock.sent(stamp)
            pub.publish(m)

        run_paced(ex, WARMUP + samples, rate, send)
        figures = clock.figures(samples)
        return {'executor': executor, 'rate_hz': rate, 'all_ms': figures['all_ms'], 'answered': figures['answered'],
                'sent': samples, 'warmup': WARMUP}
    finally:
        if ex is not None:
            ex.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def echo_ratios(section: str, result: dict[str, Any], echo: dict[str, Any]) -> dict[str, Any] | None:
    """``section``'s p50 and p99 over the echo floor's p99 (same run); None if either has no figures.

    ``{'echo_p99_ms': floor, FIGURE: {'p50': ratio, 'p99': ratio}, ...}`` for each figure of
    RATIO_FIGURES[section] that has samples.
    """
    floor = echo.get('all_ms', {}).get('p99') if isinstance(echo, dict) else None
    if section not in RATIO_FIGURES or 'error' in result or floor is None or not floor > 0:
        return None
    out: dict[str, Any] = {'echo_p99_ms': floor}
    for name in RATIO_FIGURES[section]:
        fig = result.get(name, {})
        if fig.get('count'):
            out[name] = {'p50': fig['p50'] / floor, 'p99': fig['p99'] / floor}
    return out
