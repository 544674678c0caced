"""The brake-gain selection algorithm of Section V, with the passive index (29).

Given the constant-speed trajectory to the current waypoint, the algorithm
checks the passive index p, the speed v and the turn rate omega; when the
brakes would do too little (p < p_min) or the walker goes too fast it slows the
plan with the time transform a = rho_d^n, and when the brakes would waste the
user's effort (p > p_max) at a low speed it speeds the plan up with
a = rho_i^n. The paper's while-loops have no bound; here n runs to at most
``max_iterations`` and the candidates are evaluated in vectorised batches
(1-8, 9-40, then the rest), which gives the same first n as the loop.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from walkassist_ros.control.flatness import brake_gains, flat_state, passive_index
from walkassist_ros.control.trajectory import QuinticTrajectory, ScaledTrajectory, TimeTransform, _chain

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from walkassist_ros.control.params import GuidanceParams, Mode, RobotParams
    from walkassist_ros.control.terrain import Terrain

__all__ = ['Selection', 'evaluate_index', 'select_trajectory']

log = logging.getLogger(__name__)

_BATCHES = ((1, 8), (9, 40), (41, 10**9))

Planner = Literal['constant', 'decelerate', 'accelerate']


@dataclass(frozen=True, slots=True)
class Selection:
    """The algorithm's choice: which planner, n and a = rho^n, and p, v [m/s], omega [rad/s] there."""

    planner: Planner
    n: int
    a: float
    p: float
    v: float
    omega: float
    #: True when the loop reached its bound without meeting its condition.
    saturated: bool
    trajectory: QuinticTrajectory | ScaledTrajectory


def evaluate_index(
    base: QuinticTrajectory, a: NDArray | None, times: NDArray, force: float,
    terrain: Terrain, robot: RobotParams, mode: Mode, gamma: float,
) -> tuple[NDArray, NDArray, NDArray]:
    """Worst p (minimum), v [m/s] (maximum) and |omega| [rad/s] (maximum) over ``times`` [s].

    With ``a`` None, the constant-speed trajectory; with an array of N speed
    scalings, the N transformed trajectories of eq. (25) at once (results of
    shape (N,)). The time-transformed plan is held at the end of the base
    plan once u(t) passes t_f.
    """
    if a is None:
        out = base.eval(times)
    else:
        u, ud, udd, uddd = TimeTransform(a[:, None], gamma).eval(times[None, :])
        out = _chain(base, np.minimum(u, base.tf), ud, udd, uddd)
    fs = flat_state(out.y1d, out.y1dd, out.y1ddd, out.y2, out.y2d, out.y2dd, out.y2ddd, terrain)
    gains = brake_gains(fs, force, robot, mode)
    p = passive_index(gains, force, robot)
    return p.min(axis=-1), fs.v.max(axis=-1), np.abs(fs.omega).max(axis=-1)


def select_trajectory(
    base: QuinticTrajectory, force: float, times: NDArray, terrain: Terrain,
    robot: RobotParams, params: GuidanceParams, mode: Mode,
) -> Selection:
    """Run the algorithm for brake gain K selection (Section V) on a constant-speed plan.

    ``force`` F [N] >= F_tol and the walker moving at v >= v_tol are the
    caller's to check (the algorithm's first branch, K = 0). ``times`` [s]
    are where p, v and omega are evaluated (see ``index_evaluation``).
    """
    p, v, w = (float(x) for x in evaluate_index(base, None, times, force, terrain, robot, mode, params.gamma))
    slow = p < params.p_min or v > params.v_bar or w > params.omega_bar
    fast = p > params.p_max and v < params.beta * params.v_bar and w < params.beta * params.omega_bar
    if not (slow or fast):
        return Selection('constant', 0, 1.0, p, v, w, False, base)
    rho = params.rho_d if slow else params.rho_i
    n_max = params.max_iterations
    for first, last in _BATCHES:
        if first > n_max:
            break
        n = np.arange(first, min(last, n_max) + 1)
        a = rho ** n.astype(float)
        pn, vn, wn = evaluate_index(base, a, times, force, terrain, robot, mode, params.gamma)
        if slow:
            going = (pn < params.p_min) | (vn > params.v_bar) | (wn > params.omega_bar)
        else:
            going = (pn > params.p_max) & (vn < params.beta * params.v_bar) & (wn < params.beta * params.omega_bar)
        stop = np.flatnonzero(~going)
        if stop.size:
            k = int(stop[0])
            return _selection(slow, int(n[k]), float(a[k]), pn[k], vn[k], wn[k], False, base, params.gamma)
    k = -1
    log.debug('gain selection hit its bound n = %d (p = %.3f, v = %.3f m/s)', n_max, pn[k], vn[k])
    return _selection(slow, int(n[k]), float(a[k]), pn[k], vn[k], wn[k], True, base, params.gamma)


def _selection(slow: bool, n: int, a: float, p: float, v: float, w: float, saturated: bool,
               base: QuinticTrajectory, gamma: float) -> Selection:
    traj = ScaledTrajectory(base, TimeTransform(a, gamma))
    return Selection('decelerate' if slow else 'accelerate', n, a, float(p), float(v), float(w), saturated, traj)
