"""Compiled kernels of the guidance step (numba, optional): the index evaluation of eqs. (17)-(20), (28), (29).

The guidance step's numpy code is some 100 array operations on arrays of 26
numbers, each costing the ~0.4 us of a numpy call; the kernel here does the same
arithmetic in one compiled loop. It is used only where numba is installed (and
``WALKASSIST_NUMBA`` is not '0'); otherwise, and for every terrain but the eq. (30)
cubic of the step, the numpy code of :func:`~walkassist_ros.control.flatness.index_terms`
runs, which the tests compare it against.

The kernel performs the numpy code's operations in its order, element by element
(IEEE 754, no fast-math, numpy's error model), so that its numbers are those of the
numpy path; it is compiled by :func:`prepare`, which a Guidance calls when it is built (numba is
imported only then): some 0.7 s to import numba, about 2 s to compile the first time,
and about 0.6 s with the compiled code from numba's cache next to this file.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import time
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable

    from numpy.typing import NDArray

__all__ = ['AVAILABLE', 'index_kernel', 'prepare', 'prepare_seconds', 'ready', 'speed_kernel']

log = logging.getLogger(__name__)

#: Whether numba is installed (and not switched off by WALKASSIST_NUMBA=0): :func:`prepare` can compile.
AVAILABLE = os.environ.get('WALKASSIST_NUMBA', '1') != '0' and importlib.util.find_spec('numba') is not None
#: Seconds [s] the first :func:`prepare` took (numba's import included), None before it.
prepare_seconds: float | None = None
_kernel: Callable | None = None


def _flat_py(y1d, y1dd, y1ddd, y2, y2d, y2dd, y2ddd, d1c, d2x2, d3x3, d3x6, y_ref):  # noqa: ANN001, ANN202, PLR0913
    """One sample of flat_state (eqs. 17-19) on the eq. (30) cubic: v, omega, v_dot, omega_dot, sin, cos theta, ..."""
    t = y2 - y_ref
    z1 = ((t * d3x3) + d2x2) * t + d1c
    z2 = t * d3x6 + d2x2
    z3 = t * 0.0 + d3x6
    sec2 = 1.0 + z1 * z1
    inv_sec2 = 1.0 / sec2
    sigma = math.sqrt(sec2)
    y2d2 = y2d * y2d
    alpha_d = z2 * y2d * inv_sec2
    ad2 = alpha_d * alpha_d
    alpha_dd = (z3 * y2d2 + z2 * y2dd) * inv_sec2 - 2.0 * z1 * ad2
    z1ad = z1 * alpha_d
    s_d = sigma * y2d
    s_dd = sigma * (y2dd + y2d * z1ad)
    s_ddd = sigma * (y2ddd + 2.0 * y2dd * z1ad + (2.0 * sec2 - 1.0) * y2d * ad2 + y2d * z1 * alpha_dd)
    v = math.sqrt(y1d * y1d + s_d * s_d)
    vf = v if (v != v or v >= 1e-9) else 1e-9  # np.maximum(v, 1e-9), NaN kept
    inv_v = 1.0 / vf
    ct = y1d * inv_v
    st = s_d * inv_v
    omega = (y1d * s_dd - y1dd * s_d) * (inv_v * inv_v)
    v_dot = (y1d * y1dd + s_d * s_dd) * inv_v
    omega_dot = (s_ddd * ct - y1ddd * st - 2.0 * v_dot * omega) * inv_v
    return v, omega, v_dot, omega_dot, st, ct, alpha_d, z1, sigma


#: The sample of :func:`_flat_py`, compiled by :func:`prepare` before the kernel that calls it.
_flat = _flat_py


def _index(rows, scaled, ud, udd, uddd, coeffs, consts, passive, v_from,  # noqa: ANN001, ANN202, PLR0913
           k_out, p_out, v_out, w_out):  # noqa: ANN001
    """index_terms of rows (8, B, S) [x, x', x'', x''', y, y', y'', y'''] of plans (scaled: at u, chained by eq. 28).

    coeffs: d1, d2, d3, y_ref of the cubic slope (eq. 30); consts: m, r, b, i33, c11, c13, g, force.
    Writes K (2, B, S), the minimum p, the maximum v and |omega| from v_from on (B,).
    """
    d1c, d2c, d3c, y_ref = coeffs[0], coeffs[1], coeffs[2], coeffs[3]
    m, r, b, i33, c11, c13, g, force = (consts[0], consts[1], consts[2], consts[3], consts[4], consts[5],
                                        consts[6], consts[7])
    d3x3, d2x2, d3x6 = 3.0 * d3c, 2.0 * d2c, 6.0 * d3c
    b1_base = force / m
    mr = m * r
    dfac = -i33 * r / b
    inv_r = 1.0 / r
    inv_fr = 1.0 / (force * r)
    nb, ns = rows.shape[1], rows.shape[2]
    for j in range(nb):
        p_min = 0.0
        v_max = 0.0
        w_max = 0.0
        for i in range(ns):
            if scaled:
                e1 = ud[j, i]
                e2 = udd[j, i]
                e3 = uddd[j, i]
                e12 = e1 * e1
                y1d = rows[1, j, i] * e1
                y2d = rows[5, j, i] * e1
                y1dd = rows[2, j, i] * e12 + rows[1, j, i] * e2
                y2dd = rows[6, j, i] * e12 + rows[5, j, i] * e2
                c3 = e12 * e1
                c2 = 3.0 * e1 * e2
                y1ddd = rows[3, j, i] * c3 + rows[2, j, i] * c2 + rows[1, j, i] * e3
                y2ddd = rows[7, j, i] * c3 + rows[6, j, i] * c2 + rows[5, j, i] * e3
            else:
                y1d = rows[1, j, i]
                y1dd = rows[2, j, i]
                y1ddd = rows[3, j, i]
                y2d = rows[5, j, i]
                y2dd = rows[6, j, i]
                y2ddd = rows[7, j, i]
            v, omega, v_dot, omega_dot, st, ct, alpha_d, z1, sigma = _flat(
                y1d, y1dd, y1ddd, rows[4, j, i], y2d, y2dd, y2ddd, d1c, d2x2, d3x3, d3x6, y_ref)
            b1 = b1_base
            if passive:
                b1 = b1 - g * st * (z1 / sigma)
            minus_b2 = alpha_d * st * (alpha_d * ct * c11 + omega * c13)
            total = (b1 - v_dot) * mr
            diff = (omega_dot + minus_b2) * dfac
            bo = b * omega
            brake = np.inf
            for side in range(2):
                p_w = 0.5 * (total + diff) if side == 0 else 0.5 * (total + diff * -1.0)
                w_w = (v + bo) * inv_r if side == 0 else (v + bo * -1.0) * inv_r
                abs_w = abs(w_w)
                q = p_w / (w_w if abs_w >= 1e-3 else np.inf)
                k = q if (q != q or q >= 0.0) else 0.0  # np.maximum(q, 0.0), NaN kept
                k_out[side, j, i] = k
                br = k * abs_w
                if side == 0:
                    brake = br
                elif not (brake != brake) and (br != br or br < brake):  # np.minimum, NaN kept
                    brake = br
            p = brake * inv_fr
            aw = abs(omega)
            if i == 0:
                p_min = p
            elif not (p_min != p_min) and (p != p or p < p_min):
                p_min = p
            if i == v_from:
                v_max, w_max = v, aw
            elif i > v_from:
                if not (v_max != v_max) and (v != v or v > v_max):
                    v_max = v
                if not (w_max != w_max) and (aw != aw or aw > w_max):
                    w_max = aw
        p_out[j] = p_min
        v_out[j] = v_max
        w_out[j] = w_max


_NO_U = np.zeros((1, 1))
_ZERO = np.zeros(1)


def index_kernel(rows: NDArray, ud: NDArray | None, udd: NDArray | None, uddd: NDArray | None,
                 coeffs: NDArray, consts: NDArray, passive: bool, v_from: int,
                 ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """K [N m s/rad] (2, B, S), minimum p [1], maximum v [m/s] and |omega| [rad/s] (B,) of :func:`index_terms`.

    ``rows`` (8, B, S) C-contiguous are the plans' flat outputs and their first three time
    derivatives (x, then y); with ``ud``, ``udd``, ``uddd`` (B, S) [1, 1/s, 1/s^2] they are the base
    plan's at u(t), chained by eq. (28). ``coeffs``: d1, d2, d3, y_ref of the eq. (30) slope;
    ``consts``: m [kg], r, b [m], I33 [kg m^2], (I11 - I22)/I33, I13/I33, g [m/s^2], F [N].
    """
    assert _kernel is not None
    nb, ns = rows.shape[1], rows.shape[2]
    k = np.empty((2, nb, ns))
    p, v, w = np.empty(nb), np.empty(nb), np.empty(nb)
    scaled = ud is not None
    u1 = ud if ud is not None else _NO_U
    u2 = udd if udd is not None else _NO_U
    u3 = uddd if uddd is not None else _NO_U
    _kernel(rows, scaled, u1, u2, u3, coeffs, consts, passive, v_from, k, p, v, w)
    return k, p, v, w


def _speed_py(nodes, tf, n, v0, coeffs, out):  # noqa: ANN001, ANN202
    """(v - v0)^2 of eq. (24) at the nodes: nodes (N, 3 n) x' t_f, y' t_f, y (SpeedCost), tf (N,) [s]; out (N, n)."""
    d1c, d2c, d3c, y_ref = coeffs[0], coeffs[1], coeffs[2], coeffs[3]
    d3x3, d2x2 = 3.0 * d3c, 2.0 * d2c
    for j in range(nodes.shape[0]):
        inv_t = 1.0 / tf[j]
        for i in range(n):
            r1 = nodes[j, i] * inv_t
            r2 = nodes[j, n + i] * inv_t
            t = nodes[j, 2 * n + i] - y_ref
            z1 = (t * d3x3 + d2x2) * t + d1c
            dv = math.sqrt(r1 * r1 + (1.0 + z1 * z1) * (r2 * r2)) - v0
            out[j, i] = dv * dv


_speed: Callable | None = None


def speed_kernel(nodes: NDArray, tf: NDArray, n: int, v0: float, coeffs: NDArray) -> NDArray:
    """(v - v0)^2 [m^2/s^2] at the n quadrature nodes of each candidate t_f [s], as SpeedCost computes it (N, n).

    ``nodes`` (N, 3 n) C-contiguous: x' t_f, y' t_f [m] and y [m] at the nodes; ``coeffs``: d1, d2, d3,
    y_ref of the eq. (30) slope.
    """
    assert _speed is not None
    out = np.empty((nodes.shape[0], n))
    _speed(nodes, tf, n, v0, coeffs, out)
    return out


def ready() -> bool:
    """Whether the kernel is compiled (by :func:`prepare`): the guidance step then uses it."""
    return _kernel is not None


def prepare() -> float | None:
    """Import numba and compile (or load from the cache) the kernel now, once; the seconds [s] it took.

    None where numba is not installed (or WALKASSIST_NUMBA is '0'): the numpy path runs.
    """
    global _flat, _kernel, _speed, prepare_seconds  # noqa: PLW0603 - once per process
    if not AVAILABLE:
        return None
    if _kernel is None:
        t0 = time.perf_counter()
        from numba import njit  # noqa: PLC0415 - numba's import (~0.6 s) only where a Guidance is built

        _flat = njit(cache=True, error_model='numpy')(_flat_py)
        kernel = njit(cache=True, error_model='numpy')(_index)
        rows = np.zeros((8, 1, 2))
        rows[1] = 1.0
        u = np.ones((1, 2))
        for scaled in (False, True):
            kernel(rows, scaled, u, u, u, np.zeros(4), np.ones(8), False, 0, np.empty((2, 1, 2)), np.empty(1),
                   np.empty(1), np.empty(1))
        speed = njit(cache=True, error_model='numpy')(_speed_py)
        speed(np.ones((1, 6)), np.ones(1), 2, 0.0, np.zeros(4), np.empty((1, 2)))
        _kernel, _speed = kernel, speed
        prepare_seconds = time.perf_counter() - t0
        log.debug('guidance kernel ready in %.3f s', prepare_seconds)
    return prepare_seconds
