"""The brake-gain selection algorithm of Section V, with the passive index (29).

Given the constant-speed trajectory to the current waypoint, the algorithm
checks the passive index p, the speed v and the turn rate omega; when the
brakes would do too little (p < p_min) or the walker goes too fast it slows the
plan with the time transform a = rho_d^n, and when the brakes would waste the
user's effort (p > p_max) at a low speed it speeds the plan up with
a = rho_i^n. The paper's while-loops have no bound; here n runs to at most
``max_iterations``. The constant-speed plan is evaluated first (it is the
common case), then the loop's candidates in vectorised batches, n = 1-8,
9-40, then the rest; the first n that ends the loop is the one the loop
would find. A batch holds at most ``MAX_BATCH`` candidate-samples (larger
ones are split in order), which bounds its memory and the time between two
checks of the step's time budget (a :class:`StepBudget`, checked before
every batch).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from walkassist_ros.control import kernels
from walkassist_ros.control.flatness import index_terms
from walkassist_ros.control.params import Mode
from walkassist_ros.control.terrain import CubicSlope
from walkassist_ros.control.trajectory import QuinticTrajectory, ScaledTrajectory, StepBudget, TimeTransform, _powers_of

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from walkassist_ros.control.params import GuidanceParams, RobotParams
    from walkassist_ros.control.terrain import Terrain

__all__ = ['MAX_BATCH', 'Evaluation', 'Selection', 'evaluate_candidates', 'select_trajectory']

log = logging.getLogger(__name__)

#: Batches of n evaluated at once: the loops mostly end within the first.
_BATCHES = ((1, 8), (9, 40), (41, 10**9))
#: Most candidates x evaluation times in one batch [1]. The defaults' largest batch, 160 x 26, is one.
MAX_BATCH = 8192
_ONE = np.ones(1)

Planner = Literal['constant', 'decelerate', 'accelerate']


@dataclass(slots=True)
class Evaluation:
    """Worst p (minimum), v [m/s] (maximum), |omega| [rad/s] (maximum) per candidate, and K [N m s/rad] per sample."""

    p: NDArray
    v: NDArray
    omega: NDArray
    K_r: NDArray
    K_l: NDArray


@dataclass(frozen=True, slots=True)
class Selection:
    """The algorithm's choice: planner, n and a = rho^n; p, v [m/s], omega [rad/s] there; K at the evaluation times."""

    planner: Planner
    n: int
    a: float
    p: float
    v: float
    omega: float
    #: True when the loop reached its bound without meeting its condition.
    saturated: bool
    trajectory: QuinticTrajectory | ScaledTrajectory
    #: K_r, K_l [N m s/rad] of the chosen trajectory at the evaluation times.
    K_r: NDArray
    K_l: NDArray


def evaluate_candidates(
    base: QuinticTrajectory, a: NDArray, times: NDArray, force: float,
    terrain: Terrain, robot: RobotParams, mode: Mode, gamma: float, v_from: int = 0,
) -> Evaluation:
    """The index p (29), v and omega (19) and K (20) of the N time-transformed plans y^c(u(t)) of eq. (25) at once.

    ``a`` (N,) are speed scalings (the array ``_ONE`` is the constant-speed plan itself),
    ``times`` (S,) [s] where the plans are evaluated, ``force`` F [N] > 0.
    The transformed plan is held at the end of the base plan once u(t)
    passes t_f. p is the minimum over all times; v and |omega| the maximum
    over ``times[v_from:]`` (the speed at t = 0 is the measured one, which no
    time transform changes, since u'(0) = 1). The numbers are those of
    ``base.eval`` or of eq. (28) (:class:`ScaledTrajectory`), then of
    :func:`~walkassist_ros.control.flatness.flat_state`, ``brake_gains`` and
    ``passive_index``, computed by :func:`~walkassist_ros.control.flatness.index_terms`;
    what depends on ``times`` alone (their powers, e^(-t/gamma)) is computed once.
    """
    fast = type(terrain) is CubicSlope and kernels.ready()
    if a is _ONE:
        rows = (_time_powers(times) @ base.D).transpose(2, 0, 1).copy()  # (8, 1, S): x, x', x'', x''', y, ...
        if fast:
            return _compiled(rows, None, None, None, terrain, force, robot, mode, v_from)
        y1d, y1dd, y1ddd, y2, y2d, y2dd, y2ddd = rows[1], rows[2], rows[3], rows[4], rows[5], rows[6], rows[7]
    else:
        t = times[None, :]
        e, one_e = _time_exp(times, gamma)
        a_col = a[:, None]
        one_a = 1.0 - a_col  # eqs. (26)-(27), as TimeTransform.eval
        u = gamma * one_a * one_e + a_col * t
        ud = one_a * e + a_col
        udd = -one_a / gamma * e
        uddd = one_a / (gamma * gamma) * e
        # eq. (28), as trajectory._chain, on the rows (8, N, S) of the base plan's outputs at u
        rows = (_powers_of(np.minimum(u, base.tf)) @ base.D).transpose(2, 0, 1).copy()
        if fast:
            return _compiled(rows, ud, udd, uddd, terrain, force, robot, mode, v_from)
        d1, d2, d3 = rows[1::4], rows[2::4], rows[3::4]
        ud2 = ud * ud
        y1d, y2d = d1 * ud
        y1dd, y2dd = d2 * ud2 + d1 * udd
        y1ddd, y2ddd = d3 * (ud2 * ud) + d2 * (3.0 * ud * udd) + d1 * uddd
        y2 = rows[4]
    k, p, v, omega = index_terms(y1d, y1dd, y1ddd, y2, y2d, y2dd, y2ddd, terrain, force, robot, mode, v_from)
    return Evaluation(p, v, omega, k[0], k[1])


def _compiled(rows: NDArray, ud: NDArray | None, udd: NDArray | None, uddd: NDArray | None, terrain: CubicSlope,
              force: float, robot: RobotParams, mode: Mode, v_from: int) -> Evaluation:
    """:func:`evaluate_candidates` by the compiled kernel (:mod:`walkassist_ros.control.kernels`): the same numbers."""
    _, d1, d2, d3 = terrain.coefficients
    i33 = robot.inertia_33
    consts = np.array((robot.mass, robot.wheel_radius, robot.half_track, i33,
                       (robot.inertia_11 - robot.inertia_22) / i33, robot.inertia_13 / i33, robot.gravity, force))
    k, p, v, w = kernels.index_kernel(rows, ud, udd, uddd, np.array((d1, d2, d3, terrain.y_ref)), consts,
                                      mode is Mode.PASSIVE, v_from)
    return Evaluation(p, v, w, k[0], k[1])


#: What depends on the evaluation times alone, by their bytes: powers t^0..t^5 (1, S, 6); e^(-t/gamma), 1 - it.
_TIME_POWERS: dict[bytes, NDArray] = {}
_TIME_EXP: dict[tuple[bytes, float], tuple[NDArray, NDArray]] = {}
#: Entries kept at most in each (the guidance asks for a handful of time grids).
_TIME_CACHE_SIZE = 64


def _time_powers(times: NDArray) -> NDArray:
    """_powers_of(times[None, :]) (1, S, 6), computed once per times [s]."""
    t = np.asarray(times, dtype=float)
    key = t.tobytes()
    hit = _TIME_POWERS.get(key)
    if hit is None:
        if len(_TIME_POWERS) >= _TIME_CACHE_SIZE:
            _TIME_POWERS.clear()
        hit = _TIME_POWERS[key] = _powers_of(t[None, :])
        hit.setflags(write=False)
    return hit


def _time_exp(times: NDArray, gamma: float) -> tuple[NDArray, NDArray]:
    """The exponential e = exp(-t / gamma) and 1 - e (1, S) of TimeTransform.eval, once per times and gamma [s]."""
    t = np.asarray(times, dtype=float)
    key = (t.tobytes(), gamma)
    hit = _TIME_EXP.get(key)
    if hit is None:
        if len(_TIME_EXP) >= _TIME_CACHE_SIZE:
            _TIME_EXP.clear()
        e = np.exp(-t[None, :] / gamma)
        one_e = 1.0 - e
        e.setflags(write=False)
        one_e.setflags(write=False)
        hit = _TIME_EXP[key] = (e, one_e)
    return hit


def _batches(max_iterations: int, samples: int) -> list[tuple[int, int]]:
    """The n ranges (first, last) evaluated at once: _BATCHES up to max_iterations, split to MAX_BATCH."""
    size = max(1, MAX_BATCH // max(samples, 1))
    out = []
    for first, last in _BATCHES:
        if first > max_iterations:
            break
        last = min(last, max_iterations)
        out += [(lo, min(lo + size - 1, last)) for lo in range(first, last + 1, size)]
    return out


def select_trajectory(
    base: QuinticTrajectory, force: float, times: NDArray, terrain: Terrain,
    robot: RobotParams, params: GuidanceParams, mode: Mode, v_from: int = 0,
    budget: StepBudget | None = None,
) -> Selection:
    """Run the algorithm for brake gain K selection (Section V) on a constant-speed plan.

    ``force`` F [N] >= F_tol and the walker moving at v >= v_tol are the
    caller's to check (the algorithm's first branch, K = 0). ``times`` [s]
    are where p, v and omega are evaluated (see ``index_evaluation``), v and
    omega from ``times[v_from]`` on. ``budget`` is checked before each batch of
    the loop (StepOverrun once it is spent).
    """
    pr = params
    ev = evaluate_candidates(base, _ONE, times, force, terrain, robot, mode, pr.gamma, v_from)
    p, v, w = float(ev.p[0]), float(ev.v[0]), float(ev.omega[0])
    slow = p < pr.p_min or v > pr.v_bar or w > pr.omega_bar
    fast = p > pr.p_max and v < pr.beta * pr.v_bar and w < pr.beta * pr.omega_bar
    if not (slow or fast):
        return Selection('constant', 0, 1.0, p, v, w, False, base, ev.K_r[0], ev.K_l[0])
    rho = pr.rho_d if slow else pr.rho_i
    ns = np.empty(0)
    pn = vn = np.empty(0)
    for first, last in _batches(pr.max_iterations, len(times)):
        if budget is not None:
            budget.check('gain selection')
        ns = np.arange(first, last + 1)
        ev = evaluate_candidates(base, rho ** ns.astype(float), times, force, terrain, robot, mode, pr.gamma,
                                 v_from)
        pn, vn, wn = ev.p, ev.v, ev.omega
        if slow:
            going = (pn < pr.p_min) | (vn > pr.v_bar) | (wn > pr.omega_bar)
        else:
            going = (pn > pr.p_max) & (vn < pr.beta * pr.v_bar) & (wn < pr.beta * pr.omega_bar)
        stop = np.flatnonzero(~going)
        if stop.size:
            return _selection(slow, int(ns[stop[0]]), ev, int(stop[0]), False, base, pr.gamma, rho)
    k = len(ns) - 1
    log.debug('gain selection hit its bound n = %d (p = %.3f, v = %.3f m/s)', ns[k], pn[k], vn[k])
    return _selection(slow, int(ns[k]), ev, k, True, base, pr.gamma, rho)


def _selection(slow: bool, n: int, ev: Evaluation, i: int, saturated: bool,
               base: QuinticTrajectory, gamma: float, rho: float) -> Selection:
    a = float(rho ** n)
    traj = ScaledTrajectory(base, TimeTransform(a, gamma))
    return Selection('decelerate' if slow else 'accelerate', n, a, float(ev.p[i]), float(ev.v[i]),
                     float(ev.omega[i]), saturated, traj, ev.K_r[i], ev.K_l[i])
