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
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from walkassist_ros.control import kernels
from walkassist_ros.control.errors import PlanningError, StepOverrun
from walkassist_ros.control.flatness import boundary_conditions
from walkassist_ros.control.terrain import CubicSlope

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
    'prepare_speed_cost',
    'derivative_matrix',
    'quintic_coefficients',
    'SpeedCost',
    'StepBudget',
    'speed_cost',
]


class StepBudget:
    """A time budget of ``seconds`` [s] from now on ``clock`` [s] (default time.perf_counter).

    :meth:`check` raises :class:`~walkassist_ros.control.errors.StepOverrun` once the
    budget is spent; the search loops call it between their passes, so that a step that
    overruns is cut short there. It reads the clock and compares: no number of the
    computation depends on it.
    """

    __slots__ = ('clock', 'deadline', 'seconds', 'start')

    def __init__(self, seconds: float, clock: Callable[[], float] = time.perf_counter) -> None:
        """Start the budget now."""
        self.clock = clock
        self.seconds = seconds
        self.start = clock()
        self.deadline = self.start + seconds

    def check(self, where: str) -> None:
        """Raise StepOverrun(where, elapsed [s]) if the budget is spent."""
        now = self.clock()
        if now > self.deadline:
            raise StepOverrun(where, now - self.start)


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
    c0 = np.asarray(y0, dtype=float)
    c1 = np.asarray(yd0, dtype=float)
    c2 = 0.5 * np.asarray(ydd0, dtype=float)
    tf2 = tf * tf
    inv3 = 1.0 / (tf2 * tf)
    c3 = (yf - c0 - tf * c1 - tf2 * c2) * inv3
    c4 = (ydf - c1 - 2.0 * tf * c2 - 3.0 * tf2 * c3) * inv3
    c5 = (0.5 * np.asarray(yddf) - c2 - 3.0 * tf * c3 - 3.0 * tf2 * c4) * inv3
    c0, c1, c2 = np.broadcast_arrays(c0, c1, c2, c3)[:3]
    return np.stack([c0, c1, c2, c3 - c4 * tf + c5 * tf2, c4 - 2.0 * c5 * tf, c5], axis=-1)


def _powers_of(t: NDArray) -> NDArray:
    """t^0 .. t^5 along a new last axis."""
    out = np.empty((*t.shape, 6))
    out[..., 0] = 1.0
    out[..., 1:] = t[..., None]
    np.cumprod(out[..., 1:], axis=-1, out=out[..., 1:])
    return out


def _derivative_map() -> NDArray:
    """The (12, 48) linear map from [a1, a2] to the flattened derivative matrix."""
    m = np.zeros((12, 6, 8))
    d1 = np.arange(1.0, 6.0)
    d2 = d1[:-1] * d1[1:]
    d3 = d2[:-1] * np.arange(3.0, 6.0)
    for axis, col in ((0, 0), (1, 4)):
        for k in range(6):
            row = 6 * axis + k
            m[row, k, col] = 1.0
            if k >= 1:
                m[row, k - 1, col + 1] = d1[k - 1]
            if k >= 2:
                m[row, k - 2, col + 2] = d2[k - 2]
            if k >= 3:
                m[row, k - 3, col + 3] = d3[k - 3]
    return m.reshape(12, 48)


_DERIVATIVE_MAP = _derivative_map()


def derivative_matrix(a1: NDArray, a2: NDArray) -> NDArray:
    """(6, 8) matrix D: [t^0..t^5] @ D gives x, dx/dt, d2x/dt2, d3x/dt3, then y likewise, for coefficients a1, a2."""
    return (np.concatenate((a1, a2)) @ _DERIVATIVE_MAP).reshape(6, 8)


def _outputs(y: NDArray) -> FlatOutputs:
    return FlatOutputs(*(y[..., k] for k in range(8)))


@dataclass(frozen=True, slots=True)
class QuinticTrajectory:
    """A constant-speed trajectory, eq. (21): coefficients ``a1``, ``a2`` (6,) for x and y, final time ``tf`` [s]."""

    a1: NDArray
    a2: NDArray
    tf: float
    #: The derivative matrix of :func:`derivative_matrix`, computed once.
    D: NDArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Precompute the derivative matrix."""
        object.__setattr__(self, 'D', derivative_matrix(self.a1, self.a2))

    def eval(self, t: NDArray | float) -> FlatOutputs:
        """Flat outputs and their first three derivatives at times t [s] from the plan's start."""
        return _outputs(_powers_of(np.asarray(t, dtype=float)) @ self.D)


@dataclass(frozen=True, slots=True)
class TimeTransform:
    """The time transform u(t) of eqs. (26)-(27), with speed scaling a [1] and time constant gamma [s].

    u'(t) = (1 - a) e^(-t/gamma) + a  (26);  u(t) = gamma (1 - a)(1 - e^(-t/gamma)) + a t  (27),
    u''(t) = -(1 - a)/gamma e^(-t/gamma), u'''(t) = (1 - a)/gamma^2 e^(-t/gamma).
    """

    a: NDArray | float
    gamma: float

    def eval(self, t: NDArray | float) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """The time transform u [s] and u' [1], u'' [1/s], u''' [1/s^2] at times t [s]."""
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
    """Eq. (28): the derivatives of y^c(u(t)) from those of y^c at u."""
    y = _powers_of(u) @ base.D
    ud2 = ud * ud
    d1, d2, d3 = y[..., 1::4], y[..., 2::4], y[..., 3::4]
    first = d1 * ud[..., None]
    second = d2 * ud2[..., None] + d1 * udd[..., None]
    third = d3 * (ud2 * ud)[..., None] + d2 * (3.0 * ud * udd)[..., None] + d1 * uddd[..., None]
    return FlatOutputs(y[..., 0], first[..., 0], second[..., 0], third[..., 0],
                       y[..., 4], first[..., 1], second[..., 1], third[..., 1])


_UNIT_GRIDS: dict[tuple[float, float, int], NDArray] = {}


def _unit_grid(search: tuple[float, float], n: int) -> NDArray:
    key = (search[0], search[1], n)
    if key not in _UNIT_GRIDS:
        _UNIT_GRIDS[key] = np.geomspace(search[0], search[1], n)
    return _UNIT_GRIDS[key]


def _tf_polynomials_reference(bc: NDArray) -> NDArray:
    """Normalised coefficients b_k = a_k t_f^k of eq. (21) as polynomials in t_f, shape (2 axes, 3 powers, 6).

    With x = t / t_f, the quintic is y = sum_k b_k x^k. From eq. (22), with
    e0 = c3 t_f^3, e1 = c4 t_f^4, e2 = c5 t_f^5: b0 = y0, b1 = y0' t_f,
    b2 = y0''/2 t_f^2, b3 = e0 - e1 + e2, b4 = e1 - 2 e2, b5 = e2, where
    e0 = (yf - y0) - y0' t_f - y0''/2 t_f^2, e1 = (yf' - y0') t_f - y0'' t_f^2 - 3 e0,
    e2 = (yf'' - y0'')/2 t_f^2 - 3 e0 - 3 e1. ``bc``: rows x0, y0, xf, yf; columns
    value [m], first [m/s] and second [m/s^2] derivative (eq. 23).
    """
    out = np.zeros((2, 3, 6))
    for axis in (0, 1):
        y0, yd0, ydd0 = (float(v) for v in bc[axis])
        yf, ydf, yddf = (float(v) for v in bc[axis + 2])
        e0 = (yf - y0, -yd0, -0.5 * ydd0)
        e1 = (-3.0 * e0[0], ydf - yd0 - 3.0 * e0[1], -ydd0 - 3.0 * e0[2])
        e2 = (-3.0 * (e0[0] + e1[0]), -3.0 * (e0[1] + e1[1]), 0.5 * (yddf - ydd0) - 3.0 * (e0[2] + e1[2]))
        o = out[axis]
        o[0, 0], o[1, 1], o[2, 2] = y0, yd0, 0.5 * ydd0
        for j in range(3):
            o[j, 3] = e0[j] - e1[j] + e2[j]
            o[j, 4] = e1[j] - 2.0 * e2[j]
            o[j, 5] = e2[j]
    return out


def _linear_map() -> NDArray:
    """The (6, 18) map from one axis's [y0, y0', y0'', yf, yf', yf''] to its (3, 6) t_f-polynomials."""
    m = np.zeros((6, 18))
    for i in range(6):
        bc = np.zeros((4, 3))
        bc[0 if i < 3 else 2, i % 3] = 1.0
        m[i] = _tf_polynomials_reference(bc)[0].reshape(18)
    return m


_TF_MAP = _linear_map()


#: (x^k, k x^(k-1)) at the Gauss-Legendre nodes on [0, 1], by node count: shape (6, S) each, and weights.
_POWERS: dict[int, tuple[NDArray, NDArray, NDArray]] = {}
#: By node count S: the (12, 36 + 9 S) map of :func:`_cost_map`.
_COST_MAPS: dict[int, NDArray] = {}


def _powers(n: int) -> tuple[NDArray, NDArray, NDArray]:
    if n not in _POWERS:
        x, w = _gauss(n)
        k = np.arange(6.0)[:, None]
        p0 = x[None, :] ** k
        p1 = k * np.vstack([np.zeros_like(x)[None, :], p0[:-1]])
        _POWERS[n] = (p0, p1, w)
        _COST_MAPS[n] = _cost_map(p0, p1)
    return _POWERS[n]


def _cost_map(p0: NDArray, p1: NDArray) -> NDArray:
    """The linear map from the boundary conditions to everything :class:`SpeedCost` needs, one matrix.

    Rows: [x0, x0', x0'', xf, xf', xf'', y0, ..., yf''] (eq. 23). Columns: first the
    t_f-polynomials of :func:`_tf_polynomials_reference`, ordered (power j, axis, k), 36; then,
    per power j, the node values of x' t_f, y' t_f (the quintic's derivative in x = t/t_f, at
    the S nodes) and of y, 3 S each. [1, t_f, t_f^2] times a block gives the polynomials'
    values at t_f: the normalised coefficients b_k, or the nodes' values.
    """
    n = p0.shape[1]
    tf_map = _TF_MAP.reshape(6, 3, 6)  # [boundary condition i, power j, coefficient k]
    big = np.zeros((12, 36 + 9 * n))
    for axis in (0, 1):
        for j in range(3):
            big[6 * axis:6 * axis + 6, 12 * j + 6 * axis:12 * j + 6 * axis + 6] = tf_map[:, j, :]
    for j in range(3):
        base = 36 + 3 * n * j
        big[0:6, base:base + n] = tf_map[:, j, :] @ p1
        big[6:12, base + n:base + 2 * n] = tf_map[:, j, :] @ p1
        big[6:12, base + 2 * n:base + 3 * n] = tf_map[:, j, :] @ p0
    big.setflags(write=False)
    return big


def prepare_speed_cost(samples: int) -> None:
    """Compute now (once per count) the quadrature nodes of :class:`SpeedCost` with ``samples`` nodes.

    Their Gauss-Legendre rule is an eigenvalue problem of that size, the one part of a step
    that no budget check can interrupt; :class:`~walkassist_ros.control.guidance.Guidance`
    calls this when it is built, so that its steps find the nodes cached.
    """
    _powers(samples)


#: The powers 0, 1, 2 of the candidate t_f.
_POWERS_3 = np.arange(3.0)
_POWERS_3.setflags(write=False)


class SpeedCost:
    """J(t_f) = 1/t_f * integral_0^t_f (v(t) - v(0))^2 dt of eq. (24) [m^2/s^2] for fixed boundary conditions.

    ``bc`` holds the boundary conditions of eq. (23) (rows x0, y0, xf, yf;
    columns value [m], first [m/s] and second [m/s^2] derivative), or the same as the
    12 numbers [x0, x0', x0'', xf, xf', xf'', y0, ..., yf'']; v0 [m/s].
    The integral uses Gauss-Legendre quadrature with ``samples`` nodes in
    normalised time x = t/t_f; there the quintic's values at the nodes are
    fixed matrices times powers of t_f (eqs. (21)-(22) are linear in the boundary
    conditions), so the node matrices of all three powers come from one matrix product
    (:func:`_cost_map`), and a batch of candidate t_f costs one more. v follows
    eq. (19), s_dot = y2_dot / cos(alpha).
    """

    def __init__(self, bc: NDArray, v0: float, terrain: Terrain, samples: int = 16) -> None:
        """Precompute the node matrices for these boundary conditions."""
        _, _, w = _powers(samples)
        bc = np.asarray(bc, dtype=float)
        rows = bc if bc.ndim == 1 else np.concatenate((bc[:2], bc[2:]), axis=1).reshape(12)
        m = rows @ _COST_MAPS[samples]
        #: The t_f-polynomials (3 powers, 12: the coefficients b_k of x, then of y).
        self.powers_3 = m[:36].reshape(3, 12)
        self._q = m[36:].reshape(3, 3 * samples)  # per power: x' t_f, y' t_f, y at the nodes
        self._n = samples
        self._w = w
        self._v0 = v0
        self._terrain = terrain

    @property
    def polynomials(self) -> NDArray:
        """The normalised coefficients as polynomials in t_f (2 axes, 3 powers, 6), as _tf_polynomials_reference."""
        return self.powers_3.reshape(3, 2, 6).transpose(1, 0, 2)

    def __call__(self, tf: NDArray) -> NDArray:
        """J [m^2/s^2] for each candidate final time in ``tf`` (N,) [s]."""
        n = self._n
        nodes = tf[:, None] ** _POWERS_3 @ self._q  # (N, 3 S): x' t_f, y' t_f, y at the nodes
        terrain = self._terrain
        if type(terrain) is CubicSlope and kernels.ready():  # the same numbers, compiled
            _, d1, d2, d3 = terrain.coefficients
            return kernels.speed_kernel(nodes, tf, n, self._v0, np.array((d1, d2, d3, terrain.y_ref))) @ self._w
        rates = nodes[:, :2 * n] * (1.0 / tf)[:, None]
        z1 = self._terrain.grade(nodes[:, 2 * n:])
        squares = rates * rates
        dv = np.sqrt(squares[:, :n] + (1.0 + z1 * z1) * squares[:, n:]) - self._v0
        return (dv * dv) @ self._w


def speed_cost(bc: NDArray, tf: NDArray, v0: float, terrain: Terrain, samples: int = 16) -> NDArray:
    """J(t_f) of eq. (24) [m^2/s^2] for candidate final times ``tf`` [s]; see :class:`SpeedCost`."""
    return SpeedCost(bc, v0, terrain, samples)(np.asarray(tf, dtype=float))


#: The powers 0..5 of the quintic's coefficients a_k = b_k / t_f^k, for x then y.
_EXPONENTS = np.tile(np.arange(6.0), 2)
_EXPONENTS.setflags(write=False)


def plan_constant_speed(
    x: float, y: float, theta: float, v: float, omega: float, goal: Pose2D, terrain: Terrain, *,
    search: tuple[float, float] = (0.6, 3.0), candidates: int = 24, samples: int = 16,
    end_curvature: float = 0.0, budget: StepBudget | None = None,
) -> QuinticTrajectory:
    """The constant-speed trajectory from a state to a waypoint, eqs. (21)-(24).

    The start is the state x, y [m], theta [rad], v [m/s], omega [rad/s] with
    v_dot(0) = 0; the end is the waypoint with v(t_f) = v(0), omega(t_f) = 0,
    v_dot(t_f) = 0 (Section IV-B); ``end_curvature`` [1/m] other than 0 asks
    for omega(t_f) = v end_curvature instead. Boundary conditions by eq. (23), the
    coefficients by eq. (22), t_f [s] by minimising J of eq. (24) over a
    geometric grid of candidates between search[0] and search[1] times
    distance / speed (extended once when the best lies at an end), refined
    to the vertex of the parabola through the best three. ``budget``: checked after each pass
    of the search (StepOverrun once it is spent).
    """
    if not v > 0.0:
        msg = f'a constant-speed trajectory needs a positive speed, got v = {v!r} m/s'
        raise PlanningError(msg)
    distance = math.hypot(goal.x - x, goal.y - y)
    if distance < 1e-9:
        msg = 'the waypoint coincides with the current position'
        raise PlanningError(msg)
    start = boundary_conditions(x, y, theta, v, omega, 0.0, terrain)
    end = boundary_conditions(goal.x, goal.y, goal.theta, v, v * end_curvature, 0.0, terrain)
    bc = np.array((*start.y1, *end.y1, *start.y2, *end.y2))  # x0, x0', x0'', xf, xf', xf'', then y likewise
    t_nominal = distance / v
    unit = _unit_grid(search, candidates)
    cost_of = SpeedCost(bc, v, terrain, samples)
    grid = t_nominal * unit
    cost = cost_of(grid)
    if budget is not None:
        budget.check('t_f search')
    k = int(cost.argmin())
    if k in (0, candidates - 1):
        # the minimum lies at an end of the search range: search beyond it once
        factor = unit[-1] / unit[0]
        grid = grid * (factor if k else 1.0 / factor)
        cost = cost_of(grid)
        if budget is not None:
            budget.check('t_f search')
        k = int(cost.argmin())
    tf = float(grid[k])
    if 0 < k < candidates - 1:
        # vertex of the parabola through the best three, in log t_f (the grid is geometric)
        c0, c1, c2 = float(cost[k - 1]), float(cost[k]), float(cost[k + 1])
        denom = c0 - 2.0 * c1 + c2
        if denom > 0:
            tf *= math.exp(0.5 * (c0 - c2) / denom * math.log(unit[1] / unit[0]))
    b = np.array((1.0, tf, tf * tf)) @ cost_of.powers_3  # (12,) normalised coefficients of x, then y
    return _quintic(b / tf ** _EXPONENTS, tf)


def _quintic(a: NDArray, tf: float) -> QuinticTrajectory:
    """QuinticTrajectory(a[:6], a[6:], tf), its derivative matrix from ``a`` (12,) in one product."""
    traj = object.__new__(QuinticTrajectory)
    object.__setattr__(traj, 'a1', a[:6])
    object.__setattr__(traj, 'a2', a[6:])
    object.__setattr__(traj, 'tf', tf)
    object.__setattr__(traj, 'D', (a @ _DERIVATIVE_MAP).reshape(6, 8))
    return traj
