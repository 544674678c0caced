"""Slope guidance with model predictive control, Section VI.

:class:`Guidance` is stepped by its caller every period dt with the measured
state, user force and slope angle; it has no clock of its own. Each step it
fits the predictive slope of eqs. (30)-(31) between the walker and the
current waypoint, plans the constant-speed trajectory (21)-(24), runs the
brake-gain algorithm of Section V (time transform (25)-(28), index (29)) and
returns the gains K(t) for the coming period, computed by eq. (20), as a
:class:`GainSchedule`. It moves through the waypoints (the slope guidance
algorithm's steps 3-6) and says when the goal is reached.

Choices the paper leaves open, and ours:

- The waypoint test: a waypoint is reached when the walker is no further
  than ``waypoint_tolerance``, or than the distance it covers in 30 % of a
  period, from the line through the waypoint normal to its heading (or past
  it). When the plan reaches a waypoint inside the coming period, the rest of
  the period follows the plan to the next waypoint from the predicted state
  there, so that the gains never jump to a plan that ends within a few
  milliseconds.
- The goal: when the plan reaches the goal within 1.3 periods the guidance
  commits to that plan (no further re-planning) and the goal is reached at
  the planned arrival time, which is when the final error is measured.
- Start from rest: with v < v_tol, K = 0 (the paper's first branch).
- Safety beyond the paper: a force below F_tol means the handles are
  released; the walker then brakes to a standstill with ``release_gain``
  instead of rolling freely (the paper's K = 0). At a standstill where the
  push cannot move the walker forwards (brakes only, uphill) the holding
  brake is engaged, and the walker never rolls back. At the goal the walker
  brakes to a standstill at ``goal_deceleration`` against the push and the
  holding brake holds it until a new route (it does not roll on at the
  release gain's pace while the user keeps pushing).
- Bounded work and numbers: a route (planned, set, or from the walker to
  its current waypoint) longer than ``max_route_length`` is refused; a step
  that runs past ``step_budget`` (time.perf_counter, checked in the t_f
  search, the gain loop and between waypoints) is cut short: it brakes as
  when planning fails and says so (``GuidanceOutput.overrun``); a plan
  whose gains or predicted path are not finite is a failed plan. None of
  these checks changes a number of a plan that passes them.
- Progress: every step goes past the progress monitor
  (:mod:`walkassist_ros.control.progress`); its verdict rides on the output
  (``GuidanceOutput.progress``). At ERROR (with ``progress.on_error`` 'stop') the
  guidance stops: it brakes to a standstill as at the goal and holds
  (Action.STALLED) until a new route (:meth:`Guidance.set_route`) or
  :meth:`Guidance.reset_progress` (a new pose). Off the path it re-plans the
  static path from the current pose to the same goal (:meth:`Guidance.plan_route`).
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

from walkassist_ros.control import kernels
from walkassist_ros.control.errors import ParameterError, PlanningError, StepOverrun
from walkassist_ros.control.flatness import brake_gains, flat_state
from walkassist_ros.control.gains import Selection, select_trajectory
from walkassist_ros.control.law import needs_hold, net_push
from walkassist_ros.control.params import Config, IndexEvaluation, RobotParams
from walkassist_ros.control.path import Pose2D, StaticPath, plan_path
from walkassist_ros.control.progress import Level, ProgressMonitor, Verdict
from walkassist_ros.control.terrain import CubicSlope, Terrain, terrain_from_config
from walkassist_ros.control.trajectory import (
    QuinticTrajectory,
    ScaledTrajectory,
    StepBudget,
    plan_constant_speed,
    prepare_speed_cost,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = ['Action', 'GainSchedule', 'Guidance', 'GuidanceOutput', 'Measurement', 'PlanPiece']

log = logging.getLogger(__name__)

#: Fraction of a period within which a waypoint counts as reached, or the goal as committed.
COMMIT_FRACTION = 0.3
#: Largest brake gain [N m s/rad] a plan may ask for: beyond it the plan has failed numerically (at the
#: singular wheel speed of eq. (20), 1e-3 rad/s, it would be 1e9 N m).
MAX_GAIN = 1e12


class Action(str, Enum):
    """What the guidance does in a period."""

    #: No route set.
    IDLE = 'idle'
    #: Moving slower than v_tol: K = 0 so that the user's push speeds the walker up.
    START = 'start'
    #: Following the planned trajectory with the selected gains.
    GUIDE = 'guide'
    #: The user's force is below F_tol: braking to a standstill.
    RELEASED = 'released'
    #: Standing, and the push cannot move the walker forwards: holding brake.
    HOLD = 'hold'
    #: The goal is reached: braking to a standstill.
    GOAL = 'goal'
    #: The measurement was not usable (not finite): braking to a standstill.
    INVALID = 'invalid'
    #: The progress monitor found no progress (ERROR): braking to a standstill, then holding, until a new route.
    STALLED = 'stalled'


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the guidance is given each period.

    t [s] on the caller's clock; pose x, y [m], heading theta [rad]; speed v
    [m/s], turn rate omega [rad/s]; user force F [N] along the heading; slope
    angle alpha [rad] (positive when the walker's +y is uphill); height z [m]
    (None: from the terrain map at y); the walker's effective mass [kg] for this
    step (None: the model's robot.mass; see :mod:`walkassist_ros.control.load`).
    """

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float
    force: float
    slope: float
    z: float | None = None
    mass: float | None = None

    def invalid_fields(self) -> list[str]:
        """Names of the fields that are not finite numbers (a mass must be positive too)."""
        if (type(self.t) is float and type(self.x) is float and type(self.y) is float  # noqa: E721 - exact types
                and type(self.theta) is float and type(self.v) is float and type(self.omega) is float
                and type(self.force) is float and type(self.slope) is float
                and math.isfinite(self.t + self.x + self.y + self.theta + self.v + self.omega + self.force + self.slope)
                and (self.z is None or (type(self.z) is float and math.isfinite(self.z)))
                and (self.mass is None or (type(self.mass) is float and math.isfinite(self.mass) and self.mass > 0.0))):
            return []  # the common case, in a few operations: floats whose sum is finite are all finite
        names = ('t', 'x', 'y', 'theta', 'v', 'omega', 'force', 'slope')
        bad = [n for n in names if not _finite(getattr(self, n))]
        if self.z is not None and not _finite(self.z):
            bad.append('z')
        if self.mass is not None and not (_finite(self.mass) and self.mass > 0.0):
            bad.append('mass')
        return bad


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True, slots=True)
class PlanPiece:
    """Gains over [start, end] [s, absolute], sampled uniformly: K_r, K_l [N m s/rad]."""

    start: float
    end: float
    K_r: tuple[float, ...]
    K_l: tuple[float, ...]
    #: The trajectory of this piece and the absolute time [s] of its t = 0.
    trajectory: QuinticTrajectory | ScaledTrajectory | None = None
    origin: float = 0.0


@dataclass(frozen=True, slots=True)
class GainSchedule:
    """Brake gains K(t) for a period, and whether the holding brake is wanted.

    ``gains(t)`` [N m s/rad] interpolates linearly within a piece and holds
    the last value after the end. ``brake`` is a constant gain used when
    there are no pieces (release, goal, hold, invalid input).
    """

    pieces: tuple[PlanPiece, ...] = ()
    brake: float = 0.0
    hold: bool = False
    _starts: tuple[float, ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        """Index the piece starts."""
        object.__setattr__(self, '_starts', tuple(p.start for p in self.pieces))

    @property
    def end(self) -> float:
        """Absolute time [s] up to which the schedule was planned (-inf without pieces)."""
        return self.pieces[-1].end if self.pieces else -math.inf

    def gains(self, t: float) -> tuple[float, float]:
        """K_r, K_l [N m s/rad] at absolute time t [s]."""
        pieces = self.pieces
        if not pieces:
            return self.brake, self.brake
        piece = pieces[max(bisect.bisect_right(self._starts, t) - 1, 0)] if len(pieces) > 1 else pieces[0]
        kr, kl = piece.K_r, piece.K_l
        n = len(kr) - 1
        start = piece.start
        span = piece.end - start
        s = (t - start) / span * n if span > 0 else 0.0
        if s <= 0.0:
            return kr[0], kl[0]
        if s >= n:
            return kr[n], kl[n]
        j = int(s)
        f = s - j
        return kr[j] + f * (kr[j + 1] - kr[j]), kl[j] + f * (kl[j + 1] - kl[j])


@dataclass(frozen=True, slots=True)
class GuidanceOutput:
    """The result of a guidance step.

    The gains for the coming period (``schedule``); the passive index p,
    speed scaling a and planner chosen for the current waypoint; which
    waypoint is current (index into the route); whether the goal is reached
    and, when the plan reaches the goal, the absolute arrival time [s];
    whether the step ran past its budget and was cut short (``overrun``).
    """

    t: float
    action: Action
    schedule: GainSchedule
    waypoint_index: int
    goal_reached: bool = False
    arrival_time: float | None = None
    p: float = math.nan
    a: float = 1.0
    n: int = 0
    planner: str = 'none'
    t_f: float = math.nan
    saturated: bool = False
    message: str = ''
    overrun: bool = False
    #: The progress monitor's verdict on this step (None: not monitored, e.g. no route).
    progress: Verdict | None = None

    @property
    def hold(self) -> bool:
        """Whether the holding brake is wanted this period."""
        return self.schedule.hold

    def predicted(self, samples_per_piece: int = 20) -> dict[str, NDArray]:
        """Predicted t [s], x, y [m], theta [rad], v [m/s] along the first planned piece, to its waypoint."""
        for piece in self.schedule.pieces:
            if piece.trajectory is None:
                continue
            ts = _linspace(max(piece.start - piece.origin, 0.0), piece.trajectory.tf, samples_per_piece)
            out = piece.trajectory.eval(ts)
            return {'t': piece.origin + ts, 'x': out.y1, 'y': out.y2, 'theta': np.arctan2(out.y2d, out.y1d),
                    'v': np.hypot(out.y1d, out.y2d)}
        return {k: np.empty(0) for k in ('t', 'x', 'y', 'theta', 'v')}


#: ``np.arange(n, dtype=float)`` for the plan's sample counts (read only).
_RANGES: dict[int, NDArray] = {}


def _linspace(start: float, stop: float, num: int) -> NDArray:
    """``np.linspace(start, stop, num)`` [s] for floats, the same floats by numpy's own steps, without its overhead."""
    grid = _RANGES.get(num)
    if grid is None:
        grid = _RANGES[num] = np.arange(num, dtype=float)
        grid.flags.writeable = False
    if num < 2:
        return np.linspace(start, stop, num)
    delta = float(stop) - float(start)
    step = delta / (num - 1)
    if step == 0:  # numpy's special case of denormal steps (gh-5437)
        y = grid / (num - 1)
        y *= delta
    else:
        y = grid * step
    y += start
    y[-1] = stop
    return y


class Guidance:
    """The slope guidance algorithm with MPC (Section VI), stepped by the caller.

    ``config`` gives the robot, the algorithm's parameters, the mode and the
    terrain map (used for the slope at waypoints and the boundary conditions
    there); ``terrain`` overrides the map.
    """

    def __init__(self, config: Config, terrain: Terrain | None = None) -> None:
        """Set up the guidance without a route."""
        self.config = config
        #: The controller's model of the walker (config.robot).
        self.model = config.robot
        #: The robot of the current step: the model with the step's mass (Measurement.mass).
        self.robot = config.robot
        self.params = config.guidance
        self.mode = config.mode
        self.terrain = terrain if terrain is not None else terrain_from_config(config.terrain, config.base_dir)
        self.route: tuple[Pose2D, ...] = ()
        self.path: StaticPath | None = None
        self.index = 0
        self.goal_reached = False
        self._committed: GuidanceOutput | None = None
        #: The unit normal (cos, sin) [1] of each route waypoint's planar heading, on _normals_terrain.
        self._normals: dict[int, tuple[float, float]] = {}
        self._normals_terrain: Terrain | None = None
        dt = self.params.period
        self._period_times = np.linspace(0.0, dt, self.params.period_samples)
        prepare_speed_cost(self.params.cost_samples)  # not in a step: no budget check can cut it short
        kernels.prepare()  # the compiled kernel where numba is installed: compiled or loaded here, not in a step
        #: The clock [s] of the step budget (time.perf_counter; a test may replace it).
        self.clock: Callable[[], float] = time.perf_counter
        g = self.params
        #: The progress monitor (control/progress.py), reset with every route.
        self.progress = ProgressMonitor(config.progress, period=g.period, force_tol=g.force_tol, v_bar=g.v_bar,
                                        slope=self._slope_of)

    # -- route -------------------------------------------------------------

    def plan_route(self, start: Pose2D, goal: Pose2D, *, replan: bool = False) -> StaticPath:
        """Plan the static path (Section IV-A) and take its waypoints as the route (steps 1-3).

        Raises PlanningError, and keeps the current route, when start or goal [m, m, rad] is not
        finite, lies farther than ``max_route_length`` [m] from the other, or the planned path
        is longer than that. ``replan``: the same goal from the current pose (the progress
        monitor's clocks and counts go on, see :meth:`set_route`).
        """
        limit = self.params.max_route_length
        for name, pose in (('start', start), ('goal', goal)):
            for key in ('x', 'y', 'theta'):
                if not _finite(getattr(pose, key)):
                    msg = f'{name}.{key} must be a finite number, got {getattr(pose, key)!r}'
                    raise PlanningError(msg)
        distance = math.hypot(goal.x - start.x, goal.y - start.y)
        if not distance <= limit:
            msg = (f'goal ({goal.x:.6g}, {goal.y:.6g}) is {distance:.6g} m from the start ({start.x:.6g}, '
                   f'{start.y:.6g}), beyond guidance.max_route_length = {limit:g} m')
            raise PlanningError(msg)
        try:
            path = plan_path(start, goal, turn_radius=self.params.turn_radius,
                             max_arc_angle=self.params.max_arc_angle, slope=self._slope_of)
        except ParameterError as err:
            raise PlanningError(str(err)) from err
        if not path.length <= limit:
            msg = (f'the route to ({goal.x:.6g}, {goal.y:.6g}) is {path.length:.3f} m long, beyond '
                   f'guidance.max_route_length = {limit:g} m')
            raise PlanningError(msg)
        self._check_route(path.waypoints)
        self.path = path
        self.set_route(path.waypoints, replan=replan)
        return path

    def _slope_of(self, y: float) -> float:
        return self.terrain.eval_scalar(y)[1]

    def _check_route(self, waypoints: Sequence[Pose2D]) -> None:
        for k, w in enumerate(waypoints):
            if not all(_finite(c) for c in (w.x, w.y, w.theta)):
                msg = f'waypoint {k} is not finite: {w}'
                raise PlanningError(msg)
        length = math.fsum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(waypoints, waypoints[1:]))
        limit = self.params.max_route_length
        if not length <= limit:
            msg = (f'route of {length:.6g} m through {len(waypoints)} waypoints is longer than '
                   f'guidance.max_route_length = {limit:g} m')
            raise PlanningError(msg)

    def set_route(self, waypoints: Sequence[Pose2D], *, replan: bool = False) -> None:
        """Follow these waypoints [m, m, rad] in order, the last being the goal; restarts the guidance.

        Raises PlanningError, and keeps the current route, when a waypoint is not finite or the
        polyline through them is longer than ``max_route_length`` [m]. A new route resets the
        progress monitor (an ERROR and its stop included); with ``replan`` (the same goal
        re-planned from the current pose) the monitor only takes the new reference path.
        """
        waypoints = tuple(waypoints)
        self._check_route(waypoints)
        self.route = waypoints
        self._normals = {}
        if self.path is not None and self.path.waypoints != self.route:
            self.path = None
        self.index = 0
        self.goal_reached = not self.route
        self._committed = None
        if replan:
            self.progress.rebase(self.route)
        else:
            self.progress.reset(self.route)

    def reset_progress(self) -> None:
        """Start the progress monitor over on the current route (a new pose): ends a stop (Action.STALLED)."""
        self.progress.reset(self.route)

    def robot_with(self, mass: float | None) -> RobotParams:
        """The model with mass ``mass`` [kg] (None: the model itself), for eqs. (13), (16)-(20) and the goal."""
        if mass is None or mass == self.model.mass:
            return self.model
        if mass != self.robot.mass:
            try:
                return dataclasses.replace(self.model, mass=mass)
            except ParameterError:
                log.warning('mass %r kg outside robot.mass bounds: the model mass is used', mass)
                return self.model
        return self.robot

    @property
    def waypoint(self) -> Pose2D | None:
        """The current waypoint, or None when the goal is reached or there is no route."""
        return self.route[self.index] if self.index < len(self.route) else None

    # -- the step ------------------------------------------------------------

    def step(self, m: Measurement) -> GuidanceOutput:
        """One MPC step, steps 4-6 of the algorithm: gains for the period starting at m.t [s].

        It never raises for a Measurement of numbers: a plan that fails (PlanningError, or a
        floating-point error on extreme input) and a step past ``step_budget`` [s] give braking
        with the release gain and a message (``overrun`` True for the latter). The progress
        monitor reviews the step (see the module docstring): its verdict is the output's
        ``progress``; after an ERROR the step brakes and holds (Action.STALLED).
        """
        stopped = self.progress.stopped
        stop = self.config.progress.on_error == 'stop'
        if stopped is None or not stop:
            out = self._step(m)
            action = out.action
            if action is Action.GOAL or action is Action.IDLE or not self.route:
                return out
            verdict = self.progress.update(m, out, checked=action is not Action.INVALID)
            if verdict.replan:
                self._replan(m, verdict)
            if verdict.level is not Level.ERROR or not stop:
                # out is this step's own (a committed plan's output is copied, never returned): set in place
                _set_progress(out, verdict)
                return out
            stopped = verdict
        return self._stalled(m, stopped)

    def _replan(self, m: Measurement, verdict: Verdict) -> None:
        """Off the path: plan the static path from the current pose to the goal (counted, even when it fails)."""
        goal = self.route[-1]
        self.progress.replans += 1
        log.warning('%s at t = %.3f s: re-planning from the current pose (%d of %d)', verdict.message, m.t,
                    self.progress.replans, self.config.progress.max_replans)
        try:
            self.plan_route(Pose2D(m.x, m.y, m.theta), goal, replan=True)
        except PlanningError as err:
            log.warning('re-planning failed: %s', err)

    def _stalled(self, m: Measurement, verdict: Verdict) -> GuidanceOutput:
        """Stopped by the progress monitor: brake to a standstill as at the goal, then hold (never roll)."""
        if m.invalid_fields():
            out = self._brake(m, Action.STALLED, verdict.message, hold=True)
        else:
            out = GuidanceOutput(m.t, Action.STALLED, self._stop_schedule(m), self.index, message=verdict.message)
        return _with_progress(out, verdict)

    def _step(self, m: Measurement) -> GuidanceOutput:
        budget = StepBudget(min(self.params.step_budget, self.params.period), self.clock)
        bad = m.invalid_fields()
        if bad:
            return self._brake(m, Action.INVALID, f'measurement not finite: {", ".join(bad)}')
        self.robot = self.robot_with(m.mass)
        if not self.route:
            if self.goal_reached:
                return self._brake(m, Action.GOAL, 'goal reached (start equals goal)')
            return self._brake(m, Action.IDLE, 'no route')
        p = self.params
        if m.force < p.force_tol and not self.goal_reached:
            self._committed = None  # a release ends the final approach too; re-plan when the user pushes again
            return self._brake(m, Action.RELEASED, f'user force {m.force:.3g} N below F_tol: braking')
        if self._committed is not None:
            arrival = self._committed.arrival_time
            assert arrival is not None
            if m.t < arrival - 1e-9:
                c = self._committed
                return GuidanceOutput(m.t, c.action, c.schedule, c.waypoint_index, False, arrival, c.p, c.a,
                                      c.n, c.planner, c.t_f, c.saturated, 'final approach')
            self._committed = None
            self.goal_reached = True
            self.index = len(self.route)
        if self.goal_reached:
            return self._goal(m)
        self._advance(m)
        push = net_push(m.force, m.theta, m.slope, self.robot, self.mode)
        if m.v < p.v_tol:
            if needs_hold(m.v, push, p.standstill_speed, p.force_tol):
                need = m.force - push
                return self._brake(m, Action.HOLD,
                                   f'push {m.force:.3g} N cannot move the walker (gravity {need:.3g} N): holding',
                                   hold=True)
            return GuidanceOutput(m.t, Action.START, GainSchedule(), self.index,
                                  message='starting: K = 0 below v_tol')
        try:
            return self._guide(m, budget)
        except StepOverrun as err:
            text = (f'guidance step cut short after {err.elapsed * 1e3:.3f} ms (budget {p.step_budget * 1e3:g} ms, '
                    f'in the {err.where}): braking')
            log.warning('%s', text)
            return self._brake(m, Action.RELEASED, text, overrun=True)
        except (PlanningError, ArithmeticError, ValueError) as err:
            log.warning('planning failed: %s', err)
            return self._brake(m, Action.RELEASED, f'planning failed: {err}')

    def _goal(self, m: Measurement) -> GuidanceOutput:
        """At the goal: brake to a standstill at ``goal_deceleration`` against the push, then hold.

        Braking with tau = -K w on both wheels gives the force 2 K v / r^2 along the path; to
        decelerate at a [m/s^2] against the push F [N] it must be F + m a, so
        K = (F + m a) r^2 / (2 v) [N m s/rad], with v no smaller than the standstill speed (the
        torque stays (F + m a) r / 2 per wheel: gentle, and within the torque limit). The
        holding brake is asked for once the walker stands, and stays until a new route. K is at
        most MAX_GAIN (an absurd push cannot make it infinite).
        """
        standing = abs(m.v) < self.params.standstill_speed
        return GuidanceOutput(m.t, Action.GOAL, self._stop_schedule(m), self.index, goal_reached=True,
                              message='goal reached: holding' if standing else 'goal reached: braking to a standstill')

    def _stop_schedule(self, m: Measurement) -> GainSchedule:
        """The braking of :meth:`_goal` (and of a stop): K = (F + m a) r^2 / (2 v) [N m s/rad], hold when standing."""
        p = self.params
        r = self.robot.wheel_radius
        v = max(abs(m.v), p.standstill_speed)
        gain = min((max(m.force, 0.0) + self.robot.mass * p.goal_deceleration) * r * r / (2.0 * v), MAX_GAIN)
        standing = abs(m.v) < p.standstill_speed
        return GainSchedule(brake=max(gain, p.release_gain), hold=standing)

    def _brake(self, m: Measurement, action: Action, message: str, *, hold: bool = False,
               overrun: bool = False) -> GuidanceOutput:
        standing = _finite(m.v) and abs(m.v) < self.params.standstill_speed
        p = self.params
        schedule = GainSchedule(brake=p.hold_gain if hold else p.release_gain, hold=hold or standing)
        return GuidanceOutput(m.t if _finite(m.t) else math.nan, action, schedule, self.index,
                              goal_reached=self.goal_reached, message=message, overrun=overrun)

    def _along(self, index: int, x: float, y: float) -> float:
        """Distance [m] from (x, y) to the line through waypoint ``index`` normal to its planar heading (< 0: past)."""
        w = self.route[index]
        normal = self._normals.get(index) if self._normals_terrain is self.terrain else None
        if normal is None:  # the same for every step to this waypoint: computed once per route and terrain
            if self._normals_terrain is not self.terrain:
                self._normals, self._normals_terrain = {}, self.terrain
            z1 = self.terrain.eval_scalar(w.y)[1]
            phi = math.atan2(math.sin(w.theta) / math.sqrt(1.0 + z1 * z1), math.cos(w.theta))
            normal = self._normals[index] = (math.cos(phi), math.sin(phi))
        return (w.x - x) * normal[0] + (w.y - y) * normal[1]

    def _advance(self, m: Measurement) -> None:
        last = len(self.route) - 1
        reach = max(self.params.waypoint_tolerance, COMMIT_FRACTION * self.params.period * max(m.v, 0.0))
        while self.index < last and self._along(self.index, m.x, m.y) <= reach:
            log.debug('waypoint %d reached at t = %.3f s', self.index, m.t)
            self.index += 1

    def _slope_model(self, y: float, z: float | None, slope: float, w: Pose2D) -> Terrain:
        """The predictive slope of eqs. (30)-(31) from the walker at y [m], height z [m], slope [rad] to w."""
        z_now = z if z is not None else self.terrain.eval_scalar(y)[0]
        z_w, z1_w, _, _ = self.terrain.eval_scalar(w.y)
        return CubicSlope.fit(y, z_now, slope, w.y, z_w, math.atan(z1_w))

    @np.errstate(all='ignore')  # extreme input: the checks of _check_finite catch what is not finite
    def _guide(self, m: Measurement, budget: StepBudget) -> GuidanceOutput:
        dt = self.params.period
        limit = self.params.max_route_length
        pieces: list[PlanPiece] = []
        first: Selection | None = None
        first_tf = math.nan
        arrival: float | None = None
        state = (m.x, m.y, m.theta, m.v, m.omega)
        slope_alpha = m.slope
        z_now = m.z
        t_rel = 0.0
        index = self.index
        horizon = dt
        while True:
            w = self.route[index]
            if pieces:
                budget.check('next waypoint')
            reach = math.hypot(w.x - state[0], w.y - state[1])
            if not reach <= limit:
                msg = f'waypoint {index} is {reach:.6g} m away, beyond guidance.max_route_length = {limit:g} m'
                raise PlanningError(msg)
            terrain = self._slope_model(state[1], z_now, slope_alpha, w)
            base = plan_constant_speed(*state, w, terrain, search=self.params.tf_search,
                                       candidates=self.params.tf_candidates, samples=self.params.cost_samples,
                                       end_curvature=self._curvature(index), budget=budget)
            span = min(horizon - t_rel, base.tf)
            times, v_from = self._index_times(span, base.tf)
            sel = select_trajectory(base, m.force, times, terrain, self.robot, self.params, self.mode, v_from,
                                    budget)
            tf = sel.trajectory.tf
            if first is None:
                first, first_tf = sel, tf
            is_goal = index == len(self.route) - 1
            if is_goal and t_rel + tf <= (1.0 + COMMIT_FRACTION) * dt:
                horizon = t_rel + tf
            end = min(horizon, t_rel + tf)
            if self.params.index_evaluation is IndexEvaluation.PERIOD and abs(end - t_rel - span) < 1e-9:
                pieces.append(PlanPiece(m.t + t_rel, m.t + end, tuple(sel.K_r.tolist()), tuple(sel.K_l.tolist()),
                                        sel.trajectory, m.t + t_rel))
            else:
                pieces.append(self._piece(sel, terrain, m.t + t_rel, m.t + end, m.force))
            if t_rel + tf > horizon - 1e-9 or is_goal:
                if is_goal and t_rel + tf <= horizon + 1e-9:
                    arrival = m.t + t_rel + tf
                break
            # the plan reaches this waypoint inside the period: continue from the predicted state there
            out = sel.trajectory.eval(np.array([tf]))
            v_arr = float(np.hypot(out.y1d[0], out.y2d[0] * math.sqrt(1.0 + terrain.eval_scalar(w.y)[1] ** 2)))
            v_next = max(v_arr, self.params.v_tol)
            state = (w.x, w.y, w.theta, v_next, v_next * self._curvature(index))
            z_w, z1_w, _, _ = self.terrain.eval_scalar(w.y)
            slope_alpha, z_now = math.atan(z1_w), z_w
            t_rel += tf
            index += 1
        assert first is not None
        out = GuidanceOutput(
            m.t, Action.GUIDE, GainSchedule(tuple(pieces)), self.index, False, arrival, first.p, first.a,
            first.n, first.planner, first_tf, first.saturated,
            'approaching the goal' if arrival is not None else '',
        )
        _check_finite(out)
        if arrival is not None:
            self._committed = out
        return out

    def _curvature(self, index: int) -> float:
        """Signed curvature [1/m] of the static path where it reaches waypoint ``index`` (0 unless 'path')."""
        if self.params.waypoint_turn_rate != 'path' or self.path is None or index >= len(self.path.segments):
            return 0.0
        seg = self.path.segments[index]
        return seg.turn / self.params.turn_radius if seg.kind == 'arc' else 0.0

    def _index_times(self, span: float, tf: float) -> tuple[NDArray, int]:
        """Where p, v, omega are evaluated [s], and from which sample on v and omega count.

        'period': p over the coming period [0, span], v and omega at its end
        (where a speed change can show); 'start': t = 0 only (as the paper's
        text reads; then a speed above v_bar cannot be corrected and the loop
        runs to its bound); 'plan': p over the whole plan, v and omega from dt on.
        """
        how = self.params.index_evaluation
        n = self.params.period_samples
        if how is IndexEvaluation.START:
            return self._period_times[:1], 0
        if how is IndexEvaluation.PLAN:
            times = np.linspace(0.0, tf, n)
            return times, min(int(np.searchsorted(times, self.params.period)), n - 1)
        if span == self.params.period:
            return self._period_times, n - 1
        return np.linspace(0.0, span, n), n - 1

    def _piece(self, sel: Selection, terrain: Terrain, start: float, end: float, force: float) -> PlanPiece:
        origin = start
        n = max(3, int(math.ceil((end - start) / self.params.period * (self.params.period_samples - 1))) + 1)
        ts = np.linspace(0.0, end - start, n)
        out = sel.trajectory.eval(ts)
        fs = flat_state(out.y1d, out.y1dd, out.y1ddd, out.y2, out.y2d, out.y2dd, out.y2ddd, terrain)
        g = brake_gains(fs, force, self.robot, self.mode)
        return PlanPiece(start, end, tuple(g.K_r.tolist()), tuple(g.K_l.tolist()), sel.trajectory, origin)


#: The slot of GuidanceOutput.progress: setting it on an output no one else holds yet (the output is frozen).
_set_progress = GuidanceOutput.progress.__set__  # type: ignore[attr-defined]


def _with_progress(out: GuidanceOutput, verdict: Verdict) -> GuidanceOutput:
    """``dataclasses.replace(out, progress=verdict)``, field by field (a quarter of its time)."""
    return GuidanceOutput(out.t, out.action, out.schedule, out.waypoint_index, out.goal_reached, out.arrival_time,
                          out.p, out.a, out.n, out.planner, out.t_f, out.saturated, out.message, out.overrun, verdict)


def _gains_ok(k: tuple[float, ...]) -> bool:
    """Whether every gain is finite and |K| <= MAX_GAIN: a sum of floats is finite only if they all are."""
    return math.isfinite(sum(k)) and max(k) <= MAX_GAIN and min(k) >= -MAX_GAIN


#: Below this bound [m, m/s] the predicted path's numbers, and their hypot, are finite with room to spare.
_FINITE_BOUND = 1e300


def _path_bounded(piece: PlanPiece) -> bool:
    """Whether a bound shows the piece's predicted path (:meth:`GuidanceOutput.predicted`) finite without evaluating it.

    The path samples t in [max(start - origin, 0), t_f]; x, y [m] and their rates [m/s] are
    bounded by the coefficients' bound over that span (for a :class:`ScaledTrajectory`, over
    the span of u, with u' between 1 and a). False means: evaluate it.
    """
    traj = piece.trajectory
    if traj is None:
        return True
    start = max(piece.start - piece.origin, 0.0)
    tf = traj.tf
    if not (math.isfinite(piece.origin + start) and math.isfinite(piece.origin + tf) and 0.0 <= start <= tf):
        return False
    factor = 1.0
    if isinstance(traj, ScaledTrajectory):
        a, gamma = traj.transform.a, traj.transform.gamma
        a = a if type(a) is float else float(np.asarray(a))
        if not (0.0 < a < math.inf and 0.0 < gamma < math.inf):
            return False
        tf = (gamma * (1.0 - a) * (1.0 - math.exp(-tf / gamma)) + a * tf) * (1.0 + 1e-6) + 1e-9  # u(t_f), eq. (27)
        factor = max(1.0, a)
        traj = traj.base
    # |y|, |y'| <= 5 sum |a_k| max(t, 1)^k over the span (k |a_k| t^(k-1) <= 5 |a_k| max(t, 1)^k), x and y at once
    scale = max(tf, 1.0)
    total1 = total2 = 0.0
    power = 1.0
    for c1, c2 in zip(traj.a1.tolist(), traj.a2.tolist()):
        total1 += abs(c1) * power
        total2 += abs(c2) * power
        power *= scale
    return max(5.0 * total1, 5.0 * total2) * factor < _FINITE_BOUND


def _check_finite(out: GuidanceOutput) -> None:
    """Raise PlanningError unless the plan's gains (|K| <= MAX_GAIN), numbers and predicted path are finite."""
    first = None
    for piece in out.schedule.pieces:
        kr, kl = piece.K_r, piece.K_l
        if not (math.isfinite(sum(kr)) and max(kr) <= MAX_GAIN and min(kr) >= -MAX_GAIN  # _gains_ok, inline
                and math.isfinite(sum(kl)) and max(kl) <= MAX_GAIN and min(kl) >= -MAX_GAIN):
            msg = (f'the plan from t = {piece.start:.3f} s has gains that are not finite or beyond {MAX_GAIN:g} '
                   f'N m s/rad')
            raise PlanningError(msg)
        if first is None and piece.trajectory is not None:
            first = piece
    arrival = out.arrival_time
    if not (math.isfinite(out.p) and math.isfinite(out.a) and math.isfinite(out.t_f)
            and (arrival is None or math.isfinite(arrival))):
        msg = f'the plan is not finite (p = {out.p}, a = {out.a}, t_f = {out.t_f} s, arrival {out.arrival_time} s)'
        raise PlanningError(msg)
    if first is not None and _path_bounded(first):
        return
    if not all(np.isfinite(v).all() for v in out.predicted().values()):
        msg = 'the predicted path of the plan is not finite'
        raise PlanningError(msg)
