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
    hi = b.high if high is None else min(high, b.high)
    return st.floats(b.low, hi, exclude_min=b.low_open, exclude_max=b.high_open and hi == b.high)


def _any(realistic: float) -> st.SearchStrategy[float]:
    """Mostly plausible values, sometimes any finite float."""
    return st.one_of(st.floats(-realistic, realistic), st.floats(allow_nan=False, allow_infinity=False))


@st.composite
def configs(draw: st.DrawFn) -> Config:
    robot = {f.name: draw(_in(BOUNDS[f'robot.{f.name}'])) for f in dataclasses.fields(RobotParams)}
    g: dict[str, Any] = {}
    for f in dataclasses.fields(GuidanceParams):
        name = f'guidance.{f.name}'
        default = getattr(GuidanceParams(), f.name)
        if isinstance(default, int):
            g[f.name] = draw(st.integers(int(BOUNDS[name].low), int(BOUNDS[name].high)))
    n = g['max_iterations']
    g['rho_i'] = draw(_in(BOUNDS['guidance.rho_i'], MAX_SPEED_SCALING ** (1.0 / n)))
    g['rho_d'] = draw(st.floats(max(BOUNDS['guidance.rho_d'].low, MAX_SPEED_SCALING ** (-1.0 / n)),
                                BOUNDS['guidance.rho_d'].high, exclude_max=True))
    for key in ('period', 'v_bar', 'omega_bar', 'force_tol', 'v_tol', 'beta', 'gamma', 'turn_radius',
                'max_arc_angle', 'waypoint_tolerance', 'standstill_speed', 'release_gain', 'hold_gain',
                'torque_limit', 'max_route_length'):
        g[key] = draw(_in(BOUNDS[f'guidance.{key}']))
    g['p_max'] = draw(_in(BOUNDS['guidance.p_max']))
    g['p_min'] = draw(_in(BOUNDS['guidance.p_min'], g['p_max']))
    g['step_budget'] = draw(_in(BOUNDS['guidance.step_budget'], min(g['period'], _BUDGET)))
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


poses = st.builds(Pose2D, st.floats(-60, 60), st.floats(-60, 60), st.floats(-7, 7))
measurements = st.builds(
    Measurement, st.floats(0.0, 1e6), _any(60.0), _any(60.0), _any(7.0), _any(2.0), _any(2.0), _any(300.0),
    _any(1.2), st.one_of(st.none(), _any(10.0)))
wheel_speeds = st.floats(-100.0, 100.0)


@settings(max_examples=300, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(configs(), poses, poses, st.lists(measurements, min_size=1, max_size=3), wheel_speeds, wheel_speeds)
def test_in_bounds_configs_give_finite_gains_and_torques(cfg: Config, start: Pose2D, goal: Pose2D,
                                                         ms: list[Measurement], w_r: float, w_l: float) -> None:
    """Any in-bounds Config, route and finite measurements: finite gains, plan and torque_law output."""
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
