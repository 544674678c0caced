"""Tests of the slope guidance with MPC (Section VI): actions, waypoints, degenerate input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from walkassist_ros.control.errors import PlanningError
from walkassist_ros.control.guidance import Action, GainSchedule, Guidance, Measurement, PlanPiece
from walkassist_ros.control.params import Config, Mode
from walkassist_ros.control.path import Pose2D

START = Pose2D(0.0, 0.0, math.pi / 2)
GOAL = Pose2D(6.0, 6.0, math.pi / 2)


def _guidance(mode: Mode = Mode.ACTIVE) -> Guidance:
    g = Guidance(Config(mode=mode))
    g.plan_route(START, GOAL)
    return g


def _m(**kw: float) -> Measurement:
    base = {'t': 0.0, 'x': 0.0, 'y': 0.0, 'theta': math.pi / 2, 'v': 0.25, 'omega': 0.0, 'force': 10.0, 'slope': 0.0}
    base.update(kw)
    return Measurement(**base)  # type: ignore[arg-type]


def _finite_schedule(s: GainSchedule, t0: float) -> bool:
    return all(math.isfinite(k) and k >= 0 for t in np.linspace(t0, t0 + 0.3, 31) for k in s.gains(float(t)))


def test_guide_gives_gains_for_the_period() -> None:
    """A moving, pushed walker gets non-negative finite gains over the period."""
    g = _guidance()
    out = g.step(_m())
    assert out.action is Action.GUIDE
    assert out.schedule.pieces and out.schedule.end == pytest.approx(0.25)
    assert _finite_schedule(out.schedule, 0.0)
    assert 0 <= out.p and math.isfinite(out.t_f)
    pred = out.predicted()
    assert pred['x'][-1] == pytest.approx(g.route[0].x, abs=1e-9)


def test_start_from_rest_is_k_zero() -> None:
    """Below v_tol the paper's K = 0 lets the push speed the walker up."""
    out = _guidance().step(_m(v=0.0))
    assert out.action is Action.START
    assert out.schedule.gains(0.1) == (0.0, 0.0) and not out.hold


@pytest.mark.parametrize('force', [0.0, -5.0, 0.05])
def test_released_handles_brake(force: float) -> None:
    """A force below F_tol (zero or negative) brakes with the release gain."""
    g = _guidance()
    out = g.step(_m(force=force))
    assert out.action is Action.RELEASED
    assert out.schedule.gains(0.1) == (g.params.release_gain, g.params.release_gain)


@pytest.mark.parametrize('field', ['x', 'v', 'force', 'slope', 't'])
def test_nan_input_is_a_defined_safe_result(field: str) -> None:
    """A NaN in any input gives the INVALID action with braking, never a NaN gain."""
    out = _guidance().step(_m(**{field: math.nan}))
    assert out.action is Action.INVALID
    assert field in out.message
    k = out.schedule.gains(0.0)
    assert all(math.isfinite(v) and v > 0 for v in k)


def test_passive_uphill_standstill_holds() -> None:
    """Brakes only, standing on a slope the push cannot climb: the holding brake."""
    out = _guidance(Mode.PASSIVE).step(_m(v=0.0, slope=0.14, force=10.0))
    assert out.action is Action.HOLD and out.hold
    assert 'cannot move' in out.message


def test_active_uphill_standstill_starts() -> None:
    """With gravity compensation the same push starts the walker."""
    out = _guidance(Mode.ACTIVE).step(_m(v=0.0, slope=0.14, force=10.0))
    assert out.action is Action.START and not out.hold


def test_start_equal_to_goal_is_reached_at_once() -> None:
    """No route when start equals goal: the goal is reached, the walker brakes."""
    g = Guidance(Config())
    g.plan_route(START, START)
    assert g.goal_reached
    out = g.step(_m())
    assert out.action is Action.GOAL and out.goal_reached


def test_no_route_is_idle() -> None:
    """Without a route the guidance brakes (IDLE), it does not guide."""
    g = Guidance(Config())
    out = g.step(_m())
    assert out.action is Action.IDLE and out.schedule.gains(0.0)[0] > 0


def test_waypoint_behind_is_passed_and_goal_behind_is_defined() -> None:
    """A waypoint already passed is skipped; a goal behind the walker still gives finite gains."""
    g = Guidance(Config())
    g.set_route([Pose2D(0.0, -1.0, math.pi / 2), Pose2D(0.0, -2.0, math.pi / 2)])
    out = g.step(_m(v=0.2))
    assert out.waypoint_index == 1
    assert _finite_schedule(out.schedule, 0.0)


def test_unreachable_heading_gives_finite_gains() -> None:
    """A waypoint beside the walker with the opposite heading plans without NaN."""
    g = Guidance(Config())
    g.set_route([Pose2D(0.5, 0.3, -math.pi / 2)])
    out = g.step(_m(v=0.2))
    assert _finite_schedule(out.schedule, 0.0)


def test_bad_route_is_refused() -> None:
    """A non-finite waypoint is refused with a clear error."""
    with pytest.raises(PlanningError, match='waypoint 0'):
        Guidance(Config()).set_route([Pose2D(math.nan, 0.0, 0.0)])


def test_goal_commit_and_arrival() -> None:
    """Near the goal the plan commits; at the arrival time the goal is reached."""
    g = Guidance(Config())
    g.set_route([Pose2D(0.0, 0.06, math.pi / 2)])
    out = g.step(_m(v=0.3))
    assert out.arrival_time is not None and 0.0 < out.arrival_time <= 0.25 * 1.3
    again = g.step(_m(t=0.1, y=0.03, v=0.3))
    assert again.message == 'final approach' and again.schedule is out.schedule
    done = g.step(_m(t=out.arrival_time, y=0.06, v=0.3))
    assert done.action is Action.GOAL and done.goal_reached


def test_schedule_interpolates_and_holds() -> None:
    """``GainSchedule`` interpolates within a piece and holds the last value after it."""
    s = GainSchedule((PlanPiece(1.0, 2.0, (0.0, 1.0, 2.0), (2.0, 1.0, 0.0)),))
    assert s.gains(1.25) == pytest.approx((0.5, 1.5))
    assert s.gains(5.0) == (2.0, 0.0)
    assert s.gains(0.0) == (0.0, 2.0)


def test_release_during_the_final_approach_brakes() -> None:
    """Letting go of the handles while committed to the goal brakes at once, and re-plans after."""
    g = Guidance(Config())
    g.set_route([Pose2D(0.0, 0.06, math.pi / 2)])
    assert g.step(_m(v=0.3)).arrival_time is not None
    out = g.step(_m(t=0.05, y=0.015, v=0.3, force=0.0))
    assert out.action is Action.RELEASED and not out.goal_reached
    again = g.step(_m(t=0.1, y=0.03, v=0.25))
    assert again.action is Action.GUIDE and again.message != 'final approach'


def test_with_progress_is_replace() -> None:
    """_with_progress carries every field of the output, as dataclasses.replace does."""
    import dataclasses

    from walkassist_ros.control.guidance import GuidanceOutput, _with_progress
    from walkassist_ros.control.progress import Level, Verdict

    values = {'t': 1.5, 'action': Action.GUIDE, 'schedule': GainSchedule(brake=0.5, hold=True), 'waypoint_index': 2,
              'goal_reached': True, 'arrival_time': 3.25, 'p': 0.2, 'a': 0.9, 'n': 4, 'planner': 'decelerate',
              't_f': 2.5, 'saturated': True, 'message': 'm', 'overrun': True, 'progress': Verdict()}
    assert set(values) == {f.name for f in dataclasses.fields(GuidanceOutput)}
    out = GuidanceOutput(**values)  # type: ignore[arg-type]
    verdict = Verdict(Level.WARN, 'stall', 'x', 1.5, 0.5)
    assert _with_progress(out, verdict) == dataclasses.replace(out, progress=verdict)


@pytest.mark.parametrize('value', [0.0, -2.5, 3, True, math.inf, -math.inf, math.nan, 1e308, None, '1',
                                   np.float64(2.0)])
@pytest.mark.parametrize('field', ['t', 'x', 'v', 'slope', 'z', 'mass'])
def test_invalid_fields_fast_check_agrees_with_the_definition(field: str, value: object) -> None:
    """The common-case check of Measurement.invalid_fields names the fields the definition names."""
    fields = {'t': 1e308, 'x': 1e308, 'y': 0.0, 'theta': 0.5, 'v': 0.2, 'omega': 0.0, 'force': 10.0, 'slope': 0.1,
              'z': 0.0, 'mass': 30.0}
    if value is None and field not in ('z', 'mass'):
        return
    fields[field] = value  # the sum of t and x overflows: finite numbers still pass
    m = Measurement(**fields)  # type: ignore[arg-type]

    def finite(v: object) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    want = [n for n in ('t', 'x', 'y', 'theta', 'v', 'omega', 'force', 'slope') if not finite(fields[n])]
    if fields['z'] is not None and not finite(fields['z']):
        want.append('z')
    if fields['mass'] is not None and not (finite(fields['mass']) and fields['mass'] > 0):  # type: ignore[operator]
        want.append('mass')
    assert m.invalid_fields() == want


def test_check_finite_bound_and_evaluation() -> None:
    """A plan whose predicted path overflows fails, one with big but finite numbers passes, bad gains fail."""
    from walkassist_ros.control.guidance import GuidanceOutput, _check_finite, _path_bounded
    from walkassist_ros.control.trajectory import QuinticTrajectory, ScaledTrajectory, TimeTransform

    def output(a1: list[float], k: tuple[float, ...] = (0.1, 0.2), scale: float | None = None) -> GuidanceOutput:
        traj: QuinticTrajectory | ScaledTrajectory = QuinticTrajectory(np.array(a1), np.zeros(6), 2.0)
        if scale is not None:
            traj = ScaledTrajectory(traj, TimeTransform(scale, 1.0))
        piece = PlanPiece(10.0, 10.25, k, k, traj, 10.0)
        return GuidanceOutput(10.0, Action.GUIDE, GainSchedule((piece,)), 0, p=0.2, t_f=2.0)

    ordinary = output([0.0, 0.3, 0.01, 0.0, 0.0, 0.0])
    assert _path_bounded(ordinary.schedule.pieces[0])
    _check_finite(ordinary)
    big = output([0.0, 0.0, 0.0, 0.0, 0.0, 1e298])  # beyond the bound, finite when evaluated: passes
    assert not _path_bounded(big.schedule.pieces[0])
    assert not _path_bounded(output([0.0, 0.0, 0.0, 0.0, 0.0, 1e298], scale=0.5).schedule.pieces[0])
    _check_finite(big)
    with np.errstate(all='ignore'):
        overflowing = (output([0.0, 0.0, 0.0, 0.0, 0.0, 1e307]), output([0.0, 0.0, 0.0, 0.0, 0.0, 1e307], scale=0.5),
                       output([math.nan, 0.0, 0.0, 0.0, 0.0, 0.0]))
        for huge in overflowing:
            with pytest.raises(PlanningError, match='predicted path'):
                _check_finite(huge)
    for k in ((0.1, math.nan), (math.inf, 0.1), (0.1, 2e12), (-2e12, 0.1)):
        with pytest.raises(PlanningError, match='gains that are not finite'):
            _check_finite(output([0.0, 0.3, 0.0, 0.0, 0.0, 0.0], k))


def test_the_prediction_grid_is_numpys_linspace() -> None:
    """_linspace gives np.linspace's floats bit for bit (steps of denormals, equal ends, inf and NaN ends too)."""
    import random

    from walkassist_ros.control.guidance import _linspace

    rng = random.Random(13)
    ends = [0.0, -0.0, 5e-324, 1e-310, 1.0, 2.5, 1e300, math.inf, -math.inf, math.nan]
    for _ in range(5000):
        a = rng.choice([*ends, rng.uniform(-10.0, 10.0), rng.uniform(0.0, 40.0)])
        b = rng.choice([*ends, rng.uniform(-10.0, 10.0), a, a + 1e-300, np.nextafter(a, math.inf)])
        n = rng.choice([0, 1, 2, 3, 20, 57])
        with np.errstate(all='ignore'):
            ours, numpy_s = _linspace(a, b, n), np.linspace(a, b, n)
        assert ours.tobytes() == numpy_s.tobytes(), (a, b, n)


def test_the_prediction_is_the_first_planned_piece() -> None:
    """predicted(): t, x, y, theta, v of the first piece with a trajectory, as np.linspace and eval give them."""
    g = _guidance()
    out = g.step(_m())
    piece = next(p for p in out.schedule.pieces if p.trajectory is not None)
    for n in (20, 7, 2):
        ts = np.linspace(max(piece.start - piece.origin, 0.0), piece.trajectory.tf, n)
        f = piece.trajectory.eval(ts)
        expected = {'t': piece.origin + ts, 'x': f.y1, 'y': f.y2, 'theta': np.arctan2(f.y2d, f.y1d),
                    'v': np.hypot(f.y1d, f.y2d)}
        pred = out.predicted(n)
        assert list(pred) == list(expected)
        assert all(pred[k].tobytes() == expected[k].tobytes() for k in expected)
    assert all(len(v) == 0 for v in g.step(_m(force=0.0)).predicted().values())
