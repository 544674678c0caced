"""Compiled odometry sample (numba, optional): (O1)-(O3), (O5)-(O11) of :mod:`~walkassist_ros.control.odometry`.

One wheel sample of :meth:`WheelGyroOdometry.update <walkassist_ros.control.odometry.WheelGyroOdometry.update>`
in its common case (positions now and before, an interval of at most max_gap, the 4x4 P, the
sigmoid slope): the increments and the sub-count estimate (O1)-(O2), (O3), the standstill, (O5),
the gain (O6), the disagreement window (O10), the pose (O6)-(O7) with the slope's eval_scalar
inlined, (O8) on the 10 floats of P's upper triangle, the zero-velocity update (O9), the v_dot
filter and (O11). The gyro's integral (O4, a deque) stays in Python and comes in as the
increment. Inside a replay the interpreter's footprint doubles the Python path's ~5 us a sample;
the compiled code does the same arithmetic in a fraction of it.

The functions here are the Python path's operations in its order, float by float (IEEE 754, no
fast-math): ``x ** 2`` is libm's pow(x, 2.0) as in CPython (not x * x: they differ in about one
value in a thousand), so the exponents come in as run-time floats (a literal one LLVM would
turn into products); math.remainder is CPython's own (fmod-based) algorithm. Where the Python
path would raise (round of a non-finite number, sin of an infinity, a pow that overflows, the
remainder of an infinity) the kernel returns ``ok`` False and changes nothing: the Python path
then runs (and raises). Compiled by :func:`prepare` (numba's cache next to this file), which
a WheelGyroOdometry calls when it is built; used only where numba is installed and
``WALKASSIST_NUMBA`` is not '0' (:data:`walkassist_ros.control.kernels.AVAILABLE`).
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from walkassist_ros.control.kernels import AVAILABLE

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = ['AVAILABLE', 'compiled', 'constants', 'prepare', 'prepare_seconds', 'propagated', 'sample', 'wheel_step']

log = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi
#: Gate [sigma] of (O9), (O10) (odometry._GATE).
_GATE = 3.0
#: The OdometryParams fields at the head of :func:`constants`.
_PARAMETERS = ('wheel_radius', 'half_track', 'resolution', 'stamp_slack', 'position_tolerance', 'standstill_speed',
               'standstill_time', 'track_stddev', 'disagreement_window', 'accel_filter')
#: Entries of :func:`constants`: the parameters' floats, the squares odometry computes once, the slope's.
N_CONSTANTS = 24
#: Seconds [s] the first :func:`prepare` took (numba's import included), None before it.
prepare_seconds: float | None = None
#: The compiled :func:`sample` (set by :func:`prepare`), None: the Python path runs.
compiled: Callable | None = None


def constants(odo_params: object, squares: tuple[float, ...], terrain: object) -> np.ndarray | None:
    """The N_CONSTANTS floats the kernel computes with [SI units], None where ``terrain`` is not a SigmoidSlope.

    ``odo_params``' floats (an OdometryParams: _PARAMETERS), ``squares`` (V_q, sigma_h^2, sigma_p^2,
    sigma_g^2, sigma_bw^2, sigma_tw^2 as odometry computes them, (O5), (O8), (O11)), the slope's
    h, k, c, h k, h k^2, h k^3, and the exponents 2.0, 3.0.
    """
    from walkassist_ros.control.terrain import SigmoidSlope  # noqa: PLC0415 - scipy: loaded with the terrain

    if type(terrain) is not SigmoidSlope:
        return None
    values = (*(getattr(odo_params, name) for name in _PARAMETERS), *squares, *terrain.scalar_constants(), 2.0, 3.0)
    assert len(values) == N_CONSTANTS
    return np.array([float(v) for v in values])


def _sigmoid(c, y):  # noqa: ANN001, ANN202
    """SigmoidSlope.eval_scalar at y [m]: z [m], z' [1], z'' [1/m], z''' [1/m^2] (c: :func:`constants`)."""
    u = c[17] * (y - c[18])
    e = math.exp(-abs(u))
    p = 1.0 / (1.0 + e)
    q = e * p * p
    s = p if u >= 0.0 else e * p
    return c[16] * s, c[19] * q, c[20] * q * -math.tanh(0.5 * u), c[21] * q * (1.0 - 6.0 * q)


def _remainder(x):  # noqa: ANN001, ANN202
    """The remainder [rad] of a finite x by 2 pi as math.remainder gives it: CPython's m_remainder, fmod as %."""
    absx = abs(x)
    m = absx % _TWO_PI
    c = _TWO_PI - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:
        r = m - 2.0 * ((0.5 * (absx - m)) % _TWO_PI)
    return math.copysign(1.0, x) * r


def wheel_step(d: float, pred: float, allowed: float, hat: float, unwrapped: float,
               res: float) -> tuple[float, float, float, int]:
    """(O1)-(O2) of one wheel: (increment of phi_hat [rad], new phi_hat, new u [rad], jumped 0/1).

    ``d`` [rad] is the unwrapped change of the counts, ``pred`` [rad] the speeds' trapezoid,
    ``allowed`` [rad] the plausibility bound of (O2), ``hat``, ``unwrapped`` [rad] phi_hat and u
    before, ``res`` [rad] the count resolution delta. A jump: the encoder's new origin is the
    speeds' estimate.
    """
    if abs(d - pred) > allowed:
        hat = hat + pred
        return pred, hat, hat, 1  # the encoder's new origin: go on from the speeds' estimate
    u = unwrapped + d
    new = hat + pred  # clamp(phi_hat + dphibar, u - delta, u + delta), as min(max(..., lo), hi)
    low = u - res
    if low > new:
        new = low
    high = u + res
    if high < new:
        new = high
    return new - hat, new, u, 0


_wheel = wheel_step  # (compiled by prepare; odometry.py calls the Python function)


def _motion(c, x, y, theta, ds, dth_w, g, dg_db, gain):  # noqa: ANN001, ANN202, PLR0913
    """(O6)-(O7) as odometry._motion_terms on the slope: x, y, theta (not wrapped), F02, F12, F23, F11, G00, G10."""
    dth = g + gain * (dth_w - g)
    ddth_db = (1.0 - gain) * dg_db
    th_m = theta + 0.5 * dth
    if math.isinf(th_m):
        return False, x, y, theta, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0  # math.sin would raise
    s_th, c_th = math.sin(th_m), math.cos(th_m)
    _, z1, z2, _ = _sigmoid(c, y)
    c0 = 1.0 / math.sqrt(1.0 + z1 * z1)
    dc0 = -z1 * z2 * c0 ** c[23]
    y_m = y + 0.5 * ds * s_th * c0
    _, z1, z2, _ = _sigmoid(c, y_m)
    cm = 1.0 / math.sqrt(1.0 + z1 * z1)
    dcm = -z1 * z2 * cm ** c[23]
    dym_dy = 1.0 + 0.5 * ds * s_th * dc0
    dym_dthm = 0.5 * ds * c_th * c0
    dx_dthm = -ds * s_th
    dy_dthm = ds * c_th * cm + ds * s_th * dcm * dym_dthm
    return (True, x + ds * c_th, y + ds * s_th * cm, theta + dth, dx_dthm, dy_dthm, ddth_db,
            1.0 + ds * s_th * dcm * dym_dy, c_th, s_th * cm + ds * s_th * dcm * 0.5 * s_th * c0)


def propagated(pc: tuple[float, ...], f02: float, f12: float, f23: float, f11: float, g00: float, g10: float,
               v_s: float, v_th: float, walk: float) -> tuple[float, ...]:
    """(O8) on the upper triangle ``pc`` of the 4x4 P: F P F^T + G diag(V_s, V_th) G^T + diag(0, 0, 0, walk).

    F and G from the entries :func:`_motion_terms` returns (``f02`` = F[0, 2], ...), V_s [m^2],
    V_th [rad^2], ``walk`` = sigma_bw^2 dt [(rad/s)^2]. F is the identity but for F[0, 2:], F[1, 1:]
    and F[2, 3], G zero but for its first two rows and G[2, 1] = 1: the products are written out
    on the entries that are not 0 or 1, each sum in the order of the matrix product (A = F P, then
    A F^T); the result is symmetric by construction.
    """
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = pc
    f03, f13 = 0.5 * f23 * f02, 0.5 * f23 * f12
    a00 = p00 + f02 * p02 + f03 * p03  # A = F P, the entries that A F^T needs
    a01 = p01 + f02 * p12 + f03 * p13
    a02 = p02 + f02 * p22 + f03 * p23
    a03 = p03 + f02 * p23 + f03 * p33
    a11 = f11 * p11 + f12 * p12 + f13 * p13
    a12 = f11 * p12 + f12 * p22 + f13 * p23
    a13 = f11 * p13 + f12 * p23 + f13 * p33
    a22 = p22 + f23 * p23
    a23 = p23 + f23 * p33
    h00, h01, h10, h11 = g00 * v_s, 0.5 * f02 * v_th, g10 * v_s, 0.5 * f12 * v_th  # G diag(V_s, V_th)
    g01, g11 = 0.5 * f02, 0.5 * f12
    return (a00 + f02 * a02 + f03 * a03 + (h00 * g00 + h01 * g01),
            f11 * a01 + f12 * a02 + f13 * a03 + (h00 * g10 + h01 * g11),
            a02 + f23 * a03 + h01,
            a03,
            f11 * a11 + f12 * a12 + f13 * a13 + (h10 * g10 + h11 * g11),
            a12 + f23 * a13 + h11,
            a13,
            a22 + f23 * a23 + v_th,
            a23,
            p33 + walk)


_propagate = propagated  # (compiled by prepare; odometry.py calls the Python function)


def _zupt(pc, z, var, x, y, theta, bias):  # noqa: ANN001, ANN202, PLR0913
    """(O9) on the 4x4 P, as WheelGyroOdometry._zero_velocity_update: (applied, refused 0/1, pc, x, y, theta, b_g)."""
    s = pc[9] + var
    innovation = z - bias
    if not s > 0.0 or innovation * innovation > _GATE * _GATE * s:
        return False, 1 if s > 0.0 else 0, pc, x, y, theta, bias
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = pc
    k_x, k_y, k_th, k_b = p03 / s, p13 / s, p23 / s, p33 / s
    pc = (p00 - k_x * p03, 0.5 * ((p01 - k_x * p13) + (p01 - k_y * p03)),
          0.5 * ((p02 - k_x * p23) + (p02 - k_th * p03)), 0.5 * ((p03 - k_x * p33) + (p03 - k_b * p03)),
          p11 - k_y * p13, 0.5 * ((p12 - k_y * p23) + (p12 - k_th * p13)),
          0.5 * ((p13 - k_y * p33) + (p13 - k_b * p13)), p22 - k_th * p23,
          0.5 * ((p23 - k_th * p33) + (p23 - k_b * p23)), p33 - k_b * p33)
    return True, 0, pc, x + k_x * innovation, y + k_y * innovation, theta + k_th * innovation, bias + k_b * innovation


def _overflow(base, power):  # noqa: ANN001, ANN202
    """Whether CPython's base ** e would raise OverflowError: an infinite power of a base that is not infinite."""
    return math.isinf(power) and not math.isinf(base)


def _increments(c, dt, phi_r, phi_l, w_r, w_l, prev_r, prev_l,  # noqa: ANN001, ANN202, PLR0913
                w0_r, w0_l, hat_r, hat_l, u_r, u_l):  # noqa: ANN001
    """(O1)-(O2) of both wheels, as WheelGyroOdometry._increments with positions now and before (dt <= max_gap).

    Returns (ok, dphi_r, dphi_l, still, phi_hat_r, phi_hat_l, u_r, u_l, jumps); ok False where round would raise.
    """
    pred_r, pred_l = 0.5 * (w_r + w0_r) * dt, 0.5 * (w_l + w0_l) * dt
    slack = 0.5 * dt + c[3]
    half = 0.5 * c[2]
    d_r = phi_r - prev_r
    q_r = (d_r - pred_r) / _TWO_PI
    d_l = phi_l - prev_l
    q_l = (d_l - pred_l) / _TWO_PI
    if not (math.isfinite(q_r) and math.isfinite(q_l)):
        return False, 0.0, 0.0, False, hat_r, hat_l, u_r, u_l, 0
    turns = np.rint(q_r)  # round(): half to even, as a float (its product with 2 pi is the int's)
    if turns != 0.0:
        d_r -= _TWO_PI * turns
    turns = np.rint(q_l)
    if turns != 0.0:
        d_l -= _TWO_PI * turns
    still = abs(d_r) <= half and abs(d_l) <= half
    a, b = abs(w_r), abs(w0_r)
    inc_r, hat_r, u_r, j_r = _wheel(d_r, pred_r, (b if b > a else a) * slack + c[4], hat_r, u_r, c[2])
    a, b = abs(w_l), abs(w0_l)
    inc_l, hat_l, u_l, j_l = _wheel(d_l, pred_l, (b if b > a else a) * slack + c[4], hat_l, u_l, c[2])
    return True, inc_r, inc_l, still, hat_r, hat_l, u_r, u_l, j_r + j_l


def _rates(c, dt, w_r, w_l, v_old, v_dot, rate, bias, p_bb):  # noqa: ANN001, ANN202, PLR0913
    """The v_dot filter and (O11), as update and WheelGyroOdometry._set_rates: (v, omega, var omega, v_dot)."""
    r, b = c[0], c[1]
    v = 0.5 * r * (w_r + w_l)
    k = dt / (c[9] + dt) if c[9] > 0 else 1.0
    v_dot = v_dot + k * ((v - v_old) / dt - v_dot)
    omega_w = 0.5 * r * (w_r - w_l) / b
    var_w = c[15]
    if math.isnan(rate):  # no fresh gyro sample: the wheels alone
        return v, omega_w, var_w, v_dot
    var_g = c[13] / dt + p_bb
    omega_g = rate - bias
    if var_w + var_g <= 0.0:
        return v, 0.5 * (omega_w + omega_g), 0.0, v_dot
    k = var_g / (var_w + var_g)
    return v, omega_g + k * (omega_w - omega_g), var_w * var_g / (var_w + var_g), v_dot


_FAIL = (False, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, (0.0,) * 10, 0.0, 0.0,
         0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, 0.0, 0.0, 0.0)


def sample(c, t, dt, phi_r, phi_l, w_r, w_l, prev_r, prev_l,  # noqa: ANN001, ANN201, C901, PLR0913
           w0_r, w0_l, hat_r, hat_l, u_r, u_l, stamp, still_since, x, y, theta, bias,  # noqa: ANN001
           win_w, win_g, win_var, pc, v, v_dot, distance, has_g, g_inc, rate):  # noqa: ANN001
    """One wheel sample of WheelGyroOdometry.update [SI units] by (O1)-(O3), (O5)-(O11); c: :func:`constants`.

    The sample at ``t`` [s], ``dt`` [s] after the last (0 < dt <= max_gap), positions ``phi`` [rad]
    now and ``prev`` before, speeds ``w`` now and ``w0`` before [rad/s], the sub-count estimates
    ``hat`` and unwrapped positions ``u`` [rad]; the state as the odometry holds it (``pc`` the
    10 floats of P); ``g_inc`` the gyro increment (O4) where ``has_g``; ``rate`` [rad/s] the newest
    gyro sample, NaN where it is stale or missing (the samples' rates are finite). Returns (ok, x,
    y where z was taken, whether (O9) moved the pose, y, theta (wrapped), z, z', z'', z''' there,
    distance, b_g, the window's W, Gs, Sw, pc, the standstill's start, K, hat_r, hat_l, u_r, u_l,
    jumps, zero-velocity updates refused, v, omega, var omega, v_dot);
    ok False (nothing changed): the Python path must run, it raises where this could not follow it.
    """
    ok, d_r, d_l, still, hat_r, hat_l, u_r, u_l, jumps = _increments(c, dt, phi_r, phi_l, w_r, w_l, prev_r, prev_l,
                                                                     w0_r, w0_l, hat_r, hat_l, u_r, u_l)
    if not ok:
        return _FAIL
    r, b = c[0], c[1]
    ds = 0.5 * r * (d_r + d_l)  # (O3)
    dth_w = 0.5 * r * (d_r - d_l) / b
    still_speed = c[5]
    a, m = abs(w_r), abs(w_l)
    a0, m0 = abs(w0_r), abs(w0_l)
    standing = still and (m if m > a else a) < still_speed and (m0 if m0 > a0 else a0) < still_speed
    if not standing:
        still_since = math.inf
    elif still_since == math.inf:
        still_since = stamp
    standstill = standing and t - still_since >= c[6] - 1e-9  # only a standstill that lasts is one (O6)
    two = c[22]
    sq = c[7] * dth_w
    sq2 = sq ** two
    v_q = c[10]
    v_w = c[11] * abs(ds) + sq2 + v_q  # (O5)
    sg2 = c[13]
    tau = c[8]
    v_th = 0.0
    bad = _overflow(sq, sq2)
    if not has_g:
        k_gain, g, dg_db = 1.0, dth_w, 0.0
    else:
        g, dg_db = g_inc - bias * dt, -dt
        v_g = sg2 * dt + pc[9] * dt * dt
        k_gain = 1.0 if standstill else (v_g / (v_g + v_w) if v_g + v_w > 0.0 else 0.5)  # (O6)
        decay = math.exp(-dt / tau)  # (O10)
        win_w = decay * win_w + dth_w
        win_g = decay * win_g + g
        win_var = decay * decay * win_var + v_w + v_g
        rate_f = (win_w - win_g) / tau
        rate2 = rate_f ** two
        wv = win_var
        if 0.0 > wv:  # max(W, 0.0)
            wv = 0.0
        expected = math.sqrt(wv) / tau
        expected2 = expected ** two
        bad = bad or _overflow(rate_f, rate2) or _overflow(expected, expected2)
        v_th = (rate2 - expected2 if rate2 > _GATE * _GATE * expected2 else 0.0) * tau * dt
    ok, x, y_new, theta, f02, f12, f23, f11, g00, g10 = _motion(c, x, y, theta, ds, dth_w, g, dg_db, k_gain)
    if bad or not ok or not math.isfinite(theta):
        return _FAIL
    theta = _remainder(theta)
    z, z1, z2, z3 = _sigmoid(c, y_new)
    distance = distance + abs(ds)
    one_minus = 1.0 - k_gain
    om2, k2 = one_minus ** two, k_gain ** two
    if _overflow(one_minus, om2) or _overflow(k_gain, k2):
        return _FAIL
    v_th = om2 * sg2 * dt + k2 * (v_w - v_q) + v_th  # (O8)
    pc = _propagate(pc, f02, f12, f23, f11, g00, g10, c[12] * abs(ds), v_th, c[14] * dt)
    y = y_new
    zupt, refused = False, 0
    if standstill and has_g:  # (O9)
        zupt, refused, pc, x, y, theta, bias = _zupt(pc, g_inc / dt, sg2 / dt, x, y, theta, bias)
        if zupt:
            if not math.isfinite(theta):
                return _FAIL
            theta = _remainder(theta)
    v, omega, var_omega, v_dot = _rates(c, dt, w_r, w_l, v, v_dot, rate, bias, pc[9])
    return (True, x, y_new, zupt, y, theta, z, z1, z2, z3, distance, bias, win_w, win_g, win_var, pc, still_since,
            k_gain, hat_r, hat_l, u_r, u_l, jumps, refused, v, omega, var_omega, v_dot)


def ready() -> bool:
    """Whether the kernel is compiled (by :func:`prepare`): WheelGyroOdometry.update then uses it."""
    return compiled is not None


def prepare() -> float | None:
    """Import numba and compile (or load from the cache) the kernel now, once; the seconds [s] it took.

    None where numba is not installed (or WALKASSIST_NUMBA is '0'): the Python path runs.
    """
    global _sigmoid, _remainder, _wheel, _motion, _propagate, _zupt, _overflow, _increments, _rates  # noqa: PLW0603
    global compiled, prepare_seconds  # noqa: PLW0603 - once per process
    if not AVAILABLE:
        return None
    if prepare_seconds is None:  # (compiled set to None afterwards, as the tests do: the Python path, not again)
        t0 = time.perf_counter()
        from numba import njit, types  # noqa: PLC0415 - numba's import only where an odometry is built

        def jit(f):  # noqa: ANN001, ANN202
            return njit(cache=True, error_model='numpy')(f)

        _sigmoid, _remainder, _wheel, _overflow = jit(_sigmoid), jit(_remainder), jit(wheel_step), jit(_overflow)
        _motion, _propagate, _zupt = jit(_motion), jit(propagated), jit(_zupt)
        _increments, _rates = jit(_increments), jit(_rates)
        f8, bl = types.float64, types.boolean
        signature = (types.float64[::1], *(f8,) * 23, types.UniTuple(f8, 10), f8, f8, f8, bl, f8, f8)
        kernel = njit(signature, cache=True, error_model='numpy')(sample)
        compiled = kernel
        prepare_seconds = time.perf_counter() - t0
        log.debug('odometry kernel ready in %.3f s', prepare_seconds)
    return prepare_seconds
