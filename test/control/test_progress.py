"""Tests of the progress monitor (control/progress.py) and of what the guidance does with its verdicts."""

from __future__ import annotations

import dataclasses
import logging
import math

import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.guidance import Action, GainSchedule, Guidance, GuidanceOutput, Measurement
from walkassist_ros.control.params import Config, Mode, ProgressParams, config_from_mapping
from walkassist_ros.control.path import Pose2D, plan_path
from walkassist_ros.control.progress import MESSAGES, STOP_TEXT, Level, ProgressMonitor, ReferencePath
from walkassist_ros.control.terrain import terrain_from_config

DT = 0.25
START = Pose2D(0.0, 0.0, math.pi / 2)
#: A straight route north, along the flat part of no terrain (slope 0): waypoints at 2 m and 6 m.
ROUTE = (Pose2D(0.0, 2.0, math.pi / 2), Pose2D(0.0, 6.0, math.pi / 2))
P = ProgressParams()


def _flat(_y: float) -> float:
    return 0.0


def _monitor(params: ProgressParams = P) -> ProgressMonitor:
    mon = ProgressMonitor(params, period=DT, force_tol=0.1, v_bar=0.3, slope=_flat)
    mon.reset(ROUTE)
    return mon


def _m(t: float, x: float = 0.0, y: float = 0.0, *, v: float = 0.0, force: float = 10.0,
       theta: float = math.pi / 2) -> Measurement:
    return Measurement(t, x, y, theta, v, 0.0, force, 0.0)


def _out(t: float, action: Action = Action.START, index: int = 0, t_f: float = math.nan) -> GuidanceOutput:
    return GuidanceOutput(t, action, GainSchedule(), index, t_f=t_f)


def _run(mon: ProgressMonitor, steps: int, pose=lambda t: (0.0, 0.0), action: Action = Action.START,  # noqa: ANN001
         force: float = 10.0, t0: float = 0.0) -> list:
    verdicts = []
    for k in range(steps):
        t = t0 + k * DT
        x, y = pose(t)
        verdicts.append(mon.update(_m(t, x, y, force=force), _out(t, action)))
    return verdicts


def _first(verdicts: list, level: Level) -> float | None:
    return next((v.t for v in verdicts if v.level >= level), None)


def test_a_walker_standing_under_a_push_warns_then_errors() -> None:
    """Standing under a 10 N push: WARN after stall_warn, ERROR after stall_error, since the last progress."""
    verdicts = _run(_monitor(), 40)
    assert _first(verdicts, Level.WARN) == pytest.approx(P.stall_warn)
    assert _first(verdicts, Level.ERROR) == pytest.approx(P.stall_error)
    error = next(v for v in verdicts if v.level is Level.ERROR)
    assert error.reason == 'stall' and error.since == 0.0
    assert error.message == f'{MESSAGES["stall"]}: {STOP_TEXT}'
    assert all(v.level is Level.OK for v in verdicts if v.t < P.stall_warn)
    assert verdicts[-1] is error  # latched


def test_holding_under_a_push_says_the_push_cannot_move_the_walker() -> None:
    """The guidance's HOLD under a push (brakes only, uphill) is a stall with its own message."""
    verdicts = _run(_monitor(), 20, action=Action.HOLD)
    error = next(v for v in verdicts if v.level is Level.ERROR)
    assert error.reason == 'held' and 'cannot move the walker' in error.message


def test_a_walker_that_advances_stays_ok() -> None:
    """Walking at 0.28 m/s, and creeping at 0.05 m per 1.5 s, is progress."""
    assert all(v.level is Level.OK for v in _run(_monitor(), 20, pose=lambda t: (0.0, 0.28 * t), action=Action.GUIDE))
    creep = _run(_monitor(), 60, pose=lambda t: (0.0, 0.051 * math.floor(t / 1.5)), action=Action.START)
    assert all(v.level is Level.OK for v in creep)


def test_released_time_never_counts() -> None:
    """A pause (force below F_tol, the guidance brakes) of a minute is no stall; the clock runs on pushed time."""
    mon = _monitor()
    paused = _run(mon, 240, action=Action.RELEASED, force=0.0)
    assert all(v.level is Level.OK for v in paused)
    again = _run(mon, 12, t0=60.0)  # pushed again, standing: the clock starts from the pushed time only
    assert all(v.level is Level.OK for v in again[:8])
    assert again[-1].level is Level.WARN


def test_moving_away_from_the_waypoint_warns_then_errors() -> None:
    """Going backwards from the best distance: WARN beyond regress_warn, ERROR beyond regress_error."""
    def pose(t: float) -> tuple[float, float]:
        return (0.0, 1.0 - 0.3 * max(t - 1.0, 0.0)) if t > 1.0 else (0.0, t)
    verdicts = _run(_monitor(), 12, pose=pose, action=Action.GUIDE)
    regress = [v for v in verdicts if v.reason == 'regress']
    assert regress and regress[0].level is Level.WARN and regress[0].since == pytest.approx(1.0)
    assert regress[0].values['distance_to_go'] - regress[0].values['best_distance'] >= P.regress_warn
    assert verdicts[-1].level is Level.ERROR and verdicts[-1].reason == 'regress'


def test_off_the_path_asks_for_a_replan_then_errors() -> None:
    """Beside the path: WARN with a re-plan beyond off_path_warn, ERROR beyond off_path_error."""
    mon = _monitor()
    lateral = {0: 0.0, 1: 0.0, 2: 0.6, 3: 0.6, 4: 1.6}
    verdicts = [mon.update(_m(k * DT, x, 0.1 * k), _out(k * DT, Action.GUIDE)) for k, x in lateral.items()]
    assert [v.level for v in verdicts] == [Level.OK, Level.OK, Level.WARN, Level.WARN, Level.ERROR]
    assert verdicts[2].reason == 'off_path' and verdicts[2].replan and verdicts[2].since == pytest.approx(0.5)
    assert verdicts[4].reason == 'off_path' and verdicts[4].values['cross_track'] >= P.off_path_error
    assert verdicts[4].since == pytest.approx(0.5)


def test_off_the_path_with_no_replan_left_is_an_error() -> None:
    """With max_replans used up, off the path is an ERROR at off_path_warn already."""
    mon = _monitor(dataclasses.replace(P, max_replans=0))
    verdicts = _run(mon, 20, pose=lambda t: (0.15 * t, 0.2 * t), action=Action.GUIDE)
    error = next(v for v in verdicts if v.level is not Level.OK)
    assert error.level is Level.ERROR and error.reason == 'off_path' and not error.replan


def test_repeated_starts_under_a_push_warn() -> None:
    """More than max_restarts falls from GUIDE to START within the window warn; starts after a release do not."""
    mon = _monitor()
    actions = [Action.GUIDE, Action.START] * 5
    verdicts = [mon.update(_m(k * DT, 0.0, 0.1 * k), _out(k * DT, a)) for k, a in enumerate(actions)]
    reasons = [v.reason for v in verdicts]
    assert reasons.index('restarts') == 7 and set(reasons[7:]) == {'restarts'}  # from the 4th start on
    assert verdicts[-1].level is Level.WARN and verdicts[-1].values['restarts'] == 5
    mon = _monitor()
    actions = [Action.RELEASED, Action.START] * 5
    verdicts = [mon.update(_m(k * DT, 0.0, 0.1 * k, force=10.0 if a is Action.START else 0.0), _out(k * DT, a))
                for k, a in enumerate(actions)]
    assert all(v.level is Level.OK for v in verdicts)


def test_a_receding_arrival_warns() -> None:
    """A planned arrival later by more than arrival_slip for arrival_time warns (not at once)."""
    mon = _monitor()
    verdicts = []
    for k in range(60):
        t = k * DT
        t_f = 10.0 if t < 2.0 else 60.0
        verdicts.append(mon.update(_m(t, 0.0, 0.2 * t, v=0.2), _out(t, Action.GUIDE, t_f=t_f)))
    late = [v for v in verdicts if v.reason == 'arrival']
    assert late and late[0].level is Level.WARN
    assert late[0].t == pytest.approx(2.0 + P.arrival_time) and late[0].since == pytest.approx(2.0)


@pytest.mark.parametrize('field', ['t', 'x', 'y', 'theta', 'v', 'force'])
def test_nan_input_neither_triggers_nor_crashes(field: str) -> None:
    """A measurement with a NaN changes nothing: OK, and the stall clock does not run on it."""
    mon = _monitor()
    bad = dataclasses.replace(_m(0.0), **{field: math.nan})
    for k in range(100):
        v = mon.update(dataclasses.replace(bad, t=k * DT) if field != 't' else bad, _out(k * DT))
        assert v.level is Level.OK
    assert mon.update(_m(25.0), _out(25.0)).level is Level.OK


def test_reset_ends_an_error() -> None:
    """An ERROR latches until a reset (a new route or pose)."""
    mon = _monitor()
    assert _run(mon, 20)[-1].level is Level.ERROR
    assert mon.stopped is not None
    mon.reset(ROUTE)
    assert mon.stopped is None
    assert mon.update(_m(100.0), _out(100.0)).level is Level.OK


def test_cross_track_is_the_nearest_pieces_distance_bit_for_bit() -> None:
    """ReferencePath.cross_track is min(_Piece.distance) exactly: arcs, lines and a zero chord, near and beyond."""
    route = (Pose2D(1.0, 2.0, 0.3), Pose2D(1.0, 2.0, 0.3), Pose2D(4.0, 2.0, 0.0), Pose2D(5.5, 4.5, 2.0),
             Pose2D(2.0, 5.0, -2.5))
    ref = ReferencePath(Pose2D(0.0, 0.0, math.pi / 2), route, _flat)
    kinds = {abs(p.kappa) < 1e-9 for p in ref.pieces}
    assert kinds == {True, False}
    points = [(-3.0 + 0.37 * i, -2.0 + 0.29 * j) for i in range(30) for j in range(30)]
    points += [(p.x0, p.y0) for p in ref.pieces] + [(p.x1, p.y1) for p in ref.pieces]
    for x, y in points:
        assert ref.cross_track(x, y) == min(p.distance(x, y) for p in ref.pieces)


@pytest.mark.parametrize(('start', 'goal'), [
    (Pose2D(0.0, 0.0, math.pi / 2), Pose2D(6.0, 6.0, math.pi / 2)),
    (Pose2D(3.0, 0.0, math.pi), Pose2D(6.0, 0.0, -math.pi / 2)),
    (Pose2D(0.0, 0.0, math.pi / 2), Pose2D(0.87, 6.48, -2.742)),
])
def test_the_reference_path_is_the_static_planners(start: Pose2D, goal: Pose2D) -> None:
    """Built from the waypoints, the reference is the planned path: zero cross-track, the same length."""
    terrain = terrain_from_config(Config().terrain)

    def slope(y: float) -> float:
        return terrain.eval_scalar(y)[1]
    path = plan_path(start, goal, slope=slope)
    ref = ReferencePath(start, path.waypoints, slope)
    assert max(ref.cross_track(float(x), float(y)) for x, y in path.sample(0.05)[:, :2]) < 1e-6
    assert ref.distance_to_go(start.x, start.y, 0) == pytest.approx(
        path.length - path.segments[0].length + math.hypot(path.waypoints[0].x - start.x,
                                                           path.waypoints[0].y - start.y), rel=1e-9)


def test_progress_parameters_are_validated() -> None:
    """Bounds, warn <= error, on_error's choices; a parameter file's progress section is read."""
    with pytest.raises(ParameterError, match='progress.stall_warn'):
        ProgressParams(stall_warn=5.0, stall_error=4.0)
    with pytest.raises(ParameterError, match='progress.min_advance must lie in'):
        ProgressParams(min_advance=0.0)
    with pytest.raises(ParameterError, match='progress.min_advance must be a finite number'):
        ProgressParams(min_advance=math.nan)
    with pytest.raises(ParameterError, match='progress.max_restarts must be an integer'):
        ProgressParams(max_restarts=2.5)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="progress.on_error must be 'stop' or 'report'"):
        ProgressParams(on_error='ignore')
    with pytest.raises(ParameterError, match='unknown parameter.*progress: stal_warn'):
        config_from_mapping({'progress': {'stal_warn': 1.0}})
    assert config_from_mapping({'progress': {'stall_error': 6}}).progress.stall_error == 6.0


# -- what the guidance does with the verdicts ------------------------------------------------------

def _guidance(mode: Mode = Mode.ACTIVE, **progress: object) -> Guidance:
    g = Guidance(Config(mode=mode, progress=ProgressParams(**progress)))  # type: ignore[arg-type]
    g.plan_route(START, Pose2D(6.0, 6.0, math.pi / 2))
    return g


def _stand(g: Guidance, seconds: float, t0: float = 0.0, **kw: float) -> list[GuidanceOutput]:
    base = {'x': 0.0, 'y': 0.0, 'theta': math.pi / 2, 'v': 0.0, 'omega': 0.0, 'force': 10.0, 'slope': 0.1}
    base.update(kw)
    return [g.step(Measurement(t0 + k * DT, **base)) for k in range(int(seconds / DT) + 1)]  # type: ignore[arg-type]


def test_the_guidance_stops_and_holds_after_an_error(caplog: pytest.LogCaptureFixture) -> None:
    """Standing on the slope under a push: START, then STALLED with the holding brake, logged WARN then ERROR."""
    g = _guidance()
    with caplog.at_level(logging.WARNING, logger='walkassist_ros.control.progress'):
        outs = _stand(g, 6.0)
    assert outs[0].action is Action.START and outs[0].progress is not None
    stalled = [o for o in outs if o.action is Action.STALLED]
    assert stalled and stalled[0].t == pytest.approx(P.stall_error)
    assert all(o.hold and not o.schedule.pieces for o in stalled)
    assert stalled[0].progress is not None and stalled[0].progress.level is Level.ERROR
    levels = [r.levelname for r in caplog.records]
    assert levels == ['WARNING', 'ERROR']
    moving = g.step(Measurement(7.0, 0.0, 0.0, math.pi / 2, 0.2, 0.0, 10.0, 0.1))
    assert moving.action is Action.STALLED and not moving.hold and moving.schedule.brake > 0.0
    bad = g.step(Measurement(7.25, math.nan, 0.0, math.pi / 2, math.nan, 0.0, 10.0, 0.1))
    assert bad.action is Action.STALLED and bad.hold


def test_report_only_diagnoses_and_guides_on() -> None:
    """progress.on_error 'report': the ERROR rides on the output, the guidance goes on."""
    outs = _stand(_guidance(on_error='report'), 6.0)
    assert outs[-1].action is Action.START and outs[-1].progress is not None
    assert outs[-1].progress.level is Level.ERROR and STOP_TEXT not in outs[-1].progress.message


def test_a_new_route_or_pose_ends_the_stop() -> None:
    """After a stop a new route (set_route / plan_route) or reset_progress (a new pose) guides again."""
    g = _guidance()
    assert _stand(g, 5.0)[-1].action is Action.STALLED
    g.reset_progress()
    assert _stand(g, 0.0, t0=10.0)[-1].action is Action.START
    assert _stand(g, 5.0, t0=20.0)[-1].action is Action.STALLED
    g.set_route(g.route)
    assert _stand(g, 0.0, t0=30.0)[-1].action is Action.START


def test_off_the_path_replans_from_the_current_pose() -> None:
    """A walker 0.6 m beside the path: the route is re-planned from its pose to the same goal, counted."""
    g = _guidance()
    goal = g.route[-1]
    g.step(Measurement(0.0, 0.0, 0.0, math.pi / 2, 0.25, 0.0, 10.0, 0.0))
    out = g.step(Measurement(0.25, -0.6, 1.0, math.pi / 2, 0.25, 0.0, 10.0, 0.0))
    assert out.progress is not None and out.progress.reason == 'off_path' and out.progress.replan
    assert g.progress.replans == 1
    assert g.route[-1] == goal and g.path is not None
    assert g.path.start.x == pytest.approx(-0.6) and g.path.start.y == pytest.approx(1.0)
    after = g.step(Measurement(0.5, -0.6, 1.07, math.pi / 2, 0.25, 0.0, 10.0, 0.0))
    assert after.action is Action.GUIDE and after.progress is not None and after.progress.level is Level.OK
