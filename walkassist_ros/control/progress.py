"""The progress monitor: does the walker progress along its route while the user pushes?

When the model is wrong (an unknown load) the guidance of Section VI may never reach its
waypoint: brakes cannot add energy, so where the push cannot move the load the MPC's best is
K = 0 and the walker stands under a push, START after START. :class:`ProgressMonitor` watches
the guidance's measurements and outputs and says so, as a :class:`Verdict` (OK, WARN, ERROR)
with a stable message, the time the condition began and the figures behind it. The guidance
acts on it (:meth:`walkassist_ros.control.guidance.Guidance.step`): at ERROR it brakes to a
standstill and holds (Action.STALLED) until a new route or pose; off the path it re-plans.

The quantities (SI units; x, y in the world's planar frame, REP 103): the reference path
(from the pose at the route's first step through every waypoint, each piece the arc or line
leaving the previous pose along its planar heading); the distance to go D [m]; the cross-track
error e [m]; pushed time [s] (periods in which F >= force_tol [N] and the guidance guides,
starts or holds: every timer runs on it, so a pause never counts).

The criteria (``progress.*``, :class:`~walkassist_ros.control.params.ProgressParams`): stall
(D not fallen by ``min_advance`` [m] for ``stall_warn`` / ``stall_error`` [s]), regress (D above
its least by ``regress_warn`` / ``regress_error`` [m]), off the path (e above ``off_path_warn``
[m]: re-plan, at most ``max_replans``; ``off_path_error`` [m]), repeated starts (more than
``max_restarts`` within ``restart_window`` [s]: WARN), arrival receding (the planned arrival
t + t_f + reference after the waypoint / v_bar [s] later than the earliest by ``arrival_slip``
[s] for ``arrival_time`` [s]: WARN).

The level is the highest criterion's; an ERROR latches until :meth:`ProgressMonitor.reset`
(a new route, a new pose). A step whose measurement is not finite changes nothing. No rclpy
here. The thresholds' defaults, the messages and the measured margins: docs/nodes.md,
"Progress monitor".
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Protocol

from walkassist_ros.control.params import ProgressParams
from walkassist_ros.control.path import Pose2D, planar_direction, wrap_angle

__all__ = ['MESSAGES', 'Level', 'ProgressMonitor', 'ReferencePath', 'Sample', 'Step', 'Verdict']

log = logging.getLogger(__name__)


class Sample(Protocol):
    """What the monitor reads of a guidance Measurement: time [s], pose [m, m, rad], push [N]."""

    t: float
    x: float
    y: float
    theta: float
    force: float

    def invalid_fields(self) -> list[str]:
        """Names of the fields that are not finite numbers."""


class Step(Protocol):
    """What the monitor reads of a GuidanceOutput: the action, the waypoint index and t_f [s]."""

    action: Any
    waypoint_index: int
    t_f: float


_TWO_PI = 2.0 * math.pi
#: Actions in which the walker is meant to move while pushed (their values, so that this module does not
#: import the guidance): the monitor's clocks run in these only.
_MONITORED = frozenset({'start', 'guide', 'hold'})


class Level(IntEnum):
    """Severity of a verdict, as diagnostic_msgs/DiagnosticStatus orders them."""

    OK = 0
    WARN = 1
    ERROR = 2


#: The stable message of each reason (the figures go in Verdict.values).
MESSAGES: dict[str, str] = {
    'ok': 'progressing along the route',
    'stall': 'no progress along the route while pushed',
    'held': 'no progress: the push cannot move the walker (holding)',
    'regress': 'moving away from the waypoint',
    'off_path': 'off the path',
    'restarts': 'repeated starts under a push',
    'arrival': 'planned arrival receding',
}
#: What the guidance does at ERROR with progress.on_error 'stop', appended to the message.
STOP_TEXT = 'stopped: braking to a standstill and holding until a new route or pose'


@dataclass(frozen=True, slots=True)
class Verdict:
    """The monitor's verdict on a step.

    ``level``; ``reason`` (a key of MESSAGES); ``message`` (stable text); ``t`` [s] of the
    step; ``since`` [s]: when the condition began (the last progress for a stall, the
    smallest distance for a regress, the first step off the path), NaN when OK;
    ``replan``: the guidance is asked to re-plan from the current pose; ``values``: the
    figures (distance_to_go [m], best_distance [m], no_progress [s of pushed time],
    cross_track [m], restarts, planned_arrival [s], replans).
    """

    level: Level = Level.OK
    reason: str = 'ok'
    message: str = MESSAGES['ok']
    t: float = math.nan
    since: float = math.nan
    replan: bool = False
    values: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class _Piece:
    """A reference piece from (x0, y0) with planar heading phi0 [rad] to (x1, y1), all m; kappa [1/m]."""

    x0: float
    y0: float
    phi0: float
    x1: float
    y1: float
    kappa: float
    length: float
    #: What distance() needs of the arc, once: radius [m], turn (+-1), centre cx, cy [m], start angle a0 [rad].
    _arc: tuple[float, float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """The arc's centre and start angle (for a straight piece, unused)."""
        if abs(self.kappa) < 1e-9:
            object.__setattr__(self, '_arc', (0.0, 0.0, 0.0, 0.0, 0.0))
            return
        radius = 1.0 / abs(self.kappa)
        turn = 1.0 if self.kappa > 0 else -1.0
        cx = self.x0 - turn * radius * math.sin(self.phi0)
        cy = self.y0 + turn * radius * math.cos(self.phi0)
        object.__setattr__(self, '_arc', (radius, turn, cx, cy, math.atan2(self.y0 - cy, self.x0 - cx)))

    def distance(self, x: float, y: float) -> float:
        """Distance [m] from (x, y) to the piece (the nearest end when beyond it)."""
        ends = min(math.hypot(x - self.x0, y - self.y0), math.hypot(x - self.x1, y - self.y1))
        if abs(self.kappa) < 1e-9:
            dx, dy = self.x1 - self.x0, self.y1 - self.y0
            n2 = dx * dx + dy * dy
            if n2 <= 0.0:
                return ends
            s = ((x - self.x0) * dx + (y - self.y0) * dy) / n2
            if 0.0 <= s <= 1.0:
                return abs((x - self.x0) * dy - (y - self.y0) * dx) / math.sqrt(n2)
            return ends
        radius, turn, cx, cy, a0 = self._arc
        a = math.atan2(y - cy, x - cx)
        swept = ((a - a0) * turn) % _TWO_PI
        if swept <= self.length / radius:
            return abs(math.hypot(x - cx, y - cy) - radius)
        return ends


def _piece(x0: float, y0: float, phi0: float, x1: float, y1: float) -> _Piece:
    """The arc leaving (x0, y0) [m] along phi0 [rad] through (x1, y1) [m]: curvature 2 sin(beta) / chord."""
    chord = math.hypot(x1 - x0, y1 - y0)
    if chord <= 0.0:
        return _Piece(x0, y0, phi0, x1, y1, 0.0, 0.0)
    beta = wrap_angle(math.atan2(y1 - y0, x1 - x0) - phi0)
    kappa = 2.0 * math.sin(beta) / chord
    if abs(kappa) < 1e-9:
        return _Piece(x0, y0, phi0, x1, y1, 0.0, chord)
    return _Piece(x0, y0, phi0, x1, y1, kappa, abs(2.0 * beta) / abs(kappa))


def _distance_terms(p: _Piece) -> tuple[bool, float, float, float, float, float, float, float, float, float, float]:
    """What :meth:`ReferencePath.cross_track` needs of a piece.

    Arc or not, the ends [m], then the arc's radius [m], turn, centre [m], start angle and angle
    to the end [rad], or the line's chord [m], its square [m^2] and length [m].
    """
    if abs(p.kappa) < 1e-9:
        dx, dy = p.x1 - p.x0, p.y1 - p.y0
        n2 = dx * dx + dy * dy
        return False, p.x0, p.y0, p.x1, p.y1, dx, dy, n2, math.sqrt(n2), 0.0, 0.0
    radius, turn, cx, cy, a0 = p._arc
    return True, p.x0, p.y0, p.x1, p.y1, radius, turn, cx, cy, a0, p.length / radius


class ReferencePath:
    """The reference pieces of a route from a start pose (see the module docstring); lengths in m.

    ``slope(y)`` is the terrain's dz/dy at y [m], for the planar headings of the poses.
    """

    def __init__(self, start: Pose2D, route: Sequence[Pose2D], slope: Callable[[float], float]) -> None:
        """Build the pieces start -> route[0] -> ... -> route[-1]."""
        pieces = []
        prev = start
        for w in route:
            pieces.append(_piece(prev.x, prev.y, planar_direction(prev.theta, slope(prev.y)), w.x, w.y))
            prev = w
        self.pieces: tuple[_Piece, ...] = tuple(pieces)
        after = [0.0] * len(pieces)
        for k in range(len(pieces) - 2, -1, -1):
            after[k] = after[k + 1] + pieces[k + 1].length
        #: Reference length [m] after waypoint k (to the goal).
        self.after: tuple[float, ...] = tuple(after)
        self._terms = tuple(_distance_terms(p) for p in self.pieces)

    def distance_to_go(self, x: float, y: float, index: int) -> float:
        """D [m]: straight to waypoint ``index``, then along the reference to the goal."""
        k = min(max(index, 0), len(self.pieces) - 1)
        p = self.pieces[k]
        return math.hypot(p.x1 - x, p.y1 - y) + self.after[k]

    def cross_track(self, x: float, y: float) -> float:
        """The cross-track error e [m]: the distance to the nearest piece, min of :meth:`_Piece.distance`.

        The same numbers in one loop over each piece's terms (:func:`_distance_terms`), the
        ends' distances only where they are the answer.
        """
        best = math.inf
        for arc, x0, y0, x1, y1, a, b, c, d, e, f in self._terms:
            if arc:  # a radius, b turn, (c, d) centre, e start angle [rad], f the angle swept to the end [rad]
                if ((math.atan2(y - d, x - c) - e) * b) % _TWO_PI <= f:
                    dist = abs(math.hypot(x - c, y - d) - a)
                else:
                    dist = min(math.hypot(x - x0, y - y0), math.hypot(x - x1, y - y1))
            else:  # (a, b) the chord, c its square length [m^2], d its length [m]
                s = ((x - x0) * a + (y - y0) * b) / c if c > 0.0 else -1.0
                if 0.0 <= s <= 1.0:
                    dist = abs((x - x0) * b - (y - y0) * a) / d
                else:
                    dist = min(math.hypot(x - x0, y - y0), math.hypot(x - x1, y - y1))
            if dist < best:
                best = dist
        return best


class ProgressMonitor:
    """The progress monitor (see the module docstring); stepped with each guidance step."""

    def __init__(self, params: ProgressParams, *, period: float, force_tol: float, v_bar: float,
                 slope: Callable[[float], float]) -> None:
        """Monitor with ``params``; the guidance's period [s], F_tol [N], v_bar [m/s], terrain slope dz/dy(y)."""
        self.params = params
        self.period = period
        self.force_tol = force_tol
        self.v_bar = v_bar
        self.slope = slope
        self.reset(())

    # -- route and pose ------------------------------------------------------------------------

    def reset(self, route: Sequence[Pose2D]) -> None:
        """A new route (or a new pose): everything starts over, an ERROR included."""
        self.route = tuple(route)
        self.replans = 0
        self._latched: Verdict | None = None
        self._clock = 0.0  # pushed time [s]
        self._last_t: float | None = None
        self._last_pushed = False
        self._last_action = ''
        self._restarts: deque[float] = deque()
        self._off_since: float | None = None
        self._told = (Level.OK, 'ok')  # the level and reason last logged
        self._rebase()

    def rebase(self, route: Sequence[Pose2D]) -> None:
        """The route was re-planned from the current pose: new references, the clocks and counts go on."""
        self.route = tuple(route)
        self._rebase()

    def _rebase(self) -> None:
        self._ref: ReferencePath | None = None
        self._best = math.inf
        self._best_t = math.nan
        #: (pushed time [s], D [m], time [s]) of the pushed steps of the last stall_error or so of pushed time.
        self._history: deque[tuple[float, float, float]] = deque()
        self._arrival_best = math.inf
        self._slip_since: float | None = None  # pushed time since when the arrival is late
        self._slip_t = math.nan
        self._off_since = None

    @property
    def stopped(self) -> Verdict | None:
        """The latched ERROR verdict, or None."""
        return self._latched

    # -- the step -------------------------------------------------------------------------------

    def update(self, m: Sample, out: Step, *, checked: bool = False) -> Verdict:
        """The verdict after a guidance step: measurement ``m`` and the guidance's output ``out``.

        ``checked``: the caller has found every field of ``m`` finite (Measurement.invalid_fields), and it is
        not checked again.
        """
        if self._latched is not None:
            return self._latched
        if not self.route or (not checked and m.invalid_fields()):
            return Verdict(t=m.t if math.isfinite(m.t) else math.nan)
        p = self.params
        if self._ref is None:
            self._ref = ReferencePath(Pose2D(m.x, m.y, m.theta), self.route, self.slope)
        ref = self._ref
        action = out.action.value
        pushed = m.force >= self.force_tol and action in _MONITORED
        if self._last_t is not None and self._last_pushed:
            # the time since the last step belongs to its period: pushed time if the user pushed then
            gap = m.t - self._last_t
            self._clock += min(max(gap, 0.0), 2.0 * self.period) if math.isfinite(gap) else 0.0
        self._last_t, self._last_pushed = m.t, pushed
        if action == 'start' and self._last_action == 'guide' and pushed:
            self._restarts.append(self._clock)
        self._last_action = action
        while self._restarts and self._clock - self._restarts[0] > p.restart_window:
            self._restarts.popleft()

        d = ref.distance_to_go(m.x, m.y, out.waypoint_index)
        if d < self._best:
            self._best, self._best_t = d, m.t
        stalled, stall_t = self._no_progress(d, m.t, pushed)
        e = ref.cross_track(m.x, m.y)
        arrival = math.nan
        if action == 'guide' and math.isfinite(out.t_f):
            k = min(max(out.waypoint_index, 0), len(ref.after) - 1)
            arrival = m.t + out.t_f + ref.after[k] / self.v_bar
            self._arrival_best = min(self._arrival_best, arrival)
        values = {'distance_to_go': d, 'best_distance': self._best, 'no_progress': stalled, 'cross_track': e,
                  'restarts': float(len(self._restarts)), 'planned_arrival': arrival,
                  'replans': float(self.replans), 'pushed_time': self._clock}

        found: list[tuple[Level, str, float, bool]] = []  # level, reason, since, replan
        if stalled >= p.stall_warn:
            level = Level.ERROR if stalled >= p.stall_error else Level.WARN
            found.append((level, 'held' if action == 'hold' else 'stall', stall_t, False))
        if d - self._best >= p.regress_warn:
            level = Level.ERROR if d - self._best >= p.regress_error else Level.WARN
            found.append((level, 'regress', self._best_t, False))
        if e >= p.off_path_warn:
            if self._off_since is None:
                self._off_since = m.t
            can_replan = self.replans < p.max_replans
            level = Level.ERROR if e >= p.off_path_error or not can_replan else Level.WARN
            found.append((level, 'off_path', self._off_since, can_replan and level is Level.WARN))
        else:
            self._off_since = None
        if len(self._restarts) > p.max_restarts:
            found.append((Level.WARN, 'restarts', self._restarts[0], False))
        if math.isfinite(arrival):
            if arrival - self._arrival_best <= p.arrival_slip:
                self._slip_since = None
            elif self._slip_since is None:
                self._slip_since, self._slip_t = self._clock, m.t
        if self._slip_since is not None and self._clock - self._slip_since >= p.arrival_time:
            found.append((Level.WARN, 'arrival', self._slip_t, False))
        if not found:
            verdict = Verdict(t=m.t, values=values)
        else:
            level, reason, since, replan = max(found, key=lambda f: f[0])
            message = MESSAGES[reason]
            if level is Level.ERROR and p.on_error == 'stop':
                message = f'{message}: {STOP_TEXT}'
            verdict = Verdict(level, reason, message, m.t, since, replan, values)
            if level is Level.ERROR:
                self._latched = verdict
        self._tell(verdict)
        return verdict

    def _no_progress(self, d: float, t: float, pushed: bool) -> tuple[float, float]:
        """Pushed time [s] since the walker last came min_advance closer, and the time [s] it began.

        Looking back over the pushed steps: the latest one from which the distance to go has
        since fallen by min_advance marks progress, and the stall begins at the step after it
        (the first of the route when there is none). So a walker at any speed above
        min_advance / stall_warn never stalls, and the stall is timed from when the walker
        came within min_advance of where it stands.
        """
        h = self._history
        if pushed:
            h.append((self._clock, d, t))
            horizon = self.params.stall_error + 2.0 * self.period
            while len(h) > 1 and self._clock - h[1][0] > horizon:
                h.popleft()
        if not h:
            return 0.0, t
        least = d
        after = h[-1]
        for entry in reversed(h):
            if entry[1] >= least + self.params.min_advance:
                break
            least = min(least, entry[1])
            after = entry
        return self._clock - after[0], after[2]

    def _tell(self, verdict: Verdict) -> None:
        """Log a change of level or reason: WARN as a warning, ERROR as an error, back to OK as info."""
        told = (verdict.level, verdict.reason)
        if told == self._told:
            return
        self._told = told
        v = verdict.values
        figures = (f'distance to go {v.get("distance_to_go", math.nan):.3f} m, no progress for '
                   f'{v.get("no_progress", math.nan):.2f} s, cross-track {v.get("cross_track", math.nan):.3f} m')
        if verdict.level is Level.ERROR:
            log.error('progress ERROR at t = %.3f s: %s (since t = %.3f s; %s)', verdict.t, verdict.message,
                      verdict.since, figures)
        elif verdict.level is Level.WARN:
            log.warning('progress WARN at t = %.3f s: %s (since t = %.3f s; %s)', verdict.t, verdict.message,
                        verdict.since, figures)
        else:
            log.info('progress OK again at t = %.3f s', verdict.t)
