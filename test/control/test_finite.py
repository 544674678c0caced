"""Property: no Config within the bounds and no finite measurement gives a non-finite gain or torque."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from walkassist_ros.control.errors import PlanningError
from walkassist_ros.control.guidance import Action, Guidance, Measurement
from walkassist_ros.control.law import torque_law
from walkassist_ros.control.params import (
    BOUNDS,
    MAX_SPEED_SCALING,
    Bound,
    Config,
    GuidanceParams,
    IndexEvaluation,
    Mode,
    RobotParams,
    config_from_mapping,
)
from walkassist_ros.control.path import Pose2D

#: The longest budget drawn [s]: a step runs at most this long, which keeps the test short.
_BUDGET = 0.02


def _in(b: Bound, high: float | None = None) -> st.SearchStrategy[float]:
    """Values within ``b`` (and below ``high``); log-uniform over a positive range, which spans decades."""
    hi = b.high if high is None else min(high, b.high)
    exclude_max = b.high_open and hi == b.high
    plain = st.floats(b.low, hi, exclude_min=b.low_open, exclude_max=exclude_max)
    if b.low <= 0.0 or hi / b.low < 100.0:
        return plain
    logs = st.floats(math.log(b.low), math.log(hi)).map(math.exp).filter(
        lambda v: (v > b.low if b.low_open else v >= b.low) and (v < hi if exclude_max else v <= hi))
    return st.one_of(logs, plain)


_FINITE = st.floats(allow_nan=False, allow_infinity=False)


def _mostly(draw: st.DrawFn, plausible: st.SearchStrategy[float]) -> float:
    """A plausible value, or one time in eight any finite float."""
    return draw(_FINITE if draw(st.integers(0, 7)) == 0 else plausible)


@st.composite
def configs(draw: st.DrawFn) -> Config:
    robot = {f.name: draw(_in(BOUNDS[f'robot.{f.name}'])) for f in dataclasses.fields(RobotParams)}
    g: dict[str, Any] = {}
    for f in dataclasses.fields(GuidanceParams):
        name = f'guidance.{f.name}'
        default = getattr(GuidanceParams(), f.name)
        if isinstance(default, int):
            g[f.name] = draw(st.integers(int(BOUNDS[name].low), int(BOUNDS[name].high)))
    scale = math.log(MAX_SPEED_SCALING) / g['max_iterations']  # rho_i^n <= MAX and rho_d^n >= 1/MAX
    g['rho_i'] = draw(_in(BOUNDS['guidance.rho_i'], math.exp(scale) * (1.0 - 1e-12)))
    g['rho_d'] = draw(st.floats(max(BOUNDS['guidance.rho_d'].low, math.exp(-scale) * (1.0 + 1e-12)),
                                BOUNDS['guidance.rho_d'].high, exclude_max=True))
    for key in ('period', 'v_bar', 'omega_bar', 'beta', 'gamma', 'waypoint_tolerance', 'standstill_speed',
                'release_gain', 'hold_gain', 'torque_limit'):
        g[key] = draw(_in(BOUNDS[f'guidance.{key}']))
    for key in ('force_tol', 'v_tol', 'turn_radius', 'max_arc_angle', 'max_route_length'):
        # half the time the default: routes are then mostly plannable and the step mostly guides
        g[key] = draw(st.one_of(st.just(getattr(GuidanceParams(), key)), _in(BOUNDS[f'guidance.{key}'])))
    g['p_max'] = draw(_in(BOUNDS['guidance.p_max']))
    g['p_min'] = draw(_in(BOUNDS['guidance.p_min'], g['p_max']))
    budget = min(g['period'], _BUDGET)
    g['step_budget'] = draw(st.one_of(st.just(budget), _in(BOUNDS['guidance.step_budget'], budget)))
    lo, hi = sorted(draw(st.lists(_in(BOUNDS['guidance.tf_search']), min_size=2, max_size=2, unique=True)))
    g['tf_search'] = (lo, hi)
    g['index_evaluation'] = draw(st.sampled_from([e.value for e in IndexEvaluation]))
    g['waypoint_turn_rate'] = draw(st.sampled_from(['zero', 'path']))
    terrain: dict[str, Any] = draw(st.one_of(
        st.just({'kind': 'flat'}),
        st.fixed_dictionaries({'kind': st.just('sigmoid'), 'height': _in(BOUNDS['terrain.height']),
                               'steepness': _in(BOUNDS['terrain.steepness']),
                               'center': _in(BOUNDS['terrain.center'])})))
    mode = draw(st.sampled_from([m.value for m in Mode]))
    return config_from_mapping({'robot': robot, 'guidance': g, 'terrain': terrain, 'mode': mode})


poses = st.builds(Pose2D, st.floats(-20, 20), st.floats(-20, 20), st.floats(-7, 7))


@st.composite
def goals(draw: st.DrawFn, start: Pose2D) -> Pose2D:
    """A goal 0-30 m from the start (or, rarely, the start itself)."""
    if draw(st.integers(0, 15)) == 0:
        return start
    d, phi = draw(st.floats(0.0, 30.0)), draw(st.floats(-math.pi, math.pi))
    return Pose2D(start.x + d * math.cos(phi), start.y + d * math.sin(phi), draw(st.floats(-7, 7)))


@st.composite
def walks(draw: st.DrawFn, start: Pose2D, cfg: Config) -> list[Measurement]:
    """One to three measurements a period apart, near the start, with plausible or any finite fields."""
    t = draw(st.floats(0.0, 1e4))
    period, f_tol = cfg.guidance.period, cfg.guidance.force_tol
    out = []
    for k in range(draw(st.integers(1, 3))):
        out.append(Measurement(
            t + k * period if draw(st.integers(0, 7)) else draw(_FINITE),
            _mostly(draw, st.floats(start.x - 5.0, start.x + 5.0)),
            _mostly(draw, st.floats(start.y - 5.0, start.y + 5.0)),
            _mostly(draw, st.floats(start.theta - 1.0, start.theta + 1.0)),
            _mostly(draw, st.floats(0.0, 2.0)), _mostly(draw, st.floats(-1.0, 1.0)),
            _mostly(draw, st.floats(f_tol, f_tol + 100.0)), _mostly(draw, st.floats(-0.5, 0.5)),
            draw(st.one_of(st.none(), st.none(), st.none(), _FINITE))))
    return out


wheel_speeds = st.floats(-100.0, 100.0)


@settings(max_examples=300, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(configs(), poses, st.data(), wheel_speeds, wheel_speeds)
def test_in_bounds_configs_give_finite_gains_and_torques(cfg: Config, start: Pose2D, data: st.DataObject,
                                                         w_r: float, w_l: float) -> None:
    """Any in-bounds Config, route and finite measurements: finite gains, plan and torque_law output."""
    check_steps(cfg, start, data.draw(goals(start)), data.draw(walks(start, cfg)), w_r, w_l)


def check_steps(cfg: Config, start: Pose2D, goal: Pose2D, ms: list[Measurement], w_r: float, w_l: float) -> list:
    """Step the guidance through ``ms`` and assert every output finite; return the outputs."""
    outs = []
    g = Guidance(cfg)
    try:
        g.plan_route(start, goal)
    except PlanningError:
        pass  # refused (too long): the guidance has no route and idles, which is checked below too
    p = cfg.guidance
    for m in ms:
        out = g.step(m)
        ts = [m.t + f * p.period for f in (0.0, 0.25, 0.5, 0.75, 1.0, 1.5)]
        if out.schedule.pieces:
            ts += [out.schedule.pieces[0].start, out.schedule.end]
        for t in ts:
            k_r, k_l = out.schedule.gains(t)
            assert math.isfinite(k_r) and math.isfinite(k_l), (out.action, out.message)
            tau = torque_law(k_r, k_l, w_r, w_l, m.theta, m.slope, cfg.robot, cfg.mode,
                             torque_limit=p.torque_limit, hold=out.hold, hold_gain=p.hold_gain)
            assert math.isfinite(tau.tau_r) and math.isfinite(tau.tau_l)
            assert abs(tau.tau_r) <= p.torque_limit and abs(tau.tau_l) <= p.torque_limit
        if out.action is Action.GUIDE:
            assert all(math.isfinite(v) for v in (out.t_f, out.p, out.a))
            assert out.arrival_time is None or math.isfinite(out.arrival_time)
            assert all(np.isfinite(v).all() for v in out.predicted().values())
        outs.append(out)
    return outs
