"""Tests of the brake-gain selection algorithm (Section V)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from walkassist_ros.control import gains as gains_module
from walkassist_ros.control.flatness import brake_gains, flat_state, passive_index
from walkassist_ros.control.gains import evaluate_candidates, select_trajectory
from walkassist_ros.control.params import GuidanceParams, Mode, RobotParams
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.terrain import CubicSlope, FlatGround
from walkassist_ros.control.trajectory import TimeTransform, _chain, plan_constant_speed

ROBOT = RobotParams()
FLAT = FlatGround()
TIMES = np.linspace(0.0, 0.25, 26)


def _plan(v: float):
    return plan_constant_speed(0.0, 0.0, math.pi / 2, v, 0.0, Pose2D(1.0, 3.0, math.pi / 2), FLAT)


def _paper_loop(base, force: float, params: GuidanceParams, slow: bool) -> int:
    """The paper's while-loop, one n at a time."""
    n = 0
    while True:
        n += 1
        a = np.array([(params.rho_d if slow else params.rho_i) ** n])
        ev = evaluate_candidates(base, a, TIMES, force, FLAT, ROBOT, Mode.ACTIVE, params.gamma, len(TIMES) - 1)
        p, v, w = ev.p[0], ev.v[0], ev.omega[0]
        if slow:
            going = p < params.p_min or v > params.v_bar or w > params.omega_bar
        else:
            going = p > params.p_max and v < params.beta * params.v_bar and w < params.beta * params.omega_bar
        if not going or n >= params.max_iterations:
            return n


def test_constant_when_in_range() -> None:
    """With p in [p_min, p_max] and moderate speed the constant-speed plan is kept."""
    base = _plan(0.25)
    params = GuidanceParams(p_min=0.0, p_max=10.0)
    sel = select_trajectory(base, 10.0, TIMES, FLAT, ROBOT, params, Mode.ACTIVE, len(TIMES) - 1)
    assert sel.planner == 'constant' and sel.a == 1.0 and sel.n == 0
    assert sel.K_r.shape == TIMES.shape


def test_too_fast_decelerates_like_the_paper_loop() -> None:
    """Above v_bar the plan slows down with a = rho_d^n, n as the paper's loop finds it."""
    base = _plan(0.33)
    params = GuidanceParams()
    sel = select_trajectory(base, 10.0, TIMES, FLAT, ROBOT, params, Mode.ACTIVE, len(TIMES) - 1)
    assert sel.planner == 'decelerate'
    assert sel.a == pytest.approx(params.rho_d ** sel.n)
    assert sel.n == _paper_loop(base, 10.0, params, slow=True)
    assert sel.v <= params.v_bar and not sel.saturated


def test_idle_brakes_accelerate_like_the_paper_loop() -> None:
    """Large p at low speed speeds the plan up with a = rho_i^n (n beyond the first batch)."""
    base = _plan(0.1)
    params = GuidanceParams()
    sel = select_trajectory(base, 10.0, TIMES, FLAT, ROBOT, params, Mode.ACTIVE, len(TIMES) - 1)
    assert sel.planner == 'accelerate'
    assert sel.n > 8
    assert sel.n == _paper_loop(base, 10.0, params, slow=False)
    assert sel.p <= params.p_max or sel.v >= params.beta * params.v_bar


def test_unreachable_speed_saturates() -> None:
    """0.4 m/s cannot drop to v_bar within one period (u' >= e^(-dt/gamma)): the loop hits its bound."""
    sel = select_trajectory(_plan(0.4), 10.0, TIMES, FLAT, ROBOT, GuidanceParams(), Mode.ACTIVE, len(TIMES) - 1)
    assert sel.saturated and sel.planner == 'decelerate'
    assert sel.v > 0.3


def test_loop_is_bounded() -> None:
    """The loop stops at max_iterations and says so."""
    base = _plan(0.1)
    params = dataclasses.replace(GuidanceParams(), max_iterations=3)
    sel = select_trajectory(base, 10.0, TIMES, FLAT, ROBOT, params, Mode.ACTIVE, len(TIMES) - 1)
    assert sel.saturated and sel.n == 3


def test_gains_are_non_negative_and_finite() -> None:
    """Selected gains are finite and K >= 0 (brakes cannot push)."""
    for v in (0.05, 0.2, 0.35):
        sel = select_trajectory(_plan(v), 10.0, TIMES, FLAT, ROBOT, GuidanceParams(), Mode.ACTIVE)
        assert np.isfinite(sel.K_r).all() and np.isfinite(sel.K_l).all()
        assert (sel.K_r >= 0).all() and (sel.K_l >= 0).all()


def _reference(base, a, times, force, terrain, mode, gamma, v_from):  # noqa: ANN001, ANN202
    """evaluate_candidates as the formulas read: the plans' outputs, flat_state, brake_gains, passive_index."""
    if a is gains_module._ONE:
        out = base.eval(times[None, :])
    else:
        u, ud, udd, uddd = TimeTransform(a[:, None], gamma).eval(times[None, :])
        out = _chain(base, np.minimum(u, base.tf), ud, udd, uddd)
    fs = flat_state(out.y1d, out.y1dd, out.y1ddd, out.y2, out.y2d, out.y2dd, out.y2ddd, terrain)
    g = brake_gains(fs, force, ROBOT, mode)
    p = passive_index(g, force, ROBOT)
    return (p.min(axis=-1), fs.v[..., v_from:].max(axis=-1), np.abs(fs.omega[..., v_from:]).max(axis=-1), g.K_r,
            g.K_l)


@pytest.mark.parametrize('mode', [Mode.ACTIVE, Mode.PASSIVE])
def test_evaluate_candidates_is_the_reference_evaluation(mode: Mode) -> None:
    """The constant plan and a batch of time-transformed ones give the reference's numbers bit for bit."""
    slope = CubicSlope.fit(0.0, 0.0, 0.02, 3.0, 0.15, 0.3)
    base = plan_constant_speed(0.0, 0.0, math.pi / 2, 0.31, 0.05, Pose2D(1.0, 3.0, math.pi / 2), slope)
    for times in (TIMES, np.linspace(0.0, 0.1, 26), np.linspace(0.0, base.tf, 40)):
        for a in (gains_module._ONE, 0.98 ** np.arange(1.0, 9.0), 1.02 ** np.arange(9.0, 41.0)):
            for _ in range(2):  # the second time from the times' cache
                ev = evaluate_candidates(base, a, times, 10.0, slope, ROBOT, mode, 1.0, len(times) - 3)
                want = _reference(base, a, times, 10.0, slope, mode, 1.0, len(times) - 3)
                for got, ref in zip((ev.p, ev.v, ev.omega, ev.K_r, ev.K_l), want):
                    assert got.shape == ref.shape and got.tobytes() == ref.tobytes()
