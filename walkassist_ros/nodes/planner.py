"""planner: a goal pose and the current odometry give the route (waypoints) of the static path.

A thin shell over :meth:`walkassist_ros.control.guidance.Guidance.plan_route`
(Section IV-A: tangent circles of ``guidance.turn_radius``, arcs split at
``guidance.max_arc_angle``, headings on the terrain map's slope).

- Goal: a ``goal_pose`` message (frame odom, or empty; ``frame_prefix`` + odom with a prefix), or the parameters
  ``goal.x``, ``goal.y``, ``goal.theta`` with ``goal.enabled: true`` for a plain
  ``ros2 run``. Setting the goal parameters at run time replans too. The subscription is reliable
  and volatile (``topics.GOAL_QOS``), so that ``ros2 topic pub --once goal_pose ...`` and RViz's
  "2D Goal Pose" (both volatile) reach it as well as transient-local publishers; a goal in any
  other frame is refused naming the frame (``planner: goal`` ERROR).
- Start: the latest ``odom`` pose (it must be at most ``max_age.odom`` s old by its stamp).
  A goal that arrives before any odometry is planned on the first odom message. With
  ``start.from_odom: false`` the plan starts from ``start.x``, ``start.y``, ``start.theta``
  instead (a fixed start, e.g. before the walker moves; graph.py uses it).
- Output: ``waypoints`` (nav_msgs/Path, frame ``frame_prefix`` + odom, transient local so that a late
  mpc_controller still gets it): one pose per waypoint, z from the terrain map, the walker
  heading as yaw. Each new goal replans and republishes.
- Bounded goals: a goal that is not finite, lies farther than ``route.max_length`` from the
  start, or whose planned route is longer than that, is refused: ``planner: goal`` ERROR on
  /diagnostics naming the value and the bound (logged once), and the current route stays.
  Nothing non-finite is ever published. ``route.max_length`` is at most the library's
  ``guidance.max_route_length`` (the longest route the controller follows).
- Guarded callbacks: an exception in a callback (goal_pose, odom, parameters) gives
  ``planner: <callback> callback`` ERROR and one log line; the node goes on, with its route.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node

from walkassist_ros.control.errors import ControlError, ParameterError
from walkassist_ros.control.guidance import Guidance
from walkassist_ros.control.path import Pose2D, StaticPath
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import check_finite, check_fresh, now_sec, quaternion_yaw, yaw_quaternion
from walkassist_ros.nodes.diagnostics import ERROR, OK, STALE, WARN, Diagnostics
from walkassist_ros.nodes.params import (
    ParamSpec,
    config_cross_check,
    config_from_values,
    config_param_specs,
    declare_parameters,
    install_validator,
    parameter_values,
)
from walkassist_ros.nodes.spin import run_node

__all__ = ['NODE_SPECS', 'Planner', 'main', 'route_message']

#: Largest |x|, |y| [m] of a goal or fixed start given as a parameter (frame odom): 10 km, as initial_pose.
POSITION_LIMIT = 1e4

NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('goal.enabled', False, 'plan to goal.x, goal.y, goal.theta (else wait for goal_pose)'),
    ParamSpec('goal.x', 6.0, 'goal x (frame odom)', 'm', -POSITION_LIMIT, POSITION_LIMIT),
    ParamSpec('goal.y', 6.0, 'goal y (frame odom)', 'm', -POSITION_LIMIT, POSITION_LIMIT),
    ParamSpec('goal.theta', math.pi / 2, 'goal heading (frame odom)', 'rad', -2 * math.pi, 2 * math.pi),
    ParamSpec('start.from_odom', True, 'plan from the latest odom pose (else from start.x, start.y, start.theta)'),
    ParamSpec('start.x', 0.0, 'fixed start x (frame odom) when start.from_odom is false', 'm',
              -POSITION_LIMIT, POSITION_LIMIT),
    ParamSpec('start.y', 0.0, 'fixed start y (frame odom) when start.from_odom is false', 'm',
              -POSITION_LIMIT, POSITION_LIMIT),
    ParamSpec('start.theta', math.pi / 2, 'fixed start heading when start.from_odom is false', 'rad',
              -2 * math.pi, 2 * math.pi),
    ParamSpec('max_age.odom', 1.0, 'largest age of the odom stamp a plan may start from', 's', 1e-3, 3600.0),
    ParamSpec('frame_prefix', '', "put in front of the odom frame id (e.g. 'walker1/'), as "
              "robot_state_publisher's frame_prefix, so that two walkers share one TF tree", read_only=True,
              check=topics.check_frame_prefix),
    ParamSpec('route.max_length', 100.0, 'longest route planned: a goal farther from the start, or whose route '
              'is longer, is refused (at most guidance.max_route_length)', 'm', 1.0, 10000.0),
)


def _route_cross_check(config_check: Callable[[dict[str, Any]], str | None]) -> Callable[[dict[str, Any]], str | None]:
    """The library's check, then route.max_length <= guidance.max_route_length."""
    def check(values: dict[str, Any]) -> str | None:
        reason = config_check(values)
        if reason is None:
            reason = _route_length_reason(values)
        return reason
    return check


def _route_length_reason(values: dict[str, Any]) -> str | None:
    ours, library = float(values['route.max_length']), float(values['guidance.max_route_length'])
    if ours > library:
        return (f'route.max_length ({ours:g} m) must not exceed guidance.max_route_length ({library:g} m), '
                f'the longest route the controller follows')
    return None


def route_message(path: StaticPath, stamp: Any, height: Any, frame_id: str = topics.FRAME_ODOM) -> Path:
    """nav_msgs/Path of the waypoints (frame ``frame_id``, odom); ``height(y)`` [m] gives z."""
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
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
        reason = _route_length_reason(self._values)
        if reason is not None:
            raise ParameterError(reason)
        self._frame_odom = topics.prefixed(str(self._values['frame_prefix']), topics.FRAME_ODOM)
        self._start: Pose2D | None = None
        self._start_stamp: Any = None
        self._goal: Pose2D | None = None
        self._pending = False
        #: The latest planned path (None before the first plan).
        self.path: StaticPath | None = None
        self.diagnostics = Diagnostics(self)
        self._failed: set[str] = set()
        install_validator(self, self._specs, cross_check=_route_cross_check(config_cross_check()),
                          on_change=self._guarded('parameters', self._on_parameters))
        self._pub = self.create_publisher(Path, topics.WAYPOINTS, topics.LATCHED_QOS)
        self.create_subscription(PoseStamped, topics.GOAL_POSE, self._guarded('goal_pose', self._on_goal),
                                 topics.GOAL_QOS)
        self._odom_sub: Any = None
        self._subscribe_odom()
        self._fixed_start()
        self.diagnostics.set('route', WARN, 'no goal yet')
        if self._values['goal.enabled']:
            self._guarded('parameters', self._set_goal)(self._goal_from_values(self._values))

    def _guarded(self, name: str, callback: Callable[..., None]) -> Callable[..., None]:
        """``callback`` such that an exception gives ``<name> callback`` ERROR (one log line) and returns."""
        what = f'{name} callback'

        def run(*args: Any) -> None:
            try:
                callback(*args)
            except Exception as err:  # noqa: BLE001 - the node must go on, whatever the bug
                self._failed.add(what)
                self.diagnostics.set(what, ERROR, f'{type(err).__name__}: {err} (the node goes on; the route '
                                                  f'stays)')
                return
            if what in self._failed:
                self._failed.discard(what)
                self.diagnostics.set(what, OK, 'ok')
        return run

    @property
    def guidance(self) -> Guidance:
        """The library guidance object that plans (its terrain is the map)."""
        return self._guidance

    def _subscribe_odom(self) -> None:
        """Subscribe odom only when the plan starts from it (it is a 200 Hz stream); its status says which."""
        if not self._values['start.from_odom']:
            self.diagnostics.set('odom', OK, 'not used: start.from_odom is false')
        elif self._odom_sub is None:
            self._odom_sub = self.create_subscription(Odometry, topics.ODOM, self._guarded('odom', self._on_odom),
                                                      topics.CONTROL_QOS)
            self.diagnostics.set('odom', STALE, 'no odom yet')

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
        if msg.header.frame_id not in ('', self._frame_odom):
            self._refuse(f'goal in frame {msg.header.frame_id!r} refused: expected {self._frame_odom!r}')
            return
        p, q = msg.pose.position, msg.pose.orientation
        reason = check_finite('goal_pose', (p.x, p.y, q.x, q.y, q.z, q.w))
        if reason is not None:
            self._refuse(f'goal refused: {reason}')
            return
        self._set_goal(Pose2D(p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w)))

    def _refuse(self, reason: str) -> None:
        """A goal is refused: ``planner: goal`` ERROR (logged once by Diagnostics); the route stays."""
        self._pending = False
        stays = 'the current route stays' if self.path is not None else 'no route'
        self.diagnostics.set('goal', ERROR, f'{reason}; {stays}')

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
        g, s = self._goal, self._start
        limit = float(self._values['route.max_length'])
        goal_text = f'goal ({g.x:.6g}, {g.y:.6g})'
        if not all(math.isfinite(v) for v in (g.x, g.y, g.theta, s.x, s.y, s.theta)):
            self._refuse(f'{goal_text} refused: goal or start ({s.x:.6g}, {s.y:.6g}) not finite')
            return
        distance = math.hypot(g.x - s.x, g.y - s.y)
        if not distance <= limit:
            self._refuse(f'{goal_text} refused: {distance:.6g} m from the start ({s.x:.6g}, {s.y:.6g}), beyond '
                         f'route.max_length = {limit:g} m')
            return
        try:
            path = self._guidance.plan_route(s, g)
        except ControlError as err:
            self._refuse(f'{goal_text} refused: {err}')
            return
        if path.length > limit:
            self._refuse(f'{goal_text} refused: its route is {path.length:.3f} m long, beyond '
                         f'route.max_length = {limit:g} m')
            self._restore_route()
            return
        msg = route_message(path, self.get_clock().now().to_msg(), lambda y: self._guidance.terrain.eval_scalar(y)[0],
                            self._frame_odom)
        if not _finite_message(msg):
            self._refuse(f'{goal_text} refused: its route is not finite')
            self._restore_route()
            return
        self.path = path
        self._pub.publish(msg)
        self.diagnostics.set('goal', OK, f'{goal_text} accepted')
        self.diagnostics.set('route', OK, f'{path.word or "empty"} path, {len(path.waypoints)} waypoints, '
                                          f'{path.length:.3f} m to ({g.x:.3f}, {g.y:.3f}, {g.theta:.3f})',
                             {'length': path.length, 'waypoints': len(path.waypoints), 'word': path.word})
        self.get_logger().info(f'route: {path.word}, {len(path.waypoints)} waypoints, {path.length:.3f} m')

    def _restore_route(self) -> None:
        """Give the guidance back the published route after a refused plan replaced it."""
        if self.path is not None:
            self._guidance.path = self.path
            self._guidance.set_route(self.path.waypoints)
        else:
            self._guidance.set_route(())
            self._guidance.path = None


def _finite_message(msg: Path) -> bool:
    """Whether every number of the waypoints' poses is finite."""
    return all(math.isfinite(v) for ps in msg.poses for v in (
        ps.pose.position.x, ps.pose.position.y, ps.pose.position.z,
        ps.pose.orientation.x, ps.pose.orientation.y, ps.pose.orientation.z, ps.pose.orientation.w))


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run walkassist_ros planner --ros-args --params-file config/walkassist.yaml -p goal.enabled:=true``."""
    return run_node(Planner, args)


if __name__ == '__main__':
    raise SystemExit(main())
