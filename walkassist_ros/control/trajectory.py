"""Constant-speed and acceleration/deceleration trajectories, eqs. (21)-(28).

A trajectory object gives the flat outputs (y1, y2) = (x, y) [m] and their
first three time derivatives at any time t [s] from the start of the plan,
through ``eval(t)``, in the manner of python-control's flatsys.

- :class:`QuinticTrajectory`: eq. (21) with the coefficients of eq. (22),
  between boundary conditions of eq. (23), the final time t_f chosen by
  eq. (24) (:func:`plan_constant_speed`).
- :class:`TimeTransform` and :class:`ScaledTrajectory`: the time transform
  y^a(t) = y^c(u(t)) of eqs. (25)-(28), with u'(t) = (1 - a) e^(-t/gamma) + a.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from walkassist_ros.control.errors import PlanningError
from walkassist_ros.control.flatness import boundary_conditions

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from walkassist_ros.control.path import Pose2D
    from walkassist_ros.control.terrain import Terrain

__all__ = [
    'FlatOutputs',
    'QuinticTrajectory',
    'ScaledTrajectory',
    'TimeTransform',
    'plan_constant_speed',
    'quintic_coefficients',
    'speed_cost',
]

#: Gauss-Legendre nodes and weights on [0, 1] for the integral of eq. (24), by count.
_GAUSS: dict[int, tuple[NDArray, NDArray]] = {}


def _gauss(n: int) -> tuple[NDArray, NDArray]:
    if n not in _GAUSS:
        x, w = np.polynomial.legendre.leggauss(n)
        _GAUSS[n] = (0.5 * (x + 1.0), 0.5 * w)
    return _GAUSS[n]


@dataclass(slots=True)
class FlatOutputs:
    """Flat outputs and derivatives: x [m] and its 1st-3rd time derivatives, y [m] likewise."""

    y1: NDArray
    y1d: NDArray
    y1dd: NDArray
    y1ddd: NDArray
    y2: NDArray
    y2d: NDArray
    y2dd: NDArray
    y2ddd: NDArray


def quintic_coefficients(
    y0: NDArray | float, yd0: NDArray | float, ydd0: NDArray | float,
    yf: NDArray | float, ydf: NDArray | float, yddf: NDArray | float, tf: NDArray | float,
) -> NDArray:
    """Power-basis coefficients a0..a5 (last axis) of eq. (21), computed by eq. (22).

    Eq. (21) y(t) = c0 + c1 t + c2 t^2 + c3 t^3 + c4 t^3 (t - t_f) + c5 t^3 (t - t_f)^2
    meets y, y', y'' at t = 0 and t = t_f [s]. Expanded, a3 = c3 - c4 t_f + c5 t_f^2,
    a4 = c4 - 2 c5 t_f, a5 = c5. Inputs broadcast (e.g. over candidate t_f).
    """
    tf = np.asarray(tf, dtype=float)
    c0 = np.asarray(y0, dtype=float) + 0.0 * tf
    c1 = yd0 + 0.0 * tf
    c2 = 0.5 * np.asarray(ydd0) + 0.0 * tf
    tf2 = tf * tf
    tf3 = tf2 * tf
    c3 = (yf - c0 - tf * c1 - tf2 * c2) / tf3
    c4 = (ydf - c1 - 2.0 * tf * c2 - 3.0 * tf2 * c3) / tf3
    c5 = (0.5 * np.asarray(yddf) - c2 - 3.0 * tf * c3 - 3.0 * tf2 * c4) / tf3
    return np.stack([c0, c1, c2, c3 - c4 * tf + c5 * tf2, c4 - 2.0 * c5 * tf, c5], axis=-1)


def _poly(a: NDArray, t: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Value and first three derivatives of the quintic with coefficients a (..., 6) at t."""
    a0, a1, a2, a3, a4, a5 = (a[..., k, None] if a.ndim > 1 else a[k] for k in range(6))
    y = a0 + t * (a1 + t * (a2 + t * (a3 + t * (a4 + t * a5))))
    yd = a1 + t * (2.0 * a2 + t * (3.0 * a3 + t * (4.0 * a4 + t * 5.0 * a5)))
    ydd = 2.0 * a2 + t * (6.0 * a3 + t * (12.0 * a4 + t * 20.0 * a5))
    yddd = 6.0 * a3 + t * (24.0 * a4 + t * 60.0 * a5)
    return y, yd, ydd, yddd


@dataclass(frozen=True, slots=True)
class QuinticTrajectory:
    """A constant-speed trajectory, eq. (21): coefficients ``a1``, ``a2`` (6,) for x and y, final time ``tf`` [s]."""

    a1: NDArray
    a2: NDArray
    tf: float

    def eval(self, t: NDArray | float) -> FlatOutputs:
        """Flat outputs and their first three derivatives at times t [s] from the plan's start."""
        t = np.asarray(t, dtype=float)
        return FlatOutputs(*_poly(self.a1, t), *_poly(self.a2, t))


@dataclass(frozen=True, slots=True)
class TimeTransform:
    """The time transform u(t) of eqs. (26)-(27), with speed scaling a [1] and time constant gamma [s].

    u'(t) = (1 - a) e^(-t/gamma) + a  (26);  u(t) = gamma (1 - a)(1 - e^(-t/gamma)) + a t  (27),
    u''(t) = -(1 - a)/gamma e^(-t/gamma), u'''(t) = (1 - a)/gamma^2 e^(-t/gamma).
    """

    a: NDArray | float
    gamma: float

    def eval(self, t: NDArray | float) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """u [s], u' [1], u'' [1/s], u''' [1/s^2] at times t [s]."""
        e = np.exp(-np.asarray(t, dtype=float) / self.gamma)
        one_a = 1.0 - np.asarray(self.a, dtype=float)
        u = self.gamma * one_a * (1.0 - e) + self.a * t
        return u, one_a * e + self.a, -one_a / self.gamma * e, one_a / (self.gamma * self.gamma) * e

    def inverse(self, u: float) -> float:
        """The time t [s] at which u(t) = u [s] (u is increasing for a > 0), by Newton's method."""
        a = float(np.asarray(self.a))
        t = u / a if a > 0 else u
        for _ in range(50):
            e = math.exp(-t / self.gamma)
            f = self.gamma * (1.0 - a) * (1.0 - e) + a * t - u
            t_new = t - f / ((1.0 - a) * e + a)
            if abs(t_new - t) < 1e-12:
                return max(t_new, 0.0)
            t = t_new
        return max(t, 0.0)


@dataclass(frozen=True, slots=True)
class ScaledTrajectory:
    """An acceleration/deceleration trajectory y^a(t) = y^c(u(t)), eqs. (25) and (28).

    By the chain rule (eq. (28), corrected in shared/paper-notes.md):
    y^a' = y^c'(u) u', y^a'' = y^c''(u) u'^2 + y^c'(u) u'',
    y^a''' = y^c'''(u) u'^3 + 3 y^c''(u) u' u'' + y^c'(u) u'''.
    """

    base: QuinticTrajectory
    transform: TimeTransform

    @property
    def tf(self) -> float:
        """Time [s] at which the scaled trajectory reaches the end of the base one."""
        return self.transform.inverse(self.base.tf)

    def eval(self, t: NDArray | float) -> FlatOutputs:
        """Flat outputs and their first three derivatives at times t [s] from the plan's start."""
        u, ud, udd, uddd = self.transform.eval(t)
        return _chain(self.base, u, ud, udd, uddd)


def _chain(base: QuinticTrajectory, u: NDArray, ud: NDArray, udd: NDArray, uddd: NDArray) -> FlatOutputs:
    y1, y1d, y1dd, y1ddd = _poly(base.a1, u)
    y2, y2d, y2dd, y2ddd = _poly(base.a2, u)
    ud2 = ud * ud
    return FlatOutputs(
        y1, y1d * ud, y1dd * ud2 + y1d * udd, y1ddd * ud2 * ud + 3.0 * y1dd * ud * udd + y1d * uddd,
        y2, y2d * ud, y2dd * ud2 + y2d * udd, y2ddd * ud2 * ud + 3.0 * y2dd * ud * udd + y2d * uddd,
    )


def speed_cost(a1: NDArray, a2: NDArray, tf: NDArray, v0: float, terrain: Terrain, samples: int) -> NDArray:
    """J(t_f) = 1/t_f * integral_0^t_f (v(t) - v(0))^2 dt of eq. (24), in m^2/s^2, for each candidate.

    a1, a2: (N, 6) coefficients of x and y for N candidate final times ``tf`` [s];
    v0 [m/s]. The integral uses Gauss-Legendre quadrature with ``samples`` nodes.
    """
    x, w = _gauss(samples)
    t = tf[:, None] * x[None, :]
    _, y1d, _, _ = _poly(a1, t)
    y2, y2d, _, _ = _poly(a2, t)
    _, z1, _, _ = terrain.eval(y2)
    v = np.sqrt(y1d * y1d + (1.0 + z1 * z1) * y2d * y2d)
    dv = v - v0
    return (dv * dv) @ w


def plan_constant_speed(
    x: float, y: float, theta: float, v: float, omega: float, goal: Pose2D, terrain: Terrain, *,
    search: tuple[float, float] = (0.6, 3.0), candidates: int = 48, samples: int = 32,
) -> QuinticTrajectory:
    """The constant-speed trajectory from a state to a waypoint, eqs. (21)-(24).

    The start is the state x, y [m], theta [rad], v [m/s], omega [rad/s] with
    v_dot(0) = 0; the end is the waypoint with v(t_f) = v(0), omega(t_f) = 0,
    v_dot(t_f) = 0 (Section IV-B). Boundary conditions by eq. (23), the
    coefficients by eq. (22), t_f [s] by minimising J of eq. (24) over
    candidates between search[0] and search[1] times distance / speed: a
    geometric grid, then a uniform one around its best point, then a parabola
    through the best three.
    """
    if not v > 0.0:
        msg = f'a constant-speed trajectory needs a positive speed, got v = {v!r} m/s'
        raise PlanningError(msg)
    start = boundary_conditions(x, y, theta, v, omega, 0.0, terrain)
    end = boundary_conditions(goal.x, goal.y, goal.theta, v, 0.0, 0.0, terrain)
    distance = math.hypot(goal.x - x, goal.y - y)
    if distance < 1e-9:
        msg = 'the waypoint coincides with the current position'
        raise PlanningError(msg)
    t_nominal = distance / v
    grid = t_nominal * np.geomspace(search[0], search[1], candidates)
    best = _best(grid, start, end, v, terrain, samples)
    lo = grid[max(best - 1, 0)]
    hi = grid[min(best + 1, candidates - 1)]
    grid = np.linspace(lo, hi, candidates)
    cost = _costs(grid, start, end, v, terrain, samples)
    k = int(np.argmin(cost))
    tf = float(grid[k])
    if 0 < k < candidates - 1:
        c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
        denom = c0 - 2.0 * c1 + c2
        if denom > 0:
            tf += 0.5 * (c0 - c2) / denom * (grid[1] - grid[0])
    a = quintic_coefficients(
        np.array([start.y1[0], start.y2[0]]), np.array([start.y1[1], start.y2[1]]),
        np.array([start.y1[2], start.y2[2]]), np.array([end.y1[0], end.y2[0]]),
        np.array([end.y1[1], end.y2[1]]), np.array([end.y1[2], end.y2[2]]), tf,
    )
    return QuinticTrajectory(a1=a[0], a2=a[1], tf=tf)


def _coeffs(grid: NDArray, start: object, end: object) -> tuple[NDArray, NDArray]:
    s1, s2 = start.y1, start.y2  # type: ignore[attr-defined]
    e1, e2 = end.y1, end.y2  # type: ignore[attr-defined]
    a1 = quintic_coefficients(s1[0], s1[1], s1[2], e1[0], e1[1], e1[2], grid)
    a2 = quintic_coefficients(s2[0], s2[1], s2[2], e2[0], e2[1], e2[2], grid)
    return a1, a2


def _costs(grid: NDArray, start: object, end: object, v: float, terrain: Terrain, samples: int) -> NDArray:
    a1, a2 = _coeffs(grid, start, end)
    return speed_cost(a1, a2, grid, v, terrain, samples)


def _best(grid: NDArray, start: object, end: object, v: float, terrain: Terrain, samples: int) -> int:
    return int(np.argmin(_costs(grid, start, end, v, terrain, samples)))
