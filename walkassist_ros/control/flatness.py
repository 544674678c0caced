"""The flatness map of the walker on a slope, eqs. (14), (16)-(20) and (23), (29).

The flat outputs are (y1, y2) = (x_c, y_c), the position of the walker's
centre of mass in world x and y [m]. Every state and the brake gains K follow
from them and their derivatives up to the third, given the slope z(y2).

(x, s), with s the arc length up the slope, is an isometric flattening of the
surface z = z(y): in (x, s) the walker is a planar unicycle, which is why
eq. (19) is the planar flatness map. The paper's typos in eqs. (18)-(20) are
fixed as in ``shared/paper-notes.md``.

All functions broadcast over numpy arrays of any shape, so that a whole
control period, or a set of candidate trajectories, is evaluated in one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from walkassist_ros.control.params import Mode, RobotParams

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from walkassist_ros.control.terrain import Terrain

__all__ = [
    'BoundaryConditions',
    'FlatState',
    'Gains',
    'boundary_conditions',
    'brake_gains',
    'flat_state',
    'index_terms',
    'passive_index',
    'wheel_speeds',
    'wheel_to_body',
]

#: Below this wheel speed [rad/s] eq. (20) is treated as singular and that wheel's K is 0.
SINGULAR_WHEEL_SPEED = 1e-3
#: Speed floor [m/s] in the divisions of eq. (19).
_TINY_SPEED = 1e-9


@dataclass(slots=True)
class FlatState:
    """States of the walker along a flat-output trajectory, eqs. (17)-(19).

    Arrays of one shape: sin and cos of the heading theta, v [m/s],
    omega [rad/s], v_dot [m/s^2], omega_dot [rad/s^2], tan and sin of the
    slope angle alpha, alpha_dot [rad/s], and the height z [m].
    """

    sin_theta: NDArray
    cos_theta: NDArray
    v: NDArray
    omega: NDArray
    v_dot: NDArray
    omega_dot: NDArray
    tan_alpha: NDArray
    sin_alpha: NDArray
    alpha_dot: NDArray
    z: NDArray

    @property
    def theta(self) -> NDArray:
        """Heading theta [rad], eq. (19): atan2(s_dot, y1_dot)."""
        return np.arctan2(self.sin_theta, self.cos_theta)

    @property
    def alpha(self) -> NDArray:
        """Slope angle alpha = atan z'(y2) [rad], eq. (17)."""
        return np.arctan(self.tan_alpha)


@dataclass(slots=True)
class Gains:
    """Brake gains of eq. (20) with the wheel speeds of eq. (14).

    K_r, K_l [N m s/rad] (clipped at 0 when ``clip``), w_r, w_l [rad/s],
    raw_r, raw_l the unclipped gains, singular where a wheel speed is below
    :data:`SINGULAR_WHEEL_SPEED` (there K = 0).
    """

    K_r: NDArray
    K_l: NDArray
    w_r: NDArray
    w_l: NDArray
    raw_r: NDArray
    raw_l: NDArray
    singular: NDArray


@dataclass(frozen=True, slots=True)
class BoundaryConditions:
    """Values and first two derivatives of the flat outputs, eq. (23).

    y1 = (x, dx/dt, d2x/dt2) in m, m/s, m/s^2; y2 likewise for world y.
    """

    y1: tuple[float, float, float]
    y2: tuple[float, float, float]


def boundary_conditions(
    x: float, y: float, theta: float, v: float, omega: float, v_dot: float, terrain: Terrain,
) -> BoundaryConditions:
    """Flat outputs and their first two derivatives from a state, eq. (23).

    x, y [m], theta [rad], v [m/s], omega [rad/s], v_dot [m/s^2]; the slope
    angle alpha = atan(z'(y)) and alpha' = d(alpha)/dy = z''/(1 + z'^2) [1/m]
    come from ``terrain``.
    """
    _, z1, z2, _ = terrain.eval_scalar(y)
    sec2 = 1.0 + z1 * z1
    cos_a = 1.0 / math.sqrt(sec2)
    sin_a = z1 * cos_a
    alpha_prime = z2 / sec2
    st, ct = math.sin(theta), math.cos(theta)
    y1 = (x, v * ct, v_dot * ct - v * omega * st)
    y2 = (
        y,
        v * st * cos_a,
        v_dot * st * cos_a + v * omega * ct * cos_a - v * v * alpha_prime * st * st * sin_a * cos_a,
    )
    return BoundaryConditions(
        y1=(float(y1[0]), float(y1[1]), float(y1[2])), y2=(float(y2[0]), float(y2[1]), float(y2[2])),
    )


def _flat_terms(z1: NDArray, z2: NDArray, z3: NDArray, y1d: NDArray, y1dd: NDArray, y1ddd: NDArray,
                y2d: NDArray, y2dd: NDArray, y2ddd: NDArray) -> tuple[NDArray, ...]:
    """Eqs. (17)-(19) from the slope's derivatives z1, z2, z3 [1, 1/m, 1/m^2] at y2: flat_state's arithmetic.

    Returns sin theta, cos theta [1], v [m/s], omega [rad/s], v_dot [m/s^2], omega_dot [rad/s^2],
    alpha_dot [rad/s] and sigma = 1/cos(alpha) [1]; the flat outputs' derivatives as for :func:`flat_state`.
    """
    sec2 = 1.0 + z1 * z1
    inv_sec2 = 1.0 / sec2
    sigma = np.sqrt(sec2)
    y2d2 = y2d * y2d
    alpha_d = z2 * y2d * inv_sec2
    ad2 = alpha_d * alpha_d
    # 2 z' z''^2 y2d^2 / (1 + z'^2)^2 = 2 z' alpha_dot^2
    alpha_dd = (z3 * y2d2 + z2 * y2dd) * inv_sec2 - 2.0 * z1 * ad2
    z1ad = z1 * alpha_d
    s_d = sigma * y2d
    s_dd = sigma * (y2dd + y2d * z1ad)
    # 2 z'^2 + 1 = 2 sigma^2 - 1
    s_ddd = sigma * (y2ddd + 2.0 * y2dd * z1ad + (2.0 * sec2 - 1.0) * y2d * ad2 + y2d * z1 * alpha_dd)
    v = np.sqrt(y1d * y1d + s_d * s_d)
    inv_v = 1.0 / np.maximum(v, _TINY_SPEED)
    ct = y1d * inv_v
    st = s_d * inv_v
    omega = (y1d * s_dd - y1dd * s_d) * (inv_v * inv_v)
    v_dot = (y1d * y1dd + s_d * s_dd) * inv_v
    omega_dot = (s_ddd * ct - y1ddd * st - 2.0 * v_dot * omega) * inv_v
    return st, ct, v, omega, v_dot, omega_dot, alpha_d, sigma


def flat_state(
    y1d: NDArray, y1dd: NDArray, y1ddd: NDArray,
    y2: NDArray, y2d: NDArray, y2dd: NDArray, y2ddd: NDArray,
    terrain: Terrain,
) -> FlatState:
    """States from the flat outputs' derivatives, eqs. (17), (18) and (19).

    y1d, y1dd, y1ddd: first to third time derivatives of x [m/s, m/s^2, m/s^3];
    y2 [m] and its first three derivatives. The terrain gives z(y2) and its
    derivatives with respect to y.

    Eq. (17): alpha = atan z', alpha_dot = z'' y2d / (1 + z'^2),
    alpha_ddot = (z''' y2d^2 + z'' y2dd) / (1 + z'^2) - 2 z' z''^2 y2d^2 / (1 + z'^2)^2.
    Eq. (18), with sigma = 1/cos(alpha): s_d = sigma y2d,
    s_dd = sigma (y2dd + y2d z' alpha_dot),
    s_ddd = sigma (y2ddd + 2 y2dd z' alpha_dot + 2 y2d z'^2 alpha_dot^2 + y2d alpha_dot^2 + y2d z' alpha_ddot).
    Eq. (19): theta = atan2(s_d, y1d), v = hypot(y1d, s_d),
    omega = (y1d s_dd - y1dd s_d) / v^2, v_dot = (y1d y1dd + s_d s_dd) / v,
    omega_dot = (-y1ddd sin theta + s_ddd cos theta - 2 v_dot omega) / v.
    Where v = 0 the map is singular; there v is floored at 1e-9 m/s in the divisions.
    """
    z, z1, z2, z3 = terrain.eval(y2)
    st, ct, v, omega, v_dot, omega_dot, alpha_d, sigma = _flat_terms(z1, z2, z3, y1d, y1dd, y1ddd, y2d, y2dd, y2ddd)
    return FlatState(sin_theta=st, cos_theta=ct, v=v, omega=omega, v_dot=v_dot, omega_dot=omega_dot,
                     tan_alpha=z1, sin_alpha=z1 / sigma, alpha_dot=alpha_d, z=z)


def wheel_speeds(v: NDArray | float, omega: NDArray | float, robot: RobotParams) -> tuple[NDArray, NDArray]:
    """Wheel angular speeds from v [m/s] and omega [rad/s], eq. (14), in rad/s."""
    r, b = robot.wheel_radius, robot.half_track
    return (np.asarray(v) + b * np.asarray(omega)) / r, (np.asarray(v) - b * np.asarray(omega)) / r


def wheel_to_body(w_r: float, w_l: float, robot: RobotParams) -> tuple[float, float]:
    """Speed v [m/s] and turn rate omega [rad/s] from wheel speeds [rad/s]: eq. (14) inverted.

    v = r (w_r + w_l) / 2, omega = r (w_r - w_l) / (2 b).
    """
    r, b = robot.wheel_radius, robot.half_track
    return 0.5 * r * (w_r + w_l), 0.5 * r * (w_r - w_l) / b


def brake_gains(
    fs: FlatState, force: NDArray | float, robot: RobotParams, mode: Mode, *, clip: bool = True,
) -> Gains:
    """Brake gains K = A^-1 ([v_dot, omega_dot] - B), eqs. (16) and (20).

    ``force`` is the user's push F [N]. With law (13) (``Mode.ACTIVE``) gravity
    is compensated and B1 = F/m; with brakes only (``Mode.PASSIVE``)
    B1 = F/m - g sin(theta) sin(alpha) (shared/paper-notes.md).
    B2 = -alpha_dot^2 cos(theta) sin(theta) (I11 - I22)/I33 - alpha_dot sin(theta) omega I13/I33.

    A is solved in closed form: with the wheel speeds w_r, w_l of eq. (14),
    K_r w_r + K_l w_l = -m r (v_dot - B1) and
    K_r w_r - K_l w_l = -(I33 r / b) (omega_dot - B2).
    Where a wheel speed is below :data:`SINGULAR_WHEEL_SPEED` A is singular
    (Section III) and that wheel's K is 0. With ``clip``, K < 0 (which a brake
    cannot give) is set to 0.
    """
    m, r, b = robot.mass, robot.wheel_radius, robot.half_track
    i33 = robot.inertia_33
    st, ct = fs.sin_theta, fs.cos_theta
    b1 = np.asarray(force) / m
    if mode is Mode.PASSIVE:
        b1 = b1 - robot.gravity * st * fs.sin_alpha
    # -B2 = alpha_dot (alpha_dot cos sin (I11 - I22) + sin omega I13) / I33
    minus_b2 = fs.alpha_dot * st * (fs.alpha_dot * ct * ((robot.inertia_11 - robot.inertia_22) / i33)
                                    + fs.omega * (robot.inertia_13 / i33))
    total = (b1 - fs.v_dot) * (m * r)
    diff = (fs.omega_dot + minus_b2) * (-i33 * r / b)
    p_r = 0.5 * (total + diff)
    p_l = 0.5 * (total - diff)
    bw = b * fs.omega
    w_r = (fs.v + bw) * (1.0 / r)
    w_l = (fs.v - bw) * (1.0 / r)
    ok_r = np.abs(w_r) >= SINGULAR_WHEEL_SPEED
    ok_l = np.abs(w_l) >= SINGULAR_WHEEL_SPEED
    # dividing by inf gives the singular wheels K = 0 without a warning
    raw_r = p_r / np.where(ok_r, w_r, np.inf)
    raw_l = p_l / np.where(ok_l, w_l, np.inf)
    if clip:
        k_r, k_l = np.maximum(raw_r, 0.0), np.maximum(raw_l, 0.0)
    else:
        k_r, k_l = raw_r, raw_l
    return Gains(K_r=k_r, K_l=k_l, w_r=w_r, w_l=w_l, raw_r=raw_r, raw_l=raw_l, singular=~(ok_r & ok_l))


def passive_index(gains: Gains, force: float, robot: RobotParams) -> NDArray:
    """Passive control index p = min(K_r |w_r|, K_l |w_l|) / (F r), eq. (29), dimensionless.

    ``force`` F [N] must be positive (the paper computes p only then).
    """
    brake_r = gains.K_r * np.abs(gains.w_r)
    return np.minimum(brake_r, gains.K_l * np.abs(gains.w_l)) * (1.0 / (force * robot.wheel_radius))


#: Row signs that turn (total, diff) into (total + diff, total - diff): x + (-y) is x - y exactly in IEEE 754.
_SIGNS = np.array([1.0, -1.0])[:, None, None]


def index_terms(
    y1d: NDArray, y1dd: NDArray, y1ddd: NDArray, y2: NDArray, y2d: NDArray, y2dd: NDArray, y2ddd: NDArray,
    terrain: Terrain, force: float, robot: RobotParams, mode: Mode, v_from: int = 0,
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """K (eq. 20), p (eq. 29), v and omega (eq. 19) of candidate plans, the numbers of the functions above.

    The inputs are (B, S) arrays: B candidate plans at S times, their flat outputs'
    derivatives as for :func:`flat_state` (units there). Returns K [N m s/rad] as a
    (2, B, S) array (K_r, K_l), the worst index p (minimum over the S samples), the
    largest v [m/s] and |omega| [rad/s] over the samples from ``v_from`` on, each (B,).
    Every number is the one :func:`flat_state`, :func:`brake_gains` (clipped) and
    :func:`passive_index` give, operation for operation (test_flatness compares them
    bit for bit); what :class:`FlatState` and :class:`Gains` hold besides is not
    computed, and the right and left wheels share their array operations, which is what
    makes this the one the guidance step uses (some 80 array operations in place of 130).
    """
    terms = getattr(terrain, 'derivatives', None)
    z1, z2, z3 = terms(y2) if terms is not None else terrain.eval(y2)[1:]
    st, ct, v, omega, v_dot, omega_dot, alpha_d, sigma = _flat_terms(z1, z2, z3, y1d, y1dd, y1ddd, y2d, y2dd, y2ddd)
    # brake_gains: A^-1 ([v_dot, omega_dot] - B), both wheels at once
    m, r, b = robot.mass, robot.wheel_radius, robot.half_track
    i33 = robot.inertia_33
    b1 = force / m
    if mode is Mode.PASSIVE:
        b1 = b1 - robot.gravity * st * (z1 / sigma)
    minus_b2 = alpha_d * st * (alpha_d * ct * ((robot.inertia_11 - robot.inertia_22) / i33)
                               + omega * (robot.inertia_13 / i33))
    total = (b1 - v_dot) * (m * r)
    diff = (omega_dot + minus_b2) * (-i33 * r / b)
    p_lr = 0.5 * (total + diff * _SIGNS)
    w_lr = (v + (b * omega) * _SIGNS) * (1.0 / r)
    abs_w = np.abs(w_lr)
    k_lr = np.maximum(p_lr / np.where(abs_w >= SINGULAR_WHEEL_SPEED, w_lr, np.inf), 0.0)
    # passive_index
    brake = k_lr * abs_w
    p = np.minimum(brake[0], brake[1]) * (1.0 / (force * robot.wheel_radius))
    return k_lr, p.min(axis=-1), v[..., v_from:].max(axis=-1), np.abs(omega[..., v_from:]).max(axis=-1)
