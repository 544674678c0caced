"""Tests of the static path planner (paper Sec. IV-A); lengths in m, angles in rad."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from itertools import pairwise

import numpy as np
import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.path import (
    WORDS,
    PathSegment,
    Pose2D,
    StaticPath,
    candidate_paths,
    plan_path,
    planar_direction,
    walker_heading,
    wrap_angle,
)

C = 2.0
THETA_M = math.pi / 2.0
TOL = 1e-9
GEOM_TOL = 1e-9
S_START = Pose2D(0.0, 0.0, math.pi / 2.0)
S_GOAL = Pose2D(6.0, 6.0, math.pi / 2.0)
TURN_START = Pose2D(3.0, 0.0, math.pi)
TURN_GOAL = Pose2D(6.0, 0.0, -math.pi / 2.0)


def paper_slope(y: float) -> float:
    """Return dz/dy of the paper's slope z(y) = 0.3 / (1 + exp(-2 (y - 3))) m at y [m]."""
    e = math.exp(-2.0 * (y - 3.0))
    return 0.6 * e / (1.0 + e) ** 2


def angle_diff(a: float, b: float) -> float:
    """Return the wrapped difference a - b [rad] in (-pi, pi]."""
    return wrap_angle(a - b)


def random_pairs(seed: int, count: int) -> Iterator[tuple[Pose2D, Pose2D]]:
    """Yield seeded random start/goal poses in a 20 m square with headings in rad."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        sx, sy, gx, gy = rng.uniform(-10.0, 10.0, size=4)
        st, gt = rng.uniform(-math.pi, math.pi, size=2)
        yield Pose2D(float(sx), float(sy), float(st)), Pose2D(float(gx), float(gy), float(gt))


def assert_path_geometry(path: StaticPath, radius: float, max_arc_angle: float) -> None:
    """Check continuity (m, rad), circles (m), straight lines (rad), lengths (m) and waypoints."""
    segs = path.segments
    assert segs, 'a path between different poses has segments'
    assert segs[0].start.x == path.start.x
    assert segs[0].start.y == path.start.y
    assert segs[-1].end.x == path.goal.x
    assert segs[-1].end.y == path.goal.y
    for a, b in pairwise(segs):
        assert math.hypot(a.end.x - b.start.x, a.end.y - b.start.y) <= GEOM_TOL
        assert abs(angle_diff(a.end.theta, b.start.theta)) <= GEOM_TOL
    for seg in segs:
        check_segment(seg, radius, max_arc_angle)
    assert math.isclose(path.length, math.fsum(s.length for s in segs), rel_tol=1e-12)
    assert len(path.waypoints) == len(segs)
    assert path.waypoints[-1] == path.goal
    for seg, wp in zip(segs, path.waypoints, strict=True):
        assert (wp.x, wp.y) == (seg.end.x, seg.end.y)
        assert -math.pi < wp.theta <= math.pi
    arcs = [s for s in segs if s.kind == 'arc']
    total_arc = math.fsum(s.angle for s in arcs)
    assert math.isclose(total_arc, path.start_arc_angle + path.end_arc_angle, abs_tol=1e-12)


def check_segment(seg: PathSegment, radius: float, max_arc_angle: float) -> None:
    """Check one segment: an arc with ends on its circle (m) and tangent phi (rad), or a line."""
    assert seg.length > 0.0
    if seg.kind == 'line':
        assert seg.center is None and seg.turn == 0 and seg.angle == 0.0
        direction = math.atan2(seg.end.y - seg.start.y, seg.end.x - seg.start.x)
        assert abs(angle_diff(direction, seg.start.theta)) <= 1e-7
        assert abs(angle_diff(seg.end.theta, seg.start.theta)) <= GEOM_TOL
        assert math.isclose(
            seg.length, math.hypot(seg.end.x - seg.start.x, seg.end.y - seg.start.y)
        )
        return
    assert seg.kind == 'arc' and seg.center is not None and seg.turn in (1, -1)
    assert 0.0 < seg.angle <= max_arc_angle + TOL
    assert math.isclose(seg.length, radius * seg.angle, rel_tol=1e-12)
    cx, cy = seg.center
    for pose in (seg.start, seg.end):
        assert abs(math.hypot(pose.x - cx, pose.y - cy) - radius) <= GEOM_TOL
        # The tangent direction is the radius vector turned by +-90 deg (rad: pi / 2).
        radial = math.atan2(pose.y - cy, pose.x - cx)
        assert abs(angle_diff(pose.theta, radial + seg.turn * math.pi / 2.0)) <= GEOM_TOL
    swept = (seg.turn * (seg.end.theta - seg.start.theta)) % (2.0 * math.pi)
    assert min(abs(swept - seg.angle), abs(swept + 2.0 * math.pi - seg.angle)) <= 1e-9


def fmt(path: StaticPath) -> list[tuple[float, float, float]]:
    """Return the waypoints x [m], y [m], theta [rad] rounded to 4 decimals."""
    return [(round(w.x, 4), round(w.y, 4), round(w.theta, 4)) for w in path.waypoints]


# ------------------------------------------------------------------ reference runs


def test_s_shaped_run_chooses_rsl_with_three_waypoints() -> None:
    """The S-shaped run (0, 0, pi/2) -> (6, 6, pi/2) [m, rad] is RSL about (2, 0) and (4, 6) m."""
    path = plan_path(S_START, S_GOAL, turn_radius=C, max_arc_angle=THETA_M)
    assert path.word == 'RSL'
    assert [s.kind for s in path.segments] == ['arc', 'line', 'arc']
    first, _, last = path.segments
    assert first.turn == -1 and first.center == pytest.approx((2.0, 0.0), abs=1e-12)
    assert last.turn == 1 and last.center == pytest.approx((4.0, 6.0), abs=1e-12)
    assert len(path.waypoints) == 3  # the paper counts 2 intermediate waypoints
    assert path.waypoints[-1] == S_GOAL
    # Symmetric about (3, 3) m: equal start and end arc angles [rad].
    assert path.start_arc_angle == pytest.approx(path.end_arc_angle, abs=1e-12)
    assert path.start_arc_angle == pytest.approx(1.0064697574, abs=1e-9)
    assert fmt(path) == [(0.9303, 1.6899, 0.5643), (5.0697, 4.3101, 0.5643), (6.0, 6.0, 1.5708)]
    assert_path_geometry(path, C, THETA_M)


def test_turn_around_run_chooses_rsr_with_five_waypoints() -> None:
    """The turn-around run (3, 0, pi) -> (6, 0, -pi/2) [m, rad] is RSR, start arc in 3 pieces."""
    path = plan_path(TURN_START, TURN_GOAL, turn_radius=C, max_arc_angle=THETA_M)
    assert path.word == 'RSR'
    assert path.start_arc_angle == pytest.approx(math.pi + math.atan(2.0), abs=1e-12)
    assert path.start_arc_angle == pytest.approx(4.25, abs=0.01)
    assert path.end_arc_angle == pytest.approx(math.pi / 2.0 - math.atan(2.0), abs=1e-12)
    kinds = [s.kind for s in path.segments]
    assert kinds == ['arc', 'arc', 'arc', 'line', 'arc']
    start_pieces = path.segments[:3]
    assert all(s.center == pytest.approx((3.0, 2.0), abs=1e-12) for s in start_pieces)
    assert all(s.angle == pytest.approx(path.start_arc_angle / 3.0) for s in start_pieces)
    assert path.segments[-1].center == pytest.approx((4.0, 0.0), abs=1e-12)
    assert len(path.waypoints) == 5  # the paper counts 4 intermediate waypoints
    assert path.waypoints[-1] == TURN_GOAL
    assert_path_geometry(path, C, THETA_M)


@pytest.mark.parametrize(
    ('start', 'goal', 'word', 'count'),
    [(S_START, S_GOAL, 'RSL', 3), (TURN_START, TURN_GOAL, 'RSR', 5)],
)
def test_reference_runs_on_the_paper_slope(
    start: Pose2D, goal: Pose2D, word: str, count: int
) -> None:
    """On the paper's slope z(y) [m] the reference runs keep their word and waypoint count."""
    path = plan_path(start, goal, turn_radius=C, max_arc_angle=THETA_M, slope=paper_slope)
    assert path.word == word
    assert len(path.waypoints) == count
    assert path.waypoints[-1] == goal
    assert_path_geometry(path, C, THETA_M)


def test_default_parameters_are_c_2_m_and_theta_m_half_pi_rad() -> None:
    """The defaults c = 2 m and theta_m = pi/2 rad reproduce the reference runs."""
    assert plan_path(S_START, S_GOAL) == plan_path(
        S_START, S_GOAL, turn_radius=2.0, max_arc_angle=math.pi / 2.0
    )
    assert len(plan_path(TURN_START, TURN_GOAL).waypoints) == 5


# ------------------------------------------------------------------ properties


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_random_paths_have_minimum_arc_sum(seed: int) -> None:
    """For seeded random poses [m, rad] the chosen word has the least theta_s + theta_e [rad]."""
    for start, goal in random_pairs(seed, 200):
        path = plan_path(start, goal, turn_radius=C, max_arc_angle=THETA_M)
        cands = candidate_paths(start, goal, turn_radius=C, max_arc_angle=THETA_M)
        assert 'LSL' in cands and 'RSR' in cands
        sums = {w: p.start_arc_angle + p.end_arc_angle for w, p in cands.items()}
        best = min(sums.values())
        assert path.start_arc_angle + path.end_arc_angle <= best + TOL
        ties = [p.length for w, p in cands.items() if sums[w] <= best + TOL]
        assert path.length <= min(ties) + TOL
        assert path == cands[path.word]


@pytest.mark.parametrize('slope', [None, paper_slope, lambda y: 0.15])
def test_random_paths_are_tangent_continuous(slope: Callable[[float], float] | None) -> None:
    """Seeded random paths join in position (m) and direction (rad) with arcs on circles of c m."""
    for start, goal in random_pairs(7, 150):
        for radius, theta_m in ((C, THETA_M), (0.7, 0.4), (3.5, 2.0 * math.pi)):
            path = plan_path(start, goal, turn_radius=radius, max_arc_angle=theta_m, slope=slope)
            assert path.word in WORDS
            assert_path_geometry(path, radius, theta_m)
            for word, cand in candidate_paths(
                start, goal, turn_radius=radius, max_arc_angle=theta_m, slope=slope
            ).items():
                assert cand.word == word
                assert_path_geometry(cand, radius, theta_m)


def test_cross_words_need_centre_distance_of_two_radii() -> None:
    """LSR and RSL exist exactly when the centre distance is at least 2 c m."""
    for start, goal in random_pairs(11, 300):
        cands = candidate_paths(start, goal, turn_radius=C)
        for word in ('LSR', 'RSL'):
            t1, t2 = (1 if ch == 'L' else -1 for ch in (word[0], word[2]))
            sx, sy, st = start.x, start.y, start.theta
            c1 = (sx - t1 * C * math.sin(st), sy + t1 * C * math.cos(st))
            c2 = (goal.x - t2 * C * math.sin(goal.theta), goal.y + t2 * C * math.cos(goal.theta))
            distance = math.dist(c1, c2)
            if abs(distance - 2.0 * C) > 1e-6:
                assert (word in cands) == (distance > 2.0 * C)


def test_arcs_are_split_into_equal_pieces_below_theta_m() -> None:
    """An arc of angle a rad becomes ceil(a / theta_m) equal pieces of at most theta_m rad."""
    for start, goal in random_pairs(5, 100):
        for theta_m in (0.3, 1.0, THETA_M, math.pi):
            path = plan_path(start, goal, max_arc_angle=theta_m)
            arcs = [s for s in path.segments if s.kind == 'arc']
            for total, centre in (
                (path.start_arc_angle, arcs[0].center if path.start_arc_angle else None),
                (path.end_arc_angle, arcs[-1].center if path.end_arc_angle else None),
            ):
                if centre is None:
                    continue
                pieces = [s for s in arcs if s.center == centre]
                assert len(pieces) == math.ceil(total / theta_m - 1e-12)
                assert all(p.angle <= theta_m + TOL for p in pieces)


def test_half_turn_exactly_two_quarter_pieces() -> None:
    """A left half circle of pi rad with theta_m = pi/2 rad gives 2 pieces, not 3."""
    path = plan_path(Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 4.0, math.pi))
    assert path.word == 'LSL'
    assert [s.kind for s in path.segments] == ['arc', 'arc']
    assert path.length == pytest.approx(2.0 * math.pi)
    assert fmt(path) == [(2.0, 2.0, 1.5708), (0.0, 4.0, 3.1416)]


def test_no_split_with_theta_m_two_pi() -> None:
    """theta_m = 2 pi rad never splits an arc, so there are at most 3 segments (m)."""
    for start, goal in random_pairs(9, 100):
        path = plan_path(start, goal, max_arc_angle=2.0 * math.pi)
        assert len(path.segments) <= 3


# ------------------------------------------------------------------ degenerate geometry


def test_straight_goal_is_a_single_line() -> None:
    """A goal 5 m straight ahead is one line with no arcs (0 rad) and one waypoint."""
    path = plan_path(Pose2D(0.0, 0.0, 0.0), Pose2D(5.0, 0.0, 0.0))
    assert path.word == 'LSL'  # ties with RSR in sum and length: the first word wins
    assert path.start_arc_angle == 0.0 and path.end_arc_angle == 0.0
    assert [s.kind for s in path.segments] == ['line']
    assert path.length == pytest.approx(5.0)
    assert path.waypoints == (Pose2D(5.0, 0.0, 0.0),)


def test_coincident_centres_give_a_pure_arc() -> None:
    """A goal on the start's left circle (centre (0, 2) m) is a pure arc of pi/2 rad, no line."""
    path = plan_path(Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 2.0, math.pi / 2.0))
    assert path.word == 'LSL'
    assert [s.kind for s in path.segments] == ['arc']
    assert path.start_arc_angle == pytest.approx(math.pi / 2.0)
    assert path.end_arc_angle == 0.0
    assert path.segments[0].center == pytest.approx((0.0, 2.0))
    assert path.length == pytest.approx(math.pi)
    assert path.waypoints == (Pose2D(2.0, 2.0, math.pi / 2.0),)


def test_same_position_other_heading_is_a_loop() -> None:
    """The same position [m] with a heading 1 rad to the left is a valid loop of 2 pi + 1 rad."""
    start = Pose2D(1.0, -2.0, 0.5)
    goal = Pose2D(1.0, -2.0, 1.5)
    path = plan_path(start, goal)
    assert path.word == 'LSL'
    assert path.start_arc_angle + path.end_arc_angle == pytest.approx(2.0 * math.pi + 1.0)
    assert path.length > 2.0 * math.pi * C
    assert path.waypoints[-1] == goal
    assert_path_geometry(path, C, THETA_M)
    back = plan_path(goal, start)
    assert back.word == 'RSR'
    assert back.length == pytest.approx(path.length)
    assert_path_geometry(back, C, THETA_M)


@pytest.mark.parametrize(
    'goal',
    [
        Pose2D(1.0, 2.0, 0.3),
        Pose2D(1.0 + 1e-12, 2.0, 0.3 + 2.0 * math.pi),
        Pose2D(1.0, 2.0 - 1e-12, 0.3 - 1e-12),
    ],
)
def test_start_equal_goal_gives_empty_path(goal: Pose2D) -> None:
    """Start equal to goal within 1e-9 m and 1e-9 rad gives word '' and no waypoints."""
    start = Pose2D(1.0, 2.0, 0.3)
    path = plan_path(start, goal)
    assert path.word == ''
    assert path.segments == () and path.waypoints == ()
    assert path.length == 0.0
    assert path.start_arc_angle == 0.0 and path.end_arc_angle == 0.0
    assert path.sample().shape == (1, 3)


def test_goal_heading_is_wrapped() -> None:
    """A goal heading of 3 pi/2 rad becomes -pi/2 rad, and -pi rad becomes pi rad."""
    path = plan_path(Pose2D(0.0, 0.0, 0.0), Pose2D(5.0, -5.0, 1.5 * math.pi))
    assert path.goal.theta == pytest.approx(-math.pi / 2.0)
    assert path.waypoints[-1] == path.goal
    path = plan_path(Pose2D(0.0, 0.0, -math.pi), Pose2D(-5.0, 0.0, -math.pi))
    assert path.start.theta == math.pi and path.goal.theta == math.pi
    assert [s.kind for s in path.segments] == ['line']


def test_wrap_angle_range() -> None:
    """wrap_angle maps any angle [rad] to (-pi, pi] and keeps in-range values unchanged."""
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(0.25) == 0.25
    assert wrap_angle(3.0 * math.pi) == pytest.approx(math.pi)
    for a in np.linspace(-20.0, 20.0, 401):
        w = wrap_angle(float(a))
        assert -math.pi < w <= math.pi
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-12)
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)


# ------------------------------------------------------------------ slope


def test_heading_conversion_round_trips() -> None:
    """planar_direction and walker_heading [rad] invert each other for slopes dz/dy up to 2."""
    rng = np.random.default_rng(3)
    for theta, dzdy in zip(
        rng.uniform(-math.pi, math.pi, 500), rng.uniform(-2.0, 2.0, 500), strict=True
    ):
        phi = planar_direction(float(theta), float(dzdy))
        assert abs(angle_diff(walker_heading(phi, float(dzdy)), float(theta))) <= 1e-12
        cos_alpha = math.cos(math.atan(float(dzdy)))
        assert math.sin(phi) * math.cos(theta) == pytest.approx(
            math.sin(theta) * cos_alpha * math.cos(phi), abs=1e-12
        )
    assert planar_direction(0.7) == 0.7 and walker_heading(0.7) == 0.7


def test_waypoint_headings_on_constant_slope() -> None:
    """With dz/dy = 0.15 the waypoint theta [rad] satisfies tan(phi) = tan(theta) cos(alpha)."""
    cos_alpha = math.cos(math.atan(0.15))
    for start, goal in random_pairs(13, 50):
        path = plan_path(start, goal, slope=lambda y: 0.15)
        first = path.segments[0].start
        assert first.theta == pytest.approx(planar_direction(start.theta, 0.15), abs=1e-12)
        for seg, wp in zip(path.segments[:-1], path.waypoints[:-1], strict=True):
            phi = seg.end.theta
            # tan relation in sin/cos form, with matching quadrant (cos has the same sign).
            assert math.sin(wp.theta) * cos_alpha * math.cos(phi) == pytest.approx(
                math.sin(phi) * math.cos(wp.theta), abs=1e-12
            )
            assert math.cos(wp.theta) * math.cos(phi) >= -1e-12
            assert abs(angle_diff(planar_direction(wp.theta, 0.15), phi)) <= 1e-12
        assert path.waypoints[-1] == goal
        assert path.segments[-1].end.theta == pytest.approx(
            planar_direction(goal.theta, 0.15), abs=1e-12
        )


def test_flat_slope_equals_no_slope() -> None:
    """A slope dz/dy = 0 gives the same path as no slope, waypoints in m and rad."""
    for start, goal in random_pairs(17, 30):
        assert plan_path(start, goal, slope=lambda y: 0.0) == plan_path(start, goal)


# ------------------------------------------------------------------ sample


def test_sample_follows_the_path() -> None:
    """sample(0.05 m) starts at the start, ends at the goal, steps <= 0.05 m, phi in rad."""
    path = plan_path(TURN_START, TURN_GOAL)
    pts = path.sample(0.05)
    assert pts.ndim == 2 and pts.shape[1] == 3
    assert pts[0] == pytest.approx([3.0, 0.0, math.pi])
    assert pts[-1] == pytest.approx([6.0, 0.0, -math.pi / 2.0])
    steps = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    assert steps.max() <= 0.05 + 1e-12
    assert steps.sum() == pytest.approx(path.length, rel=1e-3)
    assert np.all(pts[:, 2] > -math.pi) and np.all(pts[:, 2] <= math.pi)


@pytest.mark.parametrize('spacing', [0.0, -0.1, math.nan, math.inf])
def test_sample_rejects_bad_spacing(spacing: float) -> None:
    """A spacing that is not a positive finite distance [m] raises ParameterError."""
    with pytest.raises(ParameterError, match='spacing'):
        plan_path(S_START, S_GOAL).sample(spacing)


# ------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    ('start', 'goal', 'match'),
    [
        (Pose2D(math.nan, 0.0, 0.0), S_GOAL, 'start.x'),
        (Pose2D(0.0, math.inf, 0.0), S_GOAL, 'start.y'),
        (S_START, Pose2D(1.0, 1.0, math.nan), 'goal.theta'),
        (S_START, Pose2D(-math.inf, 1.0, 0.0), 'goal.x'),
    ],
)
def test_non_finite_pose_raises(start: Pose2D, goal: Pose2D, match: str) -> None:
    """A NaN or infinite pose value (m or rad) raises ParameterError naming the field."""
    with pytest.raises(ParameterError, match=match):
        plan_path(start, goal)
    with pytest.raises(ParameterError, match=match):
        candidate_paths(start, goal)


@pytest.mark.parametrize('radius', [0.0, -1.0, math.nan, math.inf])
def test_bad_turn_radius_raises(radius: float) -> None:
    """A turn_radius that is not a positive finite radius [m] raises ParameterError."""
    with pytest.raises(ParameterError, match='turn_radius'):
        plan_path(S_START, S_GOAL, turn_radius=radius)


@pytest.mark.parametrize('angle', [0.0, -0.5, 2.0 * math.pi + 1e-6, 7.0, math.nan])
def test_bad_max_arc_angle_raises(angle: float) -> None:
    """A max_arc_angle outside (0, 2 pi] rad raises ParameterError."""
    with pytest.raises(ParameterError, match='max_arc_angle'):
        plan_path(S_START, S_GOAL, max_arc_angle=angle)


@pytest.mark.parametrize('tolerance', [-1e-9, math.nan])
def test_bad_tolerance_raises(tolerance: float) -> None:
    """A negative or NaN tolerance (m, rad) raises ParameterError."""
    with pytest.raises(ParameterError, match='tolerance'):
        plan_path(S_START, S_GOAL, tolerance=tolerance)


def test_non_finite_slope_raises() -> None:
    """A slope callable returning NaN for dz/dy at some y [m] raises ParameterError."""
    with pytest.raises(ParameterError, match='slope'):
        plan_path(S_START, S_GOAL, slope=lambda y: math.nan)


def test_start_equal_goal_is_checked_after_validation() -> None:
    """Equal start and goal with a bad turn_radius [m] still raises ParameterError."""
    with pytest.raises(ParameterError, match='turn_radius'):
        plan_path(S_START, S_START, turn_radius=0.0)
