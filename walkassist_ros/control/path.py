"""Static path planning: waypoints from circular arcs and a tangent line (paper, Sec. IV-A).

Two starting circles of radius ``c`` [m] touch the start position and
direction, two ending circles of radius ``c`` touch the goal position and
direction. Each pair of one starting and one ending circle gives a path
"start arc + straight tangent line + end arc"; with ``L`` a left
(counter-clockwise) and ``R`` a right (clockwise) turn these are the words
``'LSL'``, ``'RSR'``, ``'LSR'`` and ``'RSL'``. The cross words ``'LSR'`` and
``'RSL'`` exist only when the centre distance is at least ``2 c`` [m]; the
same-side words always exist (coincident centres give a pure arc and a
zero-length line). The path with the smallest sum ``theta_s + theta_e`` [rad]
of starting and ending arc angles is chosen, because an arc is harder to
follow than a line; ties go to the shorter path [m]. Arc angles are measured
in ``[0, 2 pi)`` [rad] in the turning direction, and an angle closer than
``tolerance`` [rad] to zero (or to ``2 pi``) counts as no arc. An arc whose
angle exceeds ``theta_m`` [rad] is split into ``ceil(angle / theta_m)`` equal
pieces. The waypoints are the ends of the segments (every arc piece and the
line), so the last waypoint is the goal; zero-length segments are dropped and
give no waypoint.

Slope. The walker moves on a surface ``z(y)`` [m]; its heading ``theta``
[rad] lives in the flattened slope plane, so that ``dx/dt = v cos(theta)``
and ``dy/dt = v sin(theta) cos(alpha)`` with ``alpha = atan(z'(y))`` [rad]
(paper eq. (3)). The geometry is planned in the ``(x, y)`` plane [m] with
planar tangent directions ``phi`` [rad]:
``phi = atan2(sin(theta) cos(alpha), cos(theta))`` for the start and the goal
and ``theta = atan2(sin(phi) / cos(alpha), cos(phi))`` at every waypoint,
with ``alpha`` taken at that waypoint's ``y`` [m]. Without a slope
``theta = phi``. The first segment starts exactly at the start and the goal
waypoint is exactly the goal; headings are wrapped to ``(-pi, pi]`` [rad].

Parameters the paper does not give, chosen by us:

* ``c = turn_radius = 2 m``: the paper's S-shaped run turns at most at
  0.139 rad/s at about 0.3 m/s, i.e. along arcs of roughly 2 m radius.
* ``theta_m = max_arc_angle = pi / 2 rad``: it yields the paper's waypoint
  counts (2 intermediate waypoints for the S-shaped run, 4 for the
  turn-around run; the goal is one more waypoint here).

Frames follow REP 103: x [m] and y [m] in the world frame, headings [rad]
counter-clockwise from the x axis.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from walkassist_ros.control.errors import ParameterError, PlanningError

__all__ = [
    'DEFAULT_MAX_ARC_ANGLE',
    'DEFAULT_TOLERANCE',
    'DEFAULT_TURN_RADIUS',
    'WORDS',
    'PathSegment',
    'Pose2D',
    'StaticPath',
    'candidate_paths',
    'plan_path',
    'planar_direction',
    'walker_heading',
    'wrap_angle',
]

_LOG = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi

#: Default turning-circle radius c [m] (not in the paper, see the module docstring).
DEFAULT_TURN_RADIUS = 2.0
#: Default largest arc angle theta_m [rad] (not in the paper, see the module docstring).
DEFAULT_MAX_ARC_ANGLE = math.pi / 2.0
#: Default tolerance of positions [m] and angles [rad].
DEFAULT_TOLERANCE = 1e-9
#: The four path words, in the order used to break remaining ties.
WORDS: tuple[str, ...] = ('LSL', 'RSR', 'LSR', 'RSL')

_TURN = {'L': 1, 'R': -1}


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: x [m], y [m] in the world frame (REP 103) and heading theta [rad]."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True, slots=True)
class PathSegment:
    """An arc or line of a static path: length [m], angle [rad], poses with planar phi [rad]."""

    kind: Literal['arc', 'line']
    #: Start pose; its ``theta`` is the planar tangent direction phi [rad].
    start: Pose2D
    #: End pose; its ``theta`` is the planar tangent direction phi [rad].
    end: Pose2D
    #: Length along the segment [m].
    length: float
    #: Arc centre (x, y) [m], None for a line.
    center: tuple[float, float] | None
    #: +1 left (counter-clockwise), -1 right (clockwise), 0 for a line.
    turn: int
    #: Swept arc angle >= 0 [rad], 0 for a line.
    angle: float


@dataclass(frozen=True, slots=True)
class StaticPath:
    """A planned static path from start to goal: poses in m and rad, length in m."""

    #: Start pose, walker heading theta [rad] wrapped to (-pi, pi].
    start: Pose2D
    #: Goal pose, walker heading theta [rad] wrapped to (-pi, pi].
    goal: Pose2D
    #: 'LSL', 'RSR', 'LSR', 'RSL', or '' when start equals goal.
    word: str
    #: Non-degenerate segments after splitting arcs at max_arc_angle [rad].
    segments: tuple[PathSegment, ...]
    #: Segment ends with walker headings theta [rad]; excludes the start, ends with the goal.
    waypoints: tuple[Pose2D, ...]
    #: Starting arc angle theta_s before splitting [rad].
    start_arc_angle: float
    #: Ending arc angle theta_e before splitting [rad].
    end_arc_angle: float
    #: Total length, the sum of the segment lengths [m].
    length: float

    @property
    def arc_angle_sum(self) -> float:
        """Return theta_s + theta_e [rad], the selection criterion."""
        return self.start_arc_angle + self.end_arc_angle

    def sample(self, spacing: float = 0.05) -> NDArray[np.float64]:
        """Return (N, 3) rows x [m], y [m], planar phi [rad], at most spacing [m] apart.

        Every segment start is included, and the path end as the last row. A
        path without segments gives one row: the start position and its walker
        heading theta [rad], since no planar direction was planned.
        """
        if not (_is_real(spacing) and math.isfinite(spacing) and spacing > 0.0):
            msg = f'spacing must be a positive finite distance [m], got {spacing!r}'
            raise ParameterError(msg)
        if not self.segments:
            return np.array([[self.start.x, self.start.y, self.start.theta]], dtype=np.float64)
        parts: list[NDArray[np.float64]] = []
        for seg in self.segments:
            n = max(1, math.ceil(seg.length / spacing))
            s = np.arange(n, dtype=np.float64) * (seg.length / n)
            if seg.kind == 'line' or seg.center is None:
                phi = np.full(n, seg.start.theta)
                x = seg.start.x + s * math.cos(seg.start.theta)
                y = seg.start.y + s * math.sin(seg.start.theta)
            else:
                radius = seg.length / seg.angle
                phi = seg.start.theta + seg.turn * s / radius
                x = seg.center[0] + seg.turn * radius * np.sin(phi)
                y = seg.center[1] - seg.turn * radius * np.cos(phi)
                x[0], y[0] = seg.start.x, seg.start.y
            parts.append(np.column_stack((x, y, _wrap_array(phi))))
        last = self.segments[-1].end
        parts.append(np.array([[last.x, last.y, last.theta]], dtype=np.float64))
        return np.concatenate(parts, axis=0)


def wrap_angle(angle: float) -> float:
    """Wrap an angle [rad] to (-pi, pi]; values already in range are returned unchanged."""
    if -math.pi < angle <= math.pi:
        return float(angle)
    wrapped = math.remainder(angle, _TWO_PI)
    if wrapped <= -math.pi:
        wrapped += _TWO_PI
    return wrapped


def planar_direction(theta: float, dzdy: float = 0.0) -> float:
    """Return the planar direction phi [rad] of walker heading theta [rad] on slope dz/dy."""
    cos_alpha = 1.0 / math.hypot(1.0, dzdy)
    return wrap_angle(math.atan2(math.sin(theta) * cos_alpha, math.cos(theta)))


def walker_heading(phi: float, dzdy: float = 0.0) -> float:
    """Return the walker heading theta [rad] of planar direction phi [rad] on slope dz/dy."""
    cos_alpha = 1.0 / math.hypot(1.0, dzdy)
    return wrap_angle(math.atan2(math.sin(phi) / cos_alpha, math.cos(phi)))


def candidate_paths(
    start: Pose2D,
    goal: Pose2D,
    *,
    turn_radius: float = DEFAULT_TURN_RADIUS,
    max_arc_angle: float = DEFAULT_MAX_ARC_ANGLE,
    slope: Callable[[float], float] | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
) -> dict[str, StaticPath]:
    """Return every feasible word's path, in WORDS order; radius in m, angles in rad.

    Same-side words always exist; a cross word is missing when the centre
    distance is below 2 turn_radius [m]. When start equals goal each word
    gives a path without segments or waypoints. Raises ParameterError for
    invalid input.
    """
    _validate(start, goal, turn_radius, max_arc_angle, tolerance)
    start_n = Pose2D(float(start.x), float(start.y), wrap_angle(start.theta))
    goal_n = Pose2D(float(goal.x), float(goal.y), wrap_angle(goal.theta))
    phi_s = planar_direction(start_n.theta, _slope_at(slope, start_n.y))
    phi_g = planar_direction(goal_n.theta, _slope_at(slope, goal_n.y))
    result: dict[str, StaticPath] = {}
    for word in WORDS:
        path = _word_path(
            word, start_n, goal_n, phi_s, phi_g, turn_radius, max_arc_angle, slope, tolerance
        )
        if path is not None:
            result[word] = path
    return result


def plan_path(
    start: Pose2D,
    goal: Pose2D,
    *,
    turn_radius: float = DEFAULT_TURN_RADIUS,
    max_arc_angle: float = DEFAULT_MAX_ARC_ANGLE,
    slope: Callable[[float], float] | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
) -> StaticPath:
    """Plan the minimum-arc-angle static path from start to goal (paper Sec. IV-A).

    start, goal: poses, x and y [m], walker heading theta [rad].
    turn_radius: circle radius c [m], > 0.
    max_arc_angle: largest arc piece theta_m [rad], in (0, 2 pi].
    slope: optional callable y [m] -> dz/dy (dimensionless); None is flat ground.
    tolerance: positions [m] and angles [rad] closer than this count as equal.

    Start equal to goal (position and heading within tolerance) gives a path
    with word '' and no segments or waypoints; the same position with another
    heading gives a loop. Raises ParameterError for non-finite poses,
    turn_radius <= 0, max_arc_angle outside (0, 2 pi], a negative or
    non-finite tolerance, or a non-finite slope value.
    """
    _validate(start, goal, turn_radius, max_arc_angle, tolerance)
    start_n = Pose2D(float(start.x), float(start.y), wrap_angle(start.theta))
    goal_n = Pose2D(float(goal.x), float(goal.y), wrap_angle(goal.theta))
    same_position = math.hypot(goal_n.x - start_n.x, goal_n.y - start_n.y) <= tolerance
    if same_position and abs(wrap_angle(goal_n.theta - start_n.theta)) <= tolerance:
        _LOG.debug('start equals goal, empty path')
        return StaticPath(start_n, goal_n, '', (), (), 0.0, 0.0, 0.0)
    candidates = candidate_paths(
        start_n,
        goal_n,
        turn_radius=turn_radius,
        max_arc_angle=max_arc_angle,
        slope=slope,
        tolerance=tolerance,
    )
    if not candidates:  # pragma: no cover - LSL and RSR always exist
        msg = f'no path from {start!r} to {goal!r} with turn_radius={turn_radius!r}'
        raise PlanningError(msg)
    best_sum = min(p.arc_angle_sum for p in candidates.values())
    near = [p for p in candidates.values() if p.arc_angle_sum <= best_sum + tolerance]
    best_length = min(p.length for p in near)
    chosen = next(p for p in near if p.length <= best_length + tolerance)
    _LOG.debug(
        'chose %s: theta_s=%.6f rad, theta_e=%.6f rad, length=%.6f m, %d waypoints',
        chosen.word,
        chosen.start_arc_angle,
        chosen.end_arc_angle,
        chosen.length,
        len(chosen.waypoints),
    )
    return chosen


# --------------------------------------------------------------------------- helpers


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)


def _validate(
    start: Pose2D, goal: Pose2D, turn_radius: float, max_arc_angle: float, tolerance: float
) -> None:
    for name, pose in (('start', start), ('goal', goal)):
        for field_name in ('x', 'y', 'theta'):
            value = getattr(pose, field_name)
            if not (_is_real(value) and math.isfinite(value)):
                msg = f'{name}.{field_name} must be a finite number, got {value!r}'
                raise ParameterError(msg)
    if not (_is_real(turn_radius) and math.isfinite(turn_radius) and turn_radius > 0.0):
        msg = f'turn_radius must be a positive finite radius [m], got {turn_radius!r}'
        raise ParameterError(msg)
    if not (_is_real(max_arc_angle) and 0.0 < max_arc_angle <= _TWO_PI):
        msg = f'max_arc_angle must be in (0, 2 pi] rad, got {max_arc_angle!r}'
        raise ParameterError(msg)
    if not (_is_real(tolerance) and math.isfinite(tolerance) and tolerance >= 0.0):
        msg = f'tolerance must be a finite number >= 0, got {tolerance!r}'
        raise ParameterError(msg)


def _slope_at(slope: Callable[[float], float] | None, y: float) -> float:
    if slope is None:
        return 0.0
    value = slope(y)
    if not (_is_real(value) and math.isfinite(value)):
        msg = f'slope({y!r}) must be a finite dz/dy, got {value!r}'
        raise ParameterError(msg)
    return float(value)


def _wrap_array(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    wrapped = phi - _TWO_PI * np.floor((phi + math.pi) / _TWO_PI)
    return np.where(wrapped <= -math.pi, wrapped + _TWO_PI, wrapped)


def _centre(x: float, y: float, phi: float, turn: int, radius: float) -> tuple[float, float]:
    return (x - turn * radius * math.sin(phi), y + turn * radius * math.cos(phi))


def _on_circle(
    centre: tuple[float, float], phi: float, turn: int, radius: float
) -> tuple[float, float]:
    return (centre[0] + turn * radius * math.sin(phi), centre[1] - turn * radius * math.cos(phi))


def _sweep(phi_from: float, phi_to: float, turn: int, tolerance: float) -> float:
    angle = (turn * (phi_to - phi_from)) % _TWO_PI
    if angle < tolerance or angle > _TWO_PI - tolerance:
        return 0.0
    return angle


def _arc_pieces(
    begin: Pose2D,
    end_xy: tuple[float, float],
    centre: tuple[float, float],
    turn: int,
    angle: float,
    radius: float,
    max_arc_angle: float,
    tolerance: float,
) -> list[PathSegment]:
    n = max(1, math.ceil((angle - tolerance) / max_arc_angle))
    piece = angle / n
    phi0 = begin.theta
    pieces: list[PathSegment] = []
    current = begin
    for k in range(1, n + 1):
        phi = phi0 + turn * k * piece
        if k == n:
            x, y = end_xy
        else:
            x, y = _on_circle(centre, phi, turn, radius)
        nxt = Pose2D(x, y, wrap_angle(phi))
        pieces.append(PathSegment('arc', current, nxt, radius * piece, centre, turn, piece))
        current = nxt
    return pieces


def _word_path(
    word: str,
    start: Pose2D,
    goal: Pose2D,
    phi_s: float,
    phi_g: float,
    radius: float,
    max_arc_angle: float,
    slope: Callable[[float], float] | None,
    tolerance: float,
) -> StaticPath | None:
    t1, t2 = _TURN[word[0]], _TURN[word[2]]
    c1 = _centre(start.x, start.y, phi_s, t1, radius)
    c2 = _centre(goal.x, goal.y, phi_g, t2, radius)
    dx, dy = c2[0] - c1[0], c2[1] - c1[1]
    distance = math.hypot(dx, dy)
    coincident = False
    if t1 == t2:
        if distance <= tolerance:
            coincident = True
            psi = phi_g
        else:
            psi = math.atan2(dy, dx)
    else:
        if distance < 2.0 * radius - tolerance:
            return None
        line = math.sqrt(max(0.0, distance * distance - 4.0 * radius * radius))
        psi = math.atan2(dy, dx) + math.atan2(2.0 * t1 * radius, line)
    psi = wrap_angle(psi)
    theta_s = _sweep(phi_s, psi, t1, tolerance)
    theta_e = _sweep(psi, phi_g, t2, tolerance)
    goal_xy = (goal.x, goal.y)
    if coincident:
        q1 = q2 = goal_xy
    else:
        q1 = (start.x, start.y) if theta_s == 0.0 else _on_circle(c1, psi, t1, radius)
        q2 = goal_xy if theta_e == 0.0 else _on_circle(c2, psi, t2, radius)

    segments: list[PathSegment] = []
    current = Pose2D(start.x, start.y, phi_s)
    if theta_s > 0.0:
        segments += _arc_pieces(current, q1, c1, t1, theta_s, radius, max_arc_angle, tolerance)
        current = segments[-1].end
    line_length = math.hypot(q2[0] - current.x, q2[1] - current.y)
    if line_length > tolerance:
        end = Pose2D(q2[0], q2[1], psi)
        segments.append(PathSegment('line', current, end, line_length, None, 0, 0.0))
        current = end
    if theta_e > 0.0:
        segments += _arc_pieces(
            current, goal_xy, c2, t2, theta_e, radius, max_arc_angle, tolerance
        )
    if segments:
        # The path ends exactly at the goal position and planar direction.
        segments[-1] = replace(segments[-1], end=Pose2D(goal.x, goal.y, phi_g))

    waypoints = tuple(
        Pose2D(seg.end.x, seg.end.y, walker_heading(seg.end.theta, _slope_at(slope, seg.end.y)))
        for seg in segments[:-1]
    )
    if segments:
        waypoints += (goal,)
    length = math.fsum(seg.length for seg in segments)
    return StaticPath(start, goal, word, tuple(segments), waypoints, theta_s, theta_e, length)
