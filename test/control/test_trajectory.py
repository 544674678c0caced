"""Tests of the trajectories, eqs. (21)-(28)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from walkassist_ros.control.errors import PlanningError
from walkassist_ros.control.flatness import boundary_conditions, flat_state
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.terrain import CubicSlope, SigmoidSlope
from walkassist_ros.control.trajectory import (
    QuinticTrajectory,
    ScaledTrajectory,
    SpeedCost,
    TimeTransform,
    _tf_polynomials_reference,
    plan_constant_speed,
    quintic_coefficients,
    speed_cost,
)

SLOPE = SigmoidSlope()


def test_quintic_meets_its_boundary_conditions() -> None:
    """Eq. (22)'s coefficients give y, y', y'' at t = 0 and t = t_f."""
    a = quintic_coefficients(1.0, 0.2, -0.1, 3.0, 0.4, 0.05, 7.5)
    traj = QuinticTrajectory(a, a, 7.5)
    start, end = traj.eval(np.array(0.0)), traj.eval(np.array(7.5))
    assert (float(start.y1), float(start.y1d), float(start.y1dd)) == pytest.approx((1.0, 0.2, -0.1))
    assert (float(end.y1), float(end.y1d), float(end.y1dd)) == pytest.approx((3.0, 0.4, 0.05))


def test_eq21_form() -> None:
    """The expanded coefficients equal eq. (21)'s c_j0 + ... + c_j5 t^3 (t - t_f)^2 form."""
    y0, yd0, ydd0, yf, ydf, yddf, tf = 0.5, 0.3, 0.02, 2.0, 0.25, -0.01, 6.0
    c0, c1, c2 = y0, yd0, 0.5 * ydd0
    c3 = (yf - c0 - tf * c1 - tf**2 * c2) / tf**3
    c4 = (ydf - c1 - 2 * tf * c2 - 3 * tf**2 * c3) / tf**3
    c5 = (0.5 * yddf - c2 - 3 * tf * c3 - 3 * tf**2 * c4) / tf**3
    t = np.linspace(0, tf, 9)
    paper = c0 + c1 * t + c2 * t**2 + c3 * t**3 + c4 * t**3 * (t - tf) + c5 * t**3 * (t - tf) ** 2
    a = quintic_coefficients(y0, yd0, ydd0, yf, ydf, yddf, tf)
    np.testing.assert_allclose(QuinticTrajectory(a, a, tf).eval(t).y1, paper, atol=1e-12)


def _fd_check(traj: QuinticTrajectory | ScaledTrajectory, t: np.ndarray) -> None:
    h = 1e-4
    o, lo, hi = traj.eval(t), traj.eval(t - h), traj.eval(t + h)
    for f, d in (('y1', 'y1d'), ('y1d', 'y1dd'), ('y1dd', 'y1ddd'), ('y2', 'y2d'), ('y2d', 'y2dd'), ('y2dd', 'y2ddd')):
        np.testing.assert_allclose(getattr(o, d), (getattr(hi, f) - getattr(lo, f)) / (2 * h), rtol=1e-6, atol=1e-8)


def test_quintic_derivatives_match_finite_differences() -> None:
    """The analytic derivatives of eq. (21) match central differences."""
    a = quintic_coefficients(np.array([0.0, 0.0]), np.array([0.0, 0.3]), np.array([0.0, 0.0]),
                             np.array([1.0, 2.0]), np.array([0.3, 0.0]), np.array([0.0, 0.0]), 8.0)
    _fd_check(QuinticTrajectory(a[0], a[1], 8.0), np.linspace(0.1, 7.9, 15))


@pytest.mark.parametrize('a', [0.7, 1.0, 1.6])
def test_time_transform_derivatives(a: float) -> None:
    """Eqs. (26)-(27): u' u'' u''' match central differences of u; u(0) = 0, u'(0) = 1."""
    tt = TimeTransform(a, 1.0)
    t = np.linspace(0.1, 5.0, 12)
    h = 1e-5
    u, ud, udd, uddd = tt.eval(t)
    lo, hi = tt.eval(t - h), tt.eval(t + h)
    np.testing.assert_allclose(ud, (hi[0] - lo[0]) / (2 * h), rtol=1e-7)
    np.testing.assert_allclose(udd, (hi[1] - lo[1]) / (2 * h), rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(uddd, (hi[2] - lo[2]) / (2 * h), rtol=1e-6, atol=1e-10)
    u0, ud0, _, _ = tt.eval(np.array(0.0))
    assert float(u0) == 0.0 and float(ud0) == pytest.approx(1.0)
    assert tt.inverse(float(u[-1])) == pytest.approx(float(t[-1]), abs=1e-10)


@pytest.mark.parametrize('a', [0.8, 1.3])
def test_scaled_trajectory_derivatives(a: float) -> None:
    """Eq. (28), corrected: the chain rule matches central differences of y^c(u(t))."""
    a1 = quintic_coefficients(np.array([0.0, 0.0]), np.array([0.1, 0.3]), np.array([0.0, 0.0]),
                              np.array([1.0, 2.0]), np.array([0.3, 0.1]), np.array([0.0, 0.0]), 8.0)
    base = QuinticTrajectory(a1[0], a1[1], 8.0)
    scaled = ScaledTrajectory(base, TimeTransform(a, 1.0))
    _fd_check(scaled, np.linspace(0.1, 5.0, 12))
    assert float(scaled.eval(np.array(scaled.tf)).y1) == pytest.approx(1.0, abs=1e-9)


def test_speed_cost_is_eq24() -> None:
    """J(t_f) equals 1/t_f times a fine trapezoid integral of (v - v0)^2."""
    bc0 = boundary_conditions(0.0, 0.0, math.pi / 2, 0.25, 0.0, 0.0, SLOPE)
    bc1 = boundary_conditions(2.0, 3.0, 0.6, 0.25, 0.0, 0.0, SLOPE)
    bc = np.array([bc0.y1, bc0.y2, bc1.y1, bc1.y2])
    for tf in (10.0, 15.0, 22.0):
        a = quintic_coefficients(bc[:2, 0], bc[:2, 1], bc[:2, 2], bc[2:, 0], bc[2:, 1], bc[2:, 2], tf)
        t = np.linspace(0.0, tf, 20001)
        o = QuinticTrajectory(a[0], a[1], tf).eval(t)
        v = flat_state(o.y1d, o.y1dd, o.y1ddd, o.y2, o.y2d, o.y2dd, o.y2ddd, SLOPE).v
        f = (v - 0.25) ** 2
        expect = np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)) / tf
        got = speed_cost(bc, np.array([tf]), 0.25, SLOPE, 24)[0]
        assert got == pytest.approx(expect, rel=1e-5, abs=1e-12)


def test_planned_tf_minimises_eq24() -> None:
    """The chosen t_f is a minimum of J: 1 % either side costs more."""
    goal = Pose2D(2.0, 3.0, 0.6)
    traj = plan_constant_speed(0.0, 0.0, math.pi / 2, 0.25, 0.0, goal, SLOPE)
    bc0 = boundary_conditions(0.0, 0.0, math.pi / 2, 0.25, 0.0, 0.0, SLOPE)
    bc1 = boundary_conditions(2.0, 3.0, 0.6, 0.25, 0.0, 0.0, SLOPE)
    bc = np.array([bc0.y1, bc0.y2, bc1.y1, bc1.y2])
    j = speed_cost(bc, np.array([traj.tf * 0.99, traj.tf, traj.tf * 1.01]), 0.25, SLOPE, 16)
    assert j[1] <= j[0] and j[1] <= j[2]
    end = traj.eval(np.array(traj.tf))
    assert (float(end.y1), float(end.y2)) == pytest.approx((2.0, 3.0), abs=1e-9)


def test_plan_on_fitted_cubic() -> None:
    """Planning works on the eq. (30)-(31) slope fit too."""
    cubic = CubicSlope.fit(0.0, 0.0, 0.01, 4.0, 0.25, 0.1)
    traj = plan_constant_speed(0.0, 0.0, math.pi / 2, 0.3, 0.0, Pose2D(1.0, 4.0, math.pi / 2), cubic)
    assert 10.0 < traj.tf < 30.0


def test_degenerate_plans_raise() -> None:
    """Zero speed and a waypoint at the current position are PlanningErrors."""
    with pytest.raises(PlanningError, match='positive speed'):
        plan_constant_speed(0.0, 0.0, 0.0, 0.0, 0.0, Pose2D(1.0, 0.0, 0.0), SLOPE)
    with pytest.raises(PlanningError, match='coincides'):
        plan_constant_speed(1.0, 1.0, 0.0, 0.3, 0.0, Pose2D(1.0, 1.0, 0.0), SLOPE)


def test_the_cost_map_gives_the_polynomials_of_eq22() -> None:
    """The t_f-polynomials of SpeedCost's one product are eq. (22)'s, from 4 x 3 or 12 boundary conditions."""
    bc0 = boundary_conditions(0.3, -0.2, 1.2, 0.25, 0.1, 0.0, SLOPE)
    bc1 = boundary_conditions(2.0, 3.0, 0.6, 0.25, 0.0, 0.0, SLOPE)
    bc = np.array([bc0.y1, bc0.y2, bc1.y1, bc1.y2])
    want = _tf_polynomials_reference(bc)
    flat = np.array((*bc0.y1, *bc1.y1, *bc0.y2, *bc1.y2))
    for given in (bc, flat):
        cost = SpeedCost(given, 0.25, SLOPE, 16)
        assert cost.polynomials.shape == (2, 3, 6)
        assert np.allclose(cost.polynomials, want, rtol=1e-12, atol=1e-12)
    tf = np.array([8.0, 12.0])
    assert SpeedCost(flat, 0.25, SLOPE, 16)(tf).tobytes() == SpeedCost(bc, 0.25, SLOPE, 16)(tf).tobytes()
