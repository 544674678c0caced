"""Tests of the flatness map, eqs. (14)-(20) and (23), against finite differences and the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from walkassist_ros.control.flatness import (
    SINGULAR_WHEEL_SPEED,
    boundary_conditions,
    brake_gains,
    flat_state,
    index_terms,
    passive_index,
    wheel_speeds,
    wheel_to_body,
)
from walkassist_ros.control.law import torque_law
from walkassist_ros.control.params import Mode, RobotParams
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.terrain import SigmoidSlope
from walkassist_ros.control.trajectory import QuinticTrajectory, plan_constant_speed, quintic_coefficients
from walkassist_ros.sim.plant import Plant, PlantState

ROBOT = RobotParams()
SLOPE = SigmoidSlope()


def _trajectory() -> QuinticTrajectory:
    a = quintic_coefficients(np.array([0.0, 1.0]), np.array([0.05, 0.28]), np.array([0.0, 0.01]),
                             np.array([1.5, 4.5]), np.array([0.2, 0.2]), np.array([0.0, 0.0]), 12.0)
    return QuinticTrajectory(a[0], a[1], 12.0)


def _state(t: np.ndarray):
    out = _trajectory().eval(t)
    return flat_state(out.y1d, out.y1dd, out.y1ddd, out.y2, out.y2d, out.y2dd, out.y2ddd, SLOPE)


def test_derivatives_match_finite_differences() -> None:
    """omega, v_dot, omega_dot and alpha_dot are the time derivatives of theta, v, omega, alpha."""
    t = np.linspace(0.5, 11.5, 23)
    h = 1e-5
    fs, lo, hi = _state(t), _state(t - h), _state(t + h)
    np.testing.assert_allclose(fs.omega, (hi.theta - lo.theta) / (2 * h), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(fs.v_dot, (hi.v - lo.v) / (2 * h), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(fs.omega_dot, (hi.omega - lo.omega) / (2 * h), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(fs.alpha_dot, (hi.alpha - lo.alpha) / (2 * h), rtol=1e-6, atol=1e-9)


def test_speed_is_the_slope_arc_length_rate() -> None:
    """``v = sqrt(x'^2 + s'^2) with s the arc length up the slope (eq. 18-19), against the 3-D path."""
    t = np.linspace(0.0, 12.0, 2001)
    out = _trajectory().eval(t)
    z = SLOPE.height(out.y2)
    dist = np.sum(np.sqrt(np.diff(out.y1) ** 2 + np.diff(out.y2) ** 2 + np.diff(z) ** 2))
    v = _state(t).v
    integral = np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t))
    assert integral == pytest.approx(dist, rel=1e-6)


def test_boundary_conditions_invert_the_map() -> None:
    """Eq. (23) followed by eq. (19) gives back theta, v, omega and v_dot."""
    x, y, th, v, w, vd = 1.0, 2.6, 0.7, 0.27, 0.11, 0.05
    bc = boundary_conditions(x, y, th, v, w, vd, SLOPE)
    # a cubic in t through these values has the same first three flat-output derivatives at 0 except the third
    fs = flat_state(np.array([bc.y1[1]]), np.array([bc.y1[2]]), np.zeros(1), np.array([bc.y2[0]]),
                    np.array([bc.y2[1]]), np.array([bc.y2[2]]), np.zeros(1), SLOPE)
    assert fs.theta[0] == pytest.approx(th, abs=1e-12)
    assert fs.v[0] == pytest.approx(v, abs=1e-12)
    assert fs.omega[0] == pytest.approx(w, abs=1e-12)
    assert fs.v_dot[0] == pytest.approx(vd, abs=1e-12)


@pytest.mark.parametrize('mode', [Mode.ACTIVE, Mode.PASSIVE])
def test_gains_reproduce_the_accelerations(mode: Mode) -> None:
    """A K + B of eqs. (15)-(16) with K from eq. (20) gives back v_dot and omega_dot."""
    t = np.linspace(0.2, 11.8, 30)
    fs = _state(t)
    force = 40.0
    g = brake_gains(fs, force, ROBOT, mode, clip=False)
    plant = Plant(ROBOT, SLOPE, lambda _t: force)
    for k in range(len(t)):
        out = _trajectory().eval(t[k])
        s = PlantState(float(out.y1), float(out.y2), 0.0, float(fs.theta[k]), float(fs.v[k]), float(fs.omega[k]))
        cmd = torque_law(float(g.raw_r[k]), float(g.raw_l[k]), float(g.w_r[k]), float(g.w_l[k]), float(fs.theta[k]),
                         float(fs.alpha[k]), ROBOT, mode)
        v_dot, w_dot = plant.accelerations(0.0, s, cmd.tau_r, cmd.tau_l)
        assert v_dot == pytest.approx(float(fs.v_dot[k]), abs=1e-9)
        assert w_dot == pytest.approx(float(fs.omega_dot[k]), abs=1e-9)


def test_singular_wheel_speed_gives_zero_gain() -> None:
    """A wheel at rest (pivot) makes A singular: that wheel's K is 0, not inf or NaN."""
    out = _trajectory().eval(np.array([1.0]))
    fs = _state(np.array([1.0]))
    fs.omega = fs.v / ROBOT.half_track  # left wheel speed (v - b omega)/r = 0
    g = brake_gains(fs, 10.0, ROBOT, Mode.ACTIVE)
    assert bool(g.singular[0])
    assert g.K_l[0] == 0.0
    assert np.isfinite(g.K_r).all()
    assert abs(g.w_l[0]) < SINGULAR_WHEEL_SPEED
    assert out.y1.shape == (1,)


def test_clip_and_passive_index() -> None:
    """Clipped gains are non-negative and eq. (29) is the smaller wheel's brake force over F."""
    fs = _state(np.linspace(0.5, 11.5, 12))
    g = brake_gains(fs, 2.0, ROBOT, Mode.PASSIVE)
    assert (g.K_r >= 0).all() and (g.K_l >= 0).all()
    p = passive_index(g, 2.0, ROBOT)
    expect = np.minimum(g.K_r * np.abs(g.w_r), g.K_l * np.abs(g.w_l)) / (2.0 * ROBOT.wheel_radius)
    np.testing.assert_allclose(p, expect)


def test_wheel_speeds_eq14() -> None:
    """Eq. (14): wheel speeds from v and omega."""
    w_r, w_l = wheel_speeds(0.3, 0.1, ROBOT)
    assert float(w_r) == pytest.approx((0.3 + 0.295 * 0.1) / 0.0605)
    assert float(w_l) == pytest.approx((0.3 - 0.295 * 0.1) / 0.0605)


@pytest.mark.parametrize(('v', 'omega'), [(0.3, 0.1), (-0.2, 0.4), (0.0, -0.3), (1.1, 0.0)])
def test_wheel_to_body_inverts_eq14(v: float, omega: float) -> None:
    """wheel_to_body(wheel_speeds(v, omega)) gives back v [m/s] and omega [rad/s]."""
    w_r, w_l = wheel_speeds(v, omega, ROBOT)
    assert wheel_to_body(float(w_r), float(w_l), ROBOT) == pytest.approx((v, omega), abs=1e-12)


@pytest.mark.parametrize('mode', [Mode.ACTIVE, Mode.PASSIVE])
def test_plan_gains_and_plant_land_on_the_planned_pose(mode: Mode) -> None:
    """Planning (21)-(24), K(t) by (20) and the plant (12) with law (13) end at the planned pose."""
    start = (0.0, 0.0, math.pi / 2, 0.3, 0.0)
    goal = Pose2D(1.0, 2.5, 1.2)
    traj = plan_constant_speed(*start, goal, SLOPE)
    force = 60.0 if mode is Mode.PASSIVE else 10.0

    def gains(t: float) -> tuple[float, float]:
        o = traj.eval(np.array([t]))
        fs = flat_state(o.y1d, o.y1dd, o.y1ddd, o.y2, o.y2d, o.y2dd, o.y2ddd, SLOPE)
        g = brake_gains(fs, force, ROBOT, mode, clip=False)
        return float(g.raw_r[0]), float(g.raw_l[0])

    r, b = ROBOT.wheel_radius, ROBOT.half_track

    def torques(t: float, s: PlantState) -> tuple[float, float]:
        k_r, k_l = gains(t)
        alpha = math.atan(SLOPE.eval_scalar(s.y)[1])
        cmd = torque_law(k_r, k_l, (s.v + b * s.omega) / r, (s.v - b * s.omega) / r, s.theta, alpha, ROBOT, mode)
        return cmd.tau_r, cmd.tau_l

    plant = Plant(ROBOT, SLOPE, lambda _t: force, PlantState(0.0, 0.0, 0.0, math.pi / 2, 0.3, 0.0), step=0.01)
    plant.advance(traj.tf, torques)
    s = plant.state
    assert s.x == pytest.approx(goal.x, abs=1e-7)
    assert s.y == pytest.approx(goal.y, abs=1e-7)
    assert s.theta == pytest.approx(goal.theta, abs=1e-7)
    assert s.v == pytest.approx(0.3, abs=1e-7)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit for bit: the same shape and the same bytes (NaNs, signed zeros and all)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize('mode', [Mode.ACTIVE, Mode.PASSIVE])
def test_index_terms_are_the_reference_numbers_bit_for_bit(mode: Mode) -> None:
    """index_terms gives K, p, v and |omega| of flat_state -> brake_gains -> passive_index, bit for bit."""
    t = np.linspace(0.0, 12.0, 26)
    rows = [_trajectory().eval(t * s) for s in (1.0, 0.5, 0.9)]
    stack = {k: np.stack([getattr(r, k) for r in rows]) for k in ('y1d', 'y1dd', 'y1ddd', 'y2', 'y2d', 'y2dd', 'y2ddd')}
    stack['y1d'][1, 3] = 0.0  # a standstill sample (v = 0, the floored division) and a non-finite one
    stack['y2d'][1, 3] = 0.0
    stack['y2dd'][2, 5] = np.nan
    args = [stack[k] for k in ('y1d', 'y1dd', 'y1ddd', 'y2', 'y2d', 'y2dd', 'y2ddd')]
    for force in (10.0, 2.0):
        fs = flat_state(*args, SLOPE)
        g = brake_gains(fs, force, ROBOT, mode)
        p = passive_index(g, force, ROBOT)
        with np.errstate(all='ignore'):
            k, p_min, v_max, w_max = index_terms(*args, SLOPE, force, ROBOT, mode, 20)
        assert _same(k[0], g.K_r) and _same(k[1], g.K_l)
        assert _same(p_min, p.min(axis=-1))
        assert _same(v_max, fs.v[..., 20:].max(axis=-1)) and _same(w_max, np.abs(fs.omega[..., 20:]).max(axis=-1))
