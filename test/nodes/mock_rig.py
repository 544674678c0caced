"""Test rig of the mock hardware tests: a private ROS context, spinning helpers, probe and scripted controller.

Launch-free: a private Context per test, the nodes on one executor, shut down in ``finally``.
Loops spin until a condition holds, bounded by a generous wall-clock deadline (not a timing assertion).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import to_sec
from walkassist_ros.nodes.mock_hardware import MockHardware
from walkassist_ros.nodes.wheel_messages import torque_command

__all__ = ['DT', 'Answerer', 'Probe', 'mock', 'ros', 'spin_until']

#: Tick of the mock at its default rate, s.
DT = 1.0 / 200.0


@contextmanager
def ros() -> Iterator[tuple[Context, SingleThreadedExecutor, list[Node]]]:
    """A private context and executor; the nodes appended to the list are destroyed at the end."""
    ctx = Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    nodes: list[Node] = []
    try:
        yield ctx, ex, nodes
    finally:
        ex.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=ctx)


def spin_until(ex: SingleThreadedExecutor, done: Callable[[], bool], deadline: float = 20.0) -> bool:
    """Spin until ``done()`` or the (generous) wall-clock deadline; return ``done()``."""
    end = time.monotonic() + deadline
    while not done() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    return done()


class Probe(Node):
    """Records what the mock publishes (and /diagnostics)."""

    def __init__(self, ctx: Context, sim_time: bool = False) -> None:
        super().__init__('probe', context=ctx, parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
        self.wheel: list[JointState] = []
        self.force: list[WrenchStamped] = []
        self.imu: list[Imu] = []
        self.clock: list[float] = []
        self.diag: list[tuple[str, int, str]] = []
        self.create_subscription(JointState, topics.WHEEL_STATES, self.wheel.append, topics.CONTROL_QOS)
        self.create_subscription(WrenchStamped, topics.USER_FORCE, self.force.append, topics.CONTROL_QOS)
        self.create_subscription(Imu, topics.IMU, self.imu.append, topics.CONTROL_QOS)
        self.create_subscription(Clock, topics.CLOCK, lambda m: self.clock.append(to_sec(m.clock)), 10)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 50)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diag += [(s.name, s.level[0] if isinstance(s.level, bytes) else int(s.level), s.message)
                      for s in msg.status]


class Answerer(Node):
    """A scripted controller: answers each wheel state with ``law(t, msg) -> (tau_r, tau_l, hold) | None``."""

    def __init__(self, ctx: Context, law: Callable[[float, JointState], tuple[float, float, bool] | None],
                 clock_of: Callable[[], float] | None = None) -> None:
        super().__init__('answerer', context=ctx)
        self.law = law
        self.received: list[JointState] = []
        #: ``clock_of()`` at each receipt (e.g. the mock's sim time), if given.
        self.received_at: list[float] = []
        self._clock_of = clock_of
        self.pub = self.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)
        self.create_subscription(JointState, topics.WHEEL_STATES, self._on_wheel, topics.CONTROL_QOS)

    def _on_wheel(self, msg: JointState) -> None:
        self.received.append(msg)
        if self._clock_of is not None:
            self.received_at.append(self._clock_of())
        out = self.law(to_sec(msg.header.stamp), msg)
        if out is not None:
            self.pub.publish(torque_command(msg.header.stamp, *out))


def mock(ctx: Context, **params: Any) -> MockHardware:
    """A mock with parameters given as name=value (dots as '__')."""
    return MockHardware(context=ctx, parameter_overrides=[
        Parameter(k.replace('__', '.'), value=v) for k, v in params.items()])
