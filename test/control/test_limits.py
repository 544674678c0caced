"""Bounded parameters, bounded routes and a guidance step that cannot run away (issue 9, point 3)."""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from walkassist_ros.control import gains as gains_module
from walkassist_ros.control.errors import ParameterError, PlanningError
from walkassist_ros.control.guidance import Action, Guidance, GuidanceOutput, Measurement
from walkassist_ros.control.params import (
    BOUNDS,
    DEFAULT_CONFIG,
    Config,
    GuidanceParams,
    RobotParams,
    config_from_mapping,
    load_config,
)
from walkassist_ros.control.path import Pose2D

START = Pose2D(0.0, 0.0, math.pi / 2)
GOAL = Pose2D(6.0, 6.0, math.pi / 2)


def _m(**kw: float) -> Measurement:
    base = {'t': 0.0, 'x': 0.0, 'y': 0.0, 'theta': math.pi / 2, 'v': 0.25, 'omega': 0.0, 'force': 10.0, 'slope': 0.0}
    base.update(kw)
    return Measurement(**base)  # type: ignore[arg-type]


def _safe(out: GuidanceOutput) -> bool:
    """Finite, positive braking gains over the coming period, and no driving plan."""
    ks = [k for t in np.linspace(out.t, out.t + 0.3, 7) for k in out.schedule.gains(float(t))]
    return not out.schedule.pieces and all(math.isfinite(k) and k > 0 for k in ks)


# -- bounds ------------------------------------------------------------------------------------

def _numeric(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _numeric_fields() -> list[str]:
    names = []
    for section, obj in (('robot', RobotParams()), ('guidance', GuidanceParams())):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if _numeric(value) or (isinstance(value, tuple) and all(_numeric(v) for v in value)):
                names.append(f'{section}.{f.name}')
    return names


def test_every_numeric_parameter_has_finite_bounds_around_its_default() -> None:
    """Each numeric field of the Config (and the sigmoid terrain's numbers) has finite bounds holding its default."""
    defaults = {'robot': RobotParams(), 'guidance': GuidanceParams()}
    names = [*_numeric_fields(), 'terrain.height', 'terrain.steepness', 'terrain.center']
    missing = [n for n in names if n not in BOUNDS]
    assert not missing
    for name in names:
        b = BOUNDS[name]
        assert math.isfinite(b.low) and math.isfinite(b.high) and b.low < b.high, name
        section, key = name.split('.')
        value = Config().terrain[key] if section == 'terrain' else getattr(defaults[section], key)
        for v in (value if isinstance(value, tuple) else (value,)):
            assert b.contains(v), f'{name} default {v} outside {b}'


def _beyond(name: str) -> list[object]:
    """Values just outside the bounds of ``name`` (ints by one, floats by a relative step)."""
    b = BOUNDS[name]
    default = getattr(GuidanceParams(), name.split('.')[1], None) if name.startswith('guidance.') else None
    if isinstance(default, int):
        return [int(b.low) - 1, int(b.high) + 1]
    below = b.low if b.low_open else b.low - max(abs(b.low) * 1e-6, 1e-12)
    above = b.high if b.high_open else b.high + max(abs(b.high) * 1e-6, 1e-12)
    if isinstance(default, tuple):
        return [(below, default[1]), (default[0], above)]
    return [below, above]


@pytest.mark.parametrize('name', sorted(BOUNDS))
def test_values_beyond_a_bound_are_refused_by_name(name: str) -> None:
    """Just outside either end of its bounds a value is refused, and the message names the parameter."""
    section, key = name.split('.')
    for value in _beyond(name):
        data: dict[str, dict[str, object]] = {section: {key: value}}
        if section == 'terrain':
            data['terrain']['kind'] = 'sigmoid'
        with pytest.raises(ParameterError, match=re.escape(name)):
            config_from_mapping(data)


def test_the_reported_freeze_value_is_refused_with_its_bound(tmp_path: Path) -> None:
    """guidance.tf_candidates = 1e8 (it froze the controller) is refused, also from a parameter file."""
    with pytest.raises(ParameterError, match=r'guidance\.tf_candidates must lie in \[8, 200\], got 100000000'):
        config_from_mapping({'guidance': {'tf_candidates': 10**8}})
    p = tmp_path / 'p.yaml'
    p.write_text('/**:\n  ros__parameters:\n    guidance:\n      max_iterations: 1000000\n', encoding='utf-8')
    with pytest.raises(ParameterError, match='guidance.max_iterations'):
        load_config(p)


def test_values_in_use_are_accepted() -> None:
    """The package file and the values the tests use lie within the bounds."""
    assert load_config(DEFAULT_CONFIG).guidance == GuidanceParams()
    GuidanceParams(p_min=0.0, p_max=10.0)
    GuidanceParams(max_iterations=3)
    GuidanceParams(v_bar=0.1)
    GuidanceParams(step_budget=1e-9)
    config_from_mapping({'terrain': {'kind': 'sigmoid', 'height': -0.5, 'steepness': 5.0, 'center': -1.0}})


def test_step_budget_is_at_most_the_period() -> None:
    """A period shorter than the budget is accepted; the step's budget is then the period."""
    g = Guidance(Config().replace(guidance=GuidanceParams(period=0.05, step_budget=0.1)))
    assert g.params.step_budget == 0.1


def test_speed_scalings_at_the_loop_bound_stay_finite() -> None:
    """rho_i ** max_iterations (and rho_d ** max_iterations) are bounded so a = rho^n cannot overflow."""
    with pytest.raises(ParameterError, match='guidance.rho_i'):
        GuidanceParams(rho_i=1.5, max_iterations=10000)
    with pytest.raises(ParameterError, match='guidance.rho_d'):
        GuidanceParams(rho_d=0.5, rho_i=1.0001, max_iterations=10000)


# -- bounded routes ----------------------------------------------------------------------------

def test_a_goal_beyond_the_route_length_is_refused() -> None:
    """The reported goal (1e300, 6) is refused, naming the distance and the bound."""
    g = Guidance(Config())
    with pytest.raises(PlanningError, match=r'1e\+300 m from the start.*max_route_length = 100 m'):
        g.plan_route(START, Pose2D(1e300, 6.0, math.pi / 2))


@pytest.mark.parametrize('goal', [Pose2D(math.nan, 6.0, 0.0), Pose2D(6.0, math.inf, 0.0), Pose2D(6.0, 6.0, math.nan)])
def test_a_non_finite_goal_is_a_planning_error(goal: Pose2D) -> None:
    """A non-finite goal is a PlanningError (not a crash further on)."""
    with pytest.raises(PlanningError, match='goal'):
        Guidance(Config()).plan_route(START, goal)


def test_a_route_longer_than_the_bound_is_refused() -> None:
    """Start and goal within the bound, but the planned path longer: refused with its length."""
    g = Guidance(Config(guidance=GuidanceParams(max_route_length=8.6)))  # 8.49 m apart, the path is 8.925 m
    with pytest.raises(PlanningError, match=r'8\.925 m.*max_route_length = 8\.6 m'):
        g.plan_route(START, GOAL)


def test_a_refused_plan_keeps_the_current_route() -> None:
    """After a refused goal the guidance follows the route it had."""
    g = Guidance(Config())
    path = g.plan_route(START, GOAL)
    with pytest.raises(PlanningError):
        g.plan_route(START, Pose2D(1e300, 6.0, 0.0))
    with pytest.raises(PlanningError):
        g.set_route([Pose2D(0.0, 1.0, 0.0), Pose2D(0.0, 200.0, 0.0)])
    assert g.route == path.waypoints and g.path is path


def test_set_route_refuses_an_over_long_route() -> None:
    """Waypoints whose polyline is longer than max_route_length are refused."""
    with pytest.raises(PlanningError, match=r'route of 200 m.*max_route_length = 100 m'):
        Guidance(Config()).set_route([Pose2D(0.0, 1.0, 0.0), Pose2D(0.0, 201.0, 0.0)])


@pytest.mark.parametrize('waypoint', [Pose2D(1e300, 6.0, math.pi / 2), Pose2D(150.0, 0.0, 0.0)])
def test_a_waypoint_out_of_reach_brakes(waypoint: Pose2D) -> None:
    """A waypoint farther than max_route_length from the walker gives braking, never a NaN gain."""
    g = Guidance(Config())
    g.set_route([waypoint])
    out = g.step(_m())
    assert out.action is Action.RELEASED and 'max_route_length' in out.message
    assert _safe(out)


# -- the step budget -----------------------------------------------------------------------------

def test_a_normal_step_does_not_overrun() -> None:
    """With the default budget the step guides and says it did not overrun."""
    g = Guidance(Config())
    g.plan_route(START, GOAL)
    out = g.step(_m())
    assert out.action is Action.GUIDE and out.overrun is False


def test_a_tiny_budget_cuts_the_step_short_safely() -> None:
    """With a budget of 1e-9 s the step is cut short: overrun, braking, a message with the time."""
    g = Guidance(Config(guidance=GuidanceParams(step_budget=1e-9)))
    g.plan_route(START, GOAL)
    out = g.step(_m())
    assert out.overrun is True and out.action is Action.RELEASED
    assert re.search(r'cut short after [0-9.]+ ms \(budget 1e-06 ms', out.message)
    assert _safe(out)
    assert g.step(_m(t=0.25)).overrun  # and the next step again, the guidance is not left broken


class _Clock:
    """A fake perf_counter: 0 s for the first ``calls`` reads, then an hour later."""

    def __init__(self, calls: int) -> None:
        self.calls = calls
        self.reads = 0

    def __call__(self) -> float:
        self.reads += 1
        return 0.0 if self.reads <= self.calls else 3600.0


def _overrun_at(calls: int, make: Callable[[], tuple[Guidance, Measurement]]) -> GuidanceOutput:
    g, m = make()
    g.clock = _Clock(calls)
    return g.step(m)


def _fast_multi_waypoint() -> tuple[Guidance, Measurement]:
    """Too fast (the deceleration loop runs) with waypoints 5 cm apart (several per period)."""
    g = Guidance(Config())
    g.set_route([Pose2D(0.0, 0.05 * k, math.pi / 2) for k in range(1, 40)])
    return g, _m(v=0.6)


def test_every_search_loop_checks_the_budget() -> None:
    """The budget is checked in the t_f search, in the gain loop and between waypoints."""
    wheres = set()
    for calls in range(1, 40):
        out = _overrun_at(calls, _fast_multi_waypoint)
        if out.overrun:
            assert _safe(out)
            wheres.add(re.search(r'in the (.+?)\)', out.message).group(1))  # type: ignore[union-attr]
        else:
            assert out.action is Action.GUIDE
            break
    assert {'t_f search', 'gain selection', 'next waypoint'} <= wheres


def test_an_overrun_returns_before_the_remaining_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the largest search sizes, a step past its budget evaluates at most one batch of gains."""
    calls = []
    real = gains_module.evaluate_candidates

    def counted(*args: object, **kw: object) -> object:
        calls.append(len(args[1]))  # type: ignore[arg-type]
        return real(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(gains_module, 'evaluate_candidates', counted)
    big = GuidanceParams(max_iterations=10000, rho_d=0.9995, rho_i=1.001, period_samples=1000, cost_samples=200,
                         tf_candidates=200, step_budget=0.05)
    g = Guidance(Config(guidance=big))
    g.set_route([Pose2D(0.0, 3.0, math.pi / 2)])
    g.clock = _Clock(3)  # start, t_f search: within the budget; then past it
    out = g.step(_m(v=0.9))
    assert out.overrun and _safe(out)
    assert len(calls) <= 2 and sum(calls) <= 1 + 8


def _pieces(out: GuidanceOutput) -> list[tuple[float, float, tuple[float, ...], tuple[float, ...]]]:
    return [(p.start, p.end, p.K_r, p.K_l) for p in out.schedule.pieces]


def test_a_step_within_its_budget_is_unchanged() -> None:
    """The budget check changes no number: a clock that never advances gives the same schedule."""
    outs = []
    for clock in (None, _Clock(10**9)):
        g = Guidance(Config())
        if clock is not None:
            g.clock = clock
        g.plan_route(START, GOAL)
        outs.append(g.step(_m(v=0.4)))
    assert outs[0].action is Action.GUIDE and not outs[0].overrun
    assert _pieces(outs[0]) == _pieces(outs[1])
