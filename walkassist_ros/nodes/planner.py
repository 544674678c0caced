"""planner: a goal pose and the current odometry give the route (waypoints) of the static path.

A thin shell over :meth:`walkassist_ros.control.guidance.Guidance.plan_route`
(Section IV-A: tangent circles of ``guidance.turn_radius``, arcs split at
``guidance.max_arc_angle``, headings on the terrain map's slope).

- Goal: a ``goal_pose`` message (frame odom, or empty), or the parameters
  ``goal.x``, ``goal.y``, ``goal.theta`` with ``goal.enabled: true`` for a plain
  ``ros2 run``. Setting the goal parameters at run time replans too.
- Start: the latest ``odom`` pose (it must be at most ``max_age.odom`` s old by its stamp).
  A goal that arrives before any odometry is planned on the first odom message. With
  ``start.from_odom: false`` the plan starts from ``start.x``, ``start.y``, ``start.theta``
  instead (a fixed start, e.g. before the walker moves; graph.py uses it).
- Output: ``waypoints`` (nav_msgs/Path, frame odom, transient local so that a late
  mpc_controller still gets it): one pose per waypoint, z from the terrain map, the walker
  heading as yaw. Each new goal replans and republishes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node

from walkassist_ros.control.errors import ControlError
from walkassist_ros.control.guidance import Guidance
from walkassist_ros.control.path import Pose2D, StaticPath
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.common import (
    ERROR,
    OK,
    STALE,
    WARN,
    Diagnostics,
    ParamSpec,
    check_finite,
    check_fresh,
    config_cross_check,
    config_from_values,
    config_param_specs,
    declare_parameters,
    install_validator,
    now_sec,
    parameter_values,
    quaternion_yaw,
    run_node,
    yaw_quaternion,
)

__all__ = ['NODE_SPECS', 'Planner', 'main', 'route_message']

NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('goal.enabled', False, 'plan to goal.x, goal.y, goal.theta (else wait for goal_pose)'),
    ParamSpec('goal.x', 6.0, 'goal x (frame odom)', 'm'),
    ParamSpec('goal.y', 6.0, 'goal y (frame odom)', 'm'),
    ParamSpec('goal.theta', math.pi / 2, 'goal heading (frame odom)', 'rad', -2 * math.pi, 2 * math.pi),
    ParamSpec('start.from_odom', True, 'plan from the latest odom pose (else from start.x, start.y, start.theta)'),
    ParamSpec('start.x', 0.0, 'fixed start x (frame odom) when start.from_odom is false', 'm'),
    ParamSpec('start.y', 0.0, 'fixed start y (frame odom) when start.from_odom is false', 'm'),
    ParamSpec('start.theta', math.pi / 2, 'fixed start heading when start.from_odom is false', 'rad',
              -2 * math.pi, 2 * math.pi),
    ParamSpec('max_age.odom', 1.0, 'largest age of the odom stamp a plan may start from', 's', 1e-3, 3600.0),
)


def route_message(path: StaticPath, stamp: Any, height: Any) -> Path:
    """nav_msgs/Path of the waypoints (frame odom); ``height(y)`` [m] gives z."""
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = topics.FRAME_ODOM
    for w in path.waypoints:
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x, ps.pose.position.y = float(w.x), float(w.y)
        ps.pose.position.z = float(height(w.y))
        q = yaw_quaternion(w.theta)
        ps.pose.orientation.x, ps.pose.orientation.y, ps.pose.orientation.z, ps.pose.orientation.w = q
        msg.poses.append(ps)
    return msg


class Planner(Node):
    """The route planner node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, subscribe goal_pose and odom, publish waypoints (transient local)."""
        super().__init__('planner', **kwargs)
        self._config_specs = config_param_specs()
        self._specs = [*self._config_specs, *NODE_SPECS]
        self._values = declare_parameters(self, self._specs)
        self._guidance = Guidance(config_from_values(self._values))
        self._start: Pose2D | None = None
        self._start_stamp: Any = None
        self._goal: Pose2D | None = None
        self._pending = False
        #: The latest planned path (None before the first plan).
        self.path: StaticPath | None = None
        self.diagnostics = Diagnostics(self)
        install_validator(self, self._specs, cross_check=config_cross_check(), on_change=self._on_parameters)
        self._pub = self.create_publisher(Path, topics.WAYPOINTS, topics.LATCHED_QOS)
        self.create_subscription(PoseStamped, topics.GOAL_POSE, self._on_goal, topics.LATCHED_QOS)
        self._odom_sub: Any = None
        self._subscribe_odom()
        self._fixed_start()
        self.diagnostics.set('odom', STALE, 'no odom yet')
        self.diagnostics.set('route', WARN, 'no goal yet')
        if self._values['goal.enabled']:
            self._set_goal(self._goal_from_values(self._values))

    @property
    def guidance(self) -> Guidance:
        """The library guidance object that plans (its terrain is the map)."""
        return self._guidance

    def _subscribe_odom(self) -> None:
        """odom only when the plan starts from it (it is a 200 Hz stream)."""
        if self._values['start.from_odom'] and self._odom_sub is None:
            self._odom_sub = self.create_subscription(Odometry, topics.ODOM, self._on_odom, topics.CONTROL_QOS)

    def _fixed_start(self) -> None:
        v = self._values
        if not v['start.from_odom']:
            self._start = Pose2D(float(v['start.x']), float(v['start.y']), float(v['start.theta']))

    @staticmethod
    def _goal_from_values(v: dict[str, Any]) -> Pose2D:
        return Pose2D(float(v['goal.x']), float(v['goal.y']), float(v['goal.theta']))

    def _on_parameters(self, changed: dict[str, Any]) -> None:
        self._values = parameter_values(self, [s.name for s in self._specs])
        if {s.name for s in self._config_specs} & set(changed):
            self._guidance = Guidance(config_from_values(self._values))
        if any(k.startswith('start.') for k in changed):
            self._start = None
            self._fixed_start()
            self._subscribe_odom()
        if self._values['goal.enabled'] and any(k.startswith('goal.') for k in changed):
            self._set_goal(self._goal_from_values(self._values))

    def _on_goal(self, msg: PoseStamped) -> None:
        if msg.header.frame_id not in ('', topics.FRAME_ODOM):
            self.diagnostics.set('route', ERROR, f'goal in frame {msg.header.frame_id!r} refused: '
                                                 f'expected {topics.FRAME_ODOM!r}')
            return
        p, q = msg.pose.position, msg.pose.orientation
        reason = check_finite('goal_pose', (p.x, p.y, q.x, q.y, q.z, q.w))
        if reason is not None:
            self.diagnostics.set('route', ERROR, f'goal refused: {reason}')
            return
        self._set_goal(Pose2D(p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w)))

    def _set_goal(self, goal: Pose2D) -> None:
        self._goal = goal
        self._pending = True
        self._plan()

    def _on_odom(self, msg: Odometry) -> None:
        if not self._values['start.from_odom']:
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        reason = check_finite('odom', (p.x, p.y, q.x, q.y, q.z, q.w))
        if reason is None:
            reason = check_fresh('odom', msg.header.stamp, now_sec(self), float(self._values['max_age.odom']))
        if reason is not None:
            self.diagnostics.set('odom', ERROR, reason)
            return
        if self._start is None:
            self.diagnostics.set('odom', OK, 'receiving')
        self._start = Pose2D(p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w))
        self._start_stamp = msg.header.stamp
        if self._pending:
            self._plan()

    def _plan(self) -> None:
        if self._goal is None or not self._pending:
            return
        if self._start is None:
            self.diagnostics.set('route', WARN, 'goal set, waiting for odom to plan from')
            return
        self._pending = False
        try:
            path = self._guidance.plan_route(self._start, self._goal)
        except ControlError as err:
            self.diagnostics.set('route', ERROR, f'planning failed: {err}')
            return
        self.path = path
        self._pub.publish(route_message(path, self.get_clock().now().to_msg(),
                                        lambda y: self._guidance.terrain.eval_scalar(y)[0]))
        g = self._goal
        self.diagnostics.set('route', OK, f'{path.word or "empty"} path, {len(path.waypoints)} waypoints, '
                                          f'{path.length:.3f} m to ({g.x:.3f}, {g.y:.3f}, {g.theta:.3f})',
                             {'length': path.length, 'waypoints': len(path.waypoints), 'word': path.word})
        self.get_logger().info(f'route: {path.word}, {len(path.waypoints)} waypoints, {path.length:.3f} m')


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run walkassist_ros planner --ros-args --params-file config/walkassist.yaml -p goal.enabled:=true``."""
    return run_node(Planner, args)


if __name__ == '__main__':
    raise SystemExit(main())
