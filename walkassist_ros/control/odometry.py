"""Odometry from the wheel encoders' positions, the heading aided by a yaw-rate gyro, with its covariance.

The walker's pose on the slope, x, y [m] (horizontal, frame odom), z [m] (from the map) and the
heading theta [rad], comes from the *positions* of the two wheels (encoder counts), so the counts'
rounding never accumulates; the speeds are used only where positions are missing or implausible.
Where an IMU gives the yaw rate [rad/s], a small Kalman filter fuses it with the wheels' heading
change. Why positions, the diagnostics and the measured errors: docs/nodes.md, "Odometry".

Equations (per wheel sample k at time t_k [s], interval dt = t_k - t_{k-1} [s]; wheel radius r
[m], half track b [m]; phi_i [rad] the wheel positions, w_i [rad/s] the wheel speeds, i = r, l):

(O1) wheel increments, unwrapped: dphi_i = phi_i,k - phi_i,k-1 - 2 pi round((phi_i,k - phi_i,k-1
     - dphibar_i) / 2 pi), dphibar_i = (w_i,k + w_i,k-1) dt / 2 (the speeds' trapezoid; a source
     that wraps its angle at 2 pi and an unwrapped one give the same increments); u_i += dphi_i.
     Within a count the speeds know more than the counts: the sub-count estimate phi_hat_i <-
     clamp(phi_hat_i + dphibar_i, u_i - delta, u_i + delta) (delta [rad] one count) follows the
     speeds but never leaves the counts' cell, and its increments drive the pose: with exact
     speeds the counts' rounding never shows, with poor ones the error stays within a count.
(O2) plausibility: |dphi_i - dphibar_i| <= max(|w_i,k|, |w_i,k-1|) (dt / 2 + t_s) + tol, else (an
     encoder that jumped or was re-based) dphi_i = dphibar_i for that interval; positions missing:
     the same. t_s [s]: how far a stamp may lie from its measurement (a receive stamp of a frame
     that waited: the positions are right, the interval the speeds are integrated over is not).
     After a gap dt > max_gap the speeds say nothing: the positions are used if |dphi_i| <=
     max_wheel_speed dt, else the interval is skipped.
(O3) with dphi_i now the increments of phi_hat_i: ds = r (dphi_r + dphi_l) / 2 [m],
     dth_w = r (dphi_r - dphi_l) / (2 b) [rad].
(O4) gyro increment: dth_g = Gam(t_k) - Gam(t_{k-1}), Gam the integral of the gyro's yaw rate
     [rad] with the rate linear between samples (trapezoid) and held after the newest; corrected
     for the bias estimate b_g [rad/s]: g = dth_g - b_g dt.
(O5) variances of the two increments [rad^2]: V_w = sigma_h^2 |ds| + (kappa dth_w)^2 + V_q, V_q =
     r^2 delta^2 / (12 b^2) (two counts' rounding, delta [rad] one count); V_g = sigma_g^2 dt +
     P_bb dt^2 (sigma_h [rad/sqrt(m)] slip, kappa [1] relative track uncertainty, sigma_g
     [rad/s/sqrt(Hz)] the gyro's angle random walk).
(O6) fused heading increment (minimum variance): K = V_g / (V_g + V_w), dth = g + K (dth_w - g);
     K = 1 (wheels alone) without a usable gyro and at a standstill (both wheels' counts and
     speeds still for standstill_time: the heading cannot change, whatever the gyro reads; a
     wheel slower than a count per sample reads still, so a moment's stillness is not one).
(O7) pose on the slope (midpoint rule), cos(alpha(y)) = 1 / sqrt(1 + z'(y)^2):
     th_m = theta + dth / 2, y_m = y + ds sin(th_m) cos(alpha(y)) / 2,
     x += ds cos(th_m), y += ds sin(th_m) cos(alpha(y_m)), theta += dth, z = z(y).
(O8) covariance of the state s = (x, y, theta, b_g): P <- F P F^T + G diag(V_s, V_th) G^T +
     diag(0, 0, 0, sigma_bw^2 dt), F and G the Jacobians of (O6)-(O7) with respect to s and to
     the noises on (ds, dth) (:func:`motion`); with c = cos(alpha(y_m)), u = (1 - K) dt and the
     derivatives of c left out (they are in :func:`motion`),
     F = I + [[0, 0, -ds sin(th_m), ds sin(th_m) u / 2], [0, 0, ds cos(th_m) c, -ds cos(th_m) c u / 2],
              [0, 0, 0, -u], [0, 0, 0, 0]],
     G = [[cos(th_m), -ds sin(th_m) / 2], [sin(th_m) c, ds cos(th_m) c / 2], [0, 1], [0, 0]],
     V_s = sigma_p^2 |ds| (sigma_p [m/sqrt(m)]), V_th = (1 - K)^2 sigma_g^2 dt + K^2 (V_w - V_q) +
     delta_x^2 tau dt. V_q is left out of the propagation: the counts' rounding does not add up
     (positions, not increments, are rounded); the disagreement term delta_x (O10) makes the
     heading variance grow while the two sensors disagree beyond what their noise explains.
     sigma_bw [rad/s/sqrt(s)]: the bias's random walk.
(O9) zero-velocity update at a standstill: the gyro then measures its bias, z = dth_g / dt with
     variance R = sigma_g^2 / dt; S = P_bb + R, k = P[:, b] / S, s += k (z - b_g),
     P <- P - k P[b, :], refused beyond a 3-sigma gate (z - b_g)^2 > 9 S; the heading (and
     position) errors that the bias caused are corrected through their correlation with it. In
     motion the bias is left alone: a wrong track or a slipping wheel gives a wheel/gyro
     disagreement proportional to the turn rate, which a bias estimated from moving data would
     absorb (and so turn the gyro's heading wrong).
(O10) disagreement: d = dth_w - g, windowed with the time constant tau [s]: W <- e^{-dt/tau} W +
     dth_w, Gs <- e^{-dt/tau} Gs + g; rate delta_f = (W - Gs) / tau [rad/s] (the rounding of the
     counts telescopes out of the sums); turn ratio W / Gs (the factor by which the wheels
     over-read the turn: a track set too short by 3 % reads 1.03). What the noise model explains:
     Sw <- e^{-2 dt/tau} Sw + V_w + V_g, E = Sw / tau^2 [(rad/s)^2]; the excess delta_x^2 =
     delta_f^2 - E where delta_f^2 > 9 E (a 3-sigma gate), else 0.
(O11) twist: v = r (w_r + w_l) / 2 [m/s] (the drives' speeds); omega [rad/s] the inverse-variance
     mean of omega_w = r (w_r - w_l) / (2 b) (variance sigma_tw^2) and the bias-corrected gyro rate
     (variance sigma_g^2 / dt + P_bb); v_dot [m/s^2] the first-order-filtered difference of v.
(O12) the model's remaining uncertainty (a calibration's, ``walkassist calibrate``): the true
     radius and half track are r + e_r, b + e_b with e_r, e_b [m] constant and unknown, of
     standard deviations sigma_r, sigma_b. They are not random walks: a radius off by e_r makes
     every metre e_r / r too long, so the error grows with the distance, not its square root.
     With sigma_r or sigma_b > 0 the covariance of (O8) is that of the state (x, y, theta, b_g,
     e_r, e_b) (Schmidt's consider states: e_r, e_b are never estimated, only their variance
     and correlations are carried), P_ee = diag(sigma_r^2, sigma_b^2) at the start, and
     F gains the columns d(new state)/d(e_r) = G[:, 0] ds / r + G[:, 1] K dth_w / r and
     d(new state)/d(e_b) = -G[:, 1] K dth_w / b (from (O3): ds and dth_w scale with r, dth_w
     with 1 / b; (O6): dth follows dth_w with the weight K). On a straight run of length s the
     along-track standard deviation is then sqrt(sigma_p^2 s + (sigma_r s / r)^2).

The common wheel sample (positions now and before, dt <= max_gap, the 4x4 P, a SigmoidSlope) runs
compiled where numba is installed (:mod:`~walkassist_ros.control.odometry_kernel`: (O1)-(O3),
(O5)-(O11), the same floats as the methods here, bit for bit; WALKASSIST_NUMBA=0: these methods).

No rclpy here; the node (mpc_controller) feeds the wheel states and the gyro and publishes
``odom`` with :meth:`WheelGyroOdometry.pose_covariance` and :meth:`WheelGyroOdometry.twist_variances`.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from walkassist_ros.control import odometry_kernel
from walkassist_ros.control.errors import ParameterError

if TYPE_CHECKING:
    from walkassist_ros.control.terrain import Terrain

__all__ = ['Disagreement', 'OdometryParams', 'WheelGyroOdometry', 'counts_resolution', 'motion']

log = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi
#: Gyro samples kept for the integral Gam(t) [samples].
_GYRO_BUFFER = 64
#: Gate [sigma] of (O10): a disagreement within it is what the noise model explains.
_GATE = 3.0
#: Window turn [rad] below which the turn ratio (O10) is not defined (too little turned).
_MIN_RATIO_TURN = 0.02
#: (O8) on P's upper triangle in floats: one function, which odometry_kernel also compiles.
_propagated = odometry_kernel.propagated
#: (O1)-(O2) of one wheel in floats: one function, which odometry_kernel also compiles.
_wheel_step = odometry_kernel.wheel_step


def counts_resolution(counts_per_rev: int) -> float:
    """The angle [rad] of one encoder count for ``counts_per_rev`` counts per revolution (0: ideal, 0 rad)."""
    if not (isinstance(counts_per_rev, int) and counts_per_rev >= 0):
        msg = f'counts per revolution must be an integer >= 0, got {counts_per_rev!r}'
        raise ParameterError(msg)
    return _TWO_PI / counts_per_rev if counts_per_rev else 0.0


@dataclass(frozen=True, slots=True)
class OdometryParams:
    """Parameters of :class:`WheelGyroOdometry` (SI units; the symbols of the module's equations)."""

    #: Wheel radius r [m].
    wheel_radius: float
    #: Half the distance between the wheels, b [m].
    half_track: float
    #: sigma_p: along-track distance noise [m/sqrt(m)] (wheel slip, radius uncertainty).
    position_noise: float = 0.01
    #: sigma_h: heading noise of the wheels [rad/sqrt(m)] (slip).
    heading_noise: float = 0.01
    #: kappa: relative uncertainty of the wheels' turn (half track, radius difference) [1].
    track_stddev: float = 0.02
    #: delta: one encoder count [rad] (0: ideal encoders).
    resolution: float = _TWO_PI / 4096
    #: tol of (O2): position change beyond what the speeds explain that is still believed [rad].
    position_tolerance: float = 0.05
    #: Longest interval [s] over which the speeds are integrated (O2).
    max_gap: float = 1.0
    #: How far [s] a sample's stamp may lie from the instant its positions were measured (O2): a
    #: receive stamp of a frame that waited in a queue.
    stamp_slack: float = 0.1
    #: Fastest possible wheel [rad/s] (positions after a long gap, O2).
    max_wheel_speed: float = 50.0
    #: Fuse the gyro's yaw rate when it is there.
    use_gyro: bool = True
    #: sigma_g: the gyro's angle random walk [rad/s/sqrt(Hz)].
    gyro_noise: float = 5e-4
    #: Standard deviation of the gyro bias before any standstill [rad/s].
    gyro_bias_stddev: float = 1e-3
    #: sigma_bw: the gyro bias's random walk [rad/s/sqrt(s)].
    gyro_bias_walk: float = 1e-5
    #: A gyro sample older than this [s] at a wheel sample is not used (and a gap as long restarts Gam).
    gyro_max_age: float = 0.1
    #: Wheel speed [rad/s] below which a wheel whose counts did not change stands.
    standstill_speed: float = 0.05
    #: How long [s] both wheels must have stood (counts and speeds) before it counts as a standstill (O6, O9).
    standstill_time: float = 0.25
    #: tau: time constant [s] of the disagreement window (O10).
    disagreement_window: float = 1.0
    #: Time constant [s] of the v_dot filter (0: unfiltered).
    accel_filter: float = 0.05
    #: sigma_tw: standard deviation of the wheels' turn rate [rad/s] (O11).
    turn_rate_stddev: float = 0.01
    #: sigma_r: standard deviation of the wheel radius r [m] (O12; 0: r is exact).
    wheel_radius_stddev: float = 0.0
    #: sigma_b: standard deviation of the half track b [m] (O12; 0: b is exact).
    half_track_stddev: float = 0.0

    def __post_init__(self) -> None:
        """Validate: every value finite, lengths and times positive, noises >= 0."""
        positive = ('wheel_radius', 'half_track', 'max_gap', 'max_wheel_speed', 'gyro_max_age',
                    'disagreement_window')
        nonneg = ('position_noise', 'heading_noise', 'track_stddev', 'resolution', 'position_tolerance', 'stamp_slack',
                  'gyro_noise', 'gyro_bias_stddev', 'gyro_bias_walk', 'standstill_speed', 'standstill_time',
                  'accel_filter',
                  'turn_rate_stddev', 'wheel_radius_stddev', 'half_track_stddev')
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                msg = f'odometry parameter {name} must be a finite number > 0, got {value!r}'
                raise ParameterError(msg)
        for name in nonneg:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                msg = f'odometry parameter {name} must be a finite number >= 0, got {value!r}'
                raise ParameterError(msg)


@dataclass(frozen=True, slots=True)
class Disagreement:
    """What the wheels and the gyro say about each other (O10); rates in rad/s, angles in rad.

    ``rate``: delta_f, the windowed disagreement (wheels minus gyro) [rad/s]; ``expected``: the
    standard deviation of delta_f that the noise model explains [rad/s]; ``ratio``: wheel turn
    over gyro turn in the window [1] (nan while less than 0.02 rad was turned); ``gyro``: the last
    interval used the gyro; ``bias``: the gyro bias estimate [rad/s] and ``bias_stddev`` its
    standard deviation [rad/s]; ``jumps``: wheel positions refused as implausible (O2) and
    ``speed_intervals``: intervals dead-reckoned from the speeds, since the start.
    """

    rate: float
    expected: float
    ratio: float
    gyro: bool
    bias: float
    bias_stddev: float
    jumps: int
    speed_intervals: int


@dataclass(slots=True)
class _Gyro:
    """The gyro's yaw-rate samples (t [s], rate [rad/s], integral Gam [rad]) of one unbroken segment."""

    samples: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=_GYRO_BUFFER))
    #: Time [s] of the segment's first sample; a gap longer than gyro_max_age starts a new one.
    start: float = math.inf
    segment: int = 0

    def add(self, t: float, rate: float, max_age: float) -> None:
        s = self.samples
        if s:
            t0, w0, g0 = s[-1]
            if t <= t0:
                return  # out of order or repeated: the integral only goes forward
            if t - t0 <= max_age:
                s.append((t, rate, g0 + 0.5 * (w0 + rate) * (t - t0)))
                return
        s.clear()
        s.append((t, rate, 0.0))
        self.start = t
        self.segment += 1

    def integral(self, t: float) -> float:
        """Gam(t) [rad]: the rate linear between samples, held after the newest and before the oldest."""
        s = self.samples
        tn, wn, gn = s[-1]
        if t >= tn:
            return gn + wn * (t - tn)
        later = s[-1]
        for i in range(len(s) - 2, -1, -1):
            ta, wa, ga = s[i]
            if t >= ta:
                tb, wb, _ = later
                tau = t - ta
                return ga + wa * tau + 0.5 * (wb - wa) / (tb - ta) * tau * tau
            later = s[i]
        t0, w0, g0 = s[0]
        return g0 - w0 * (t0 - t)

    def latest(self) -> tuple[float, float] | None:
        """(t [s], rate [rad/s]) of the newest sample, or None."""
        return (self.samples[-1][0], self.samples[-1][1]) if self.samples else None


def motion(state: Sequence[float], ds: float, dth_w: float, g_inc: float | None, dt: float, gain: float,
           terrain: Terrain) -> tuple[tuple[float, float, float, float], np.ndarray, np.ndarray]:
    """One interval of (O6)-(O7) from ``state`` (x [m], y [m], theta [rad], b_g [rad/s]) and its Jacobians.

    ``ds`` [m] and ``dth_w`` [rad] are the wheels' increments (O3), ``g_inc`` [rad] the gyro's
    (O4, None: no gyro), ``dt`` [s] the interval, ``gain`` K of (O6). Returns the new state (theta
    not wrapped), F = d(new state)/d(state) (4x4) and G = d(new state)/d(ds, dth) (4x2), the
    derivatives of cos(alpha(y)) included: c'(y) = -z' z'' c^3.
    """
    x, y, theta, bias = float(state[0]), float(state[1]), float(state[2]), float(state[3])
    if g_inc is None:
        g, dg_db = dth_w, 0.0
    else:
        g, dg_db = g_inc - bias * dt, -dt
    x, y, theta, dx_dthm, dy_dthm, ddth_db, f11, c_th, g10 = _motion_terms(x, y, theta, ds, dth_w, g, dg_db, gain,
                                                                           terrain, terrain.eval_scalar(y))
    return (x, y, theta, bias), *_jacobians(dx_dthm, dy_dthm, ddth_db, f11, c_th, g10)


def _motion_terms(x: float, y: float, theta: float, ds: float, dth_w: float, g: float, dg_db: float, gain: float,
                  terrain: Terrain, here: Sequence[float]) -> tuple[float, ...]:
    """(O6)-(O7) [m, rad] in floats: the new x, y, theta and the entries of F and G that are not 0 or 1.

    ``g`` [rad] is the bias-corrected gyro increment (``dth_w`` without a gyro), ``dg_db`` [s] its
    derivative by the bias, ``here`` the terrain's eval_scalar(y). Returns (x, y, theta, F[0, 2],
    F[1, 2], F[2, 3], F[1, 1], G[0, 0], G[1, 0]); F[0, 3] = F[0, 2] F[2, 3] / 2, F[1, 3] = F[1, 2]
    F[2, 3] / 2, G[0, 1] = F[0, 2] / 2, G[1, 1] = F[1, 2] / 2, G[2, 1] = 1 (:func:`_jacobians`).
    """
    dth = g + gain * (dth_w - g)
    ddth_db = (1.0 - gain) * dg_db
    th_m = theta + 0.5 * dth
    s_th, c_th = math.sin(th_m), math.cos(th_m)
    z1, z2 = here[1], here[2]
    c0 = 1.0 / math.sqrt(1.0 + z1 * z1)
    dc0 = -z1 * z2 * c0 ** 3
    y_m = y + 0.5 * ds * s_th * c0
    _, z1, z2, _ = terrain.eval_scalar(y_m)
    cm = 1.0 / math.sqrt(1.0 + z1 * z1)
    dcm = -z1 * z2 * cm ** 3
    dym_dy = 1.0 + 0.5 * ds * s_th * dc0
    dym_dthm = 0.5 * ds * c_th * c0
    dx_dthm = -ds * s_th
    dy_dthm = ds * c_th * cm + ds * s_th * dcm * dym_dthm
    return (x + ds * c_th, y + ds * s_th * cm, theta + dth, dx_dthm, dy_dthm, ddth_db,
            1.0 + ds * s_th * dcm * dym_dy, c_th, s_th * cm + ds * s_th * dcm * 0.5 * s_th * c0)


def _jacobians(dx_dthm: float, dy_dthm: float, ddth_db: float, f11: float, c_th: float,
               g10: float) -> tuple[np.ndarray, np.ndarray]:
    """F (4x4) and G (4x2) of (O8) as arrays from the entries :func:`_motion_terms` returns."""
    # built from flat tuples (one numpy call each, the same values as filling an identity / zeros)
    f = np.array((1.0, 0.0, dx_dthm, 0.5 * ddth_db * dx_dthm,
                  0.0, f11, dy_dthm, 0.5 * ddth_db * dy_dthm,
                  0.0, 0.0, 1.0, ddth_db,
                  0.0, 0.0, 0.0, 1.0)).reshape(4, 4)
    gm = np.array((c_th, 0.5 * dx_dthm,
                   g10, 0.5 * dy_dthm,
                   0.0, 1.0,
                   0.0, 0.0)).reshape(4, 2)
    return f, gm


class WheelGyroOdometry:
    """The odometry of the module docstring: feed :meth:`add_gyro` and :meth:`update`, read the pose.

    Attributes (read them, set them only through :meth:`reset_pose`): ``x``, ``y``, ``z`` [m],
    ``theta`` [rad] (wrapped to (-pi, pi]), ``v`` [m/s], ``omega`` [rad/s], ``v_dot`` [m/s^2],
    ``distance`` [m] travelled since the last reset, ``stamp`` [s] of the last sample (-inf
    before), ``positions`` (phi_r, phi_l) [rad] and ``wheel_speeds`` (w_r, w_l) [rad/s] as last
    received, ``bias`` the gyro bias estimate [rad/s], ``P`` the 4x4 covariance of (x, y, theta,
    bias) [m^2, rad^2, (rad/s)^2 and products], 6x6 with (e_r, e_b) [m] appended where the
    parameters' uncertainty (O12) is set (a property: a read-only array built at each read).
    """

    #: The terrain the compiled sample's constants (odometry_kernel.constants) are for, and them (None: not
    #: a SigmoidSlope); class defaults, so that an odometry restored by pickle from before starts without.
    _k_terrain: Terrain | None = None
    _k_consts: np.ndarray | None = None

    def __init__(self, params: OdometryParams, terrain: Terrain, x: float = 0.0, y: float = 0.0,
                 theta: float = 0.0) -> None:
        """Start at rest at (x [m], y [m], theta [rad]) on ``terrain`` (z and the slope come from it)."""
        odometry_kernel.prepare()  # the compiled sample where numba is installed: compiled or loaded here, once
        self.params = params  # (the property: also the per-sample constants of the parameters)
        self.terrain = terrain
        self.x, self.y, self.theta = float(x), float(y), math.remainder(float(theta), _TWO_PI)
        #: (terrain, y [m], terrain.eval_scalar(y)) of the last z: the next interval starts there (O7).
        self._terrain_at = (terrain, self.y, terrain.eval_scalar(self.y))
        self.z = self._terrain_at[2][0]
        self.v = 0.0
        self.omega = 0.0
        self.v_dot = 0.0
        self.distance = 0.0
        self.stamp = -math.inf
        self.positions: tuple[float, float] = (0.0, 0.0)
        self.wheel_speeds: tuple[float, float] = (0.0, 0.0)
        self.bias = 0.0
        #: P of (O8) (see :attr:`P`): the 10 entries of the upper triangle of the symmetric 4x4, (P_00, P_01,
        #: P_02, P_03, P_11, P_12, P_13, P_22, P_23, P_33), as floats; None while the 6x6 of (O12) is carried.
        self._pc: tuple[float, ...] | None = (0.0,) * 9 + (params.gyro_bias_stddev ** 2,)
        #: The 6x6 P of (O12) (an array), None while P is 4x4.
        self._p6: np.ndarray | None = None
        self._set_parameter_uncertainty(params)
        self._check_pose()
        #: The last positions used (None: unknown, the next interval uses the speeds).
        self._phi: tuple[float, float] | None = None
        #: The positions unwrapped (O1) and their sub-count estimate phi_hat (O1) [rad].
        self._phi_u = [0.0, 0.0]
        self._phi_hat = [0.0, 0.0]
        self._gyro = _Gyro()
        #: Gam(t_{k-1}) as used at the previous sample, and the segment it belongs to.
        self._gam_prev: float | None = None
        self._gam_segment = -1
        self._gyro_used = False
        self._win_w = 0.0
        self._win_g = 0.0
        self._win_var = 0.0
        self._gain = 1.0
        self._var_omega = params.turn_rate_stddev ** 2
        self.jumps = 0
        self.speed_intervals = 0
        #: Time [s] since which both wheels stand (inf: they move).
        self._still_since = math.inf
        #: Zero-velocity updates refused by the 3-sigma gate (O9).
        self.zupt_refused = 0

    # -- set-up -------------------------------------------------------------------------------------

    @property
    def params(self) -> OdometryParams:
        """The parameters in use (set: also the squares and constants the equations use at every sample)."""
        return self._params

    @params.setter
    def params(self, params: OdometryParams) -> None:
        self._params = params
        r, b = params.wheel_radius, params.half_track
        #: V_q of (O5) [rad^2] and the squared noises of (O5), (O8), (O11), each as the equations write it.
        self._v_q = (r * params.resolution) ** 2 / (12.0 * b * b)
        self._heading_var = params.heading_noise ** 2
        self._position_var = params.position_noise ** 2
        self._gyro_var = params.gyro_noise ** 2
        self._bias_walk_var = params.gyro_bias_walk ** 2
        self._turn_rate_var = params.turn_rate_stddev ** 2
        self._k_terrain = None  # the compiled sample's constants: built again at the next sample

    def configure(self, params: OdometryParams, terrain: Terrain | None = None) -> None:
        """New parameters (and terrain) from now on; the pose, its covariance and the bias stay.

        A new sigma_r or sigma_b (O12) restarts the parameters' block of the covariance: their
        variances as given, their correlations with the pose dropped.
        """
        old = self.params
        self.params = params
        if terrain is not None:
            self.terrain = terrain
        if (old.wheel_radius_stddev, old.half_track_stddev) != (params.wheel_radius_stddev,
                                                                params.half_track_stddev):
            self._set_parameter_uncertainty(params)

    @property
    def P(self) -> np.ndarray:  # noqa: N802 (the symbol of the equations)
        """The covariance of (O8) [m^2, rad^2, (rad/s)^2 and products]: 4x4, or 6x6 with (O12); read-only, a new array.

        The 4x4 is held as the floats of its upper triangle (the propagation of :meth:`_step` works
        on them); this builds the symmetric array from them.
        """
        if self._pc is None:
            assert self._p6 is not None
            p = self._p6.copy()
        else:
            p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = self._pc
            p = np.array(((p00, p01, p02, p03), (p01, p11, p12, p13), (p02, p12, p22, p23), (p03, p13, p23, p33)))
        p.flags.writeable = False  # a copy: writing to it would change nothing
        return p

    def _bias_var(self) -> float:
        """P_bb [(rad/s)^2]: the variance of the gyro bias estimate."""
        return self._pc[9] if self._pc is not None else float(self._p6[3, 3])  # type: ignore[index]

    def _set_parameter_uncertainty(self, params: OdometryParams) -> None:
        """P to 4x4 (r and b exact) or 6x6 with P_ee = diag(sigma_r^2, sigma_b^2) (O12); the 4x4 block stays."""
        core = self.P[:4, :4]
        if params.wheel_radius_stddev > 0.0 or params.half_track_stddev > 0.0:
            p6 = np.zeros((6, 6))
            p6[4, 4] = params.wheel_radius_stddev ** 2
            p6[5, 5] = params.half_track_stddev ** 2
            p6[:4, :4] = core
            self._pc, self._p6 = None, p6
        else:
            c = (0.5 * (core + core.T)).tolist()  # symmetric already, but for the rounding of a 6x6 product
            self._pc = (c[0][0], c[0][1], c[0][2], c[0][3], c[1][1], c[1][2], c[1][3], c[2][2], c[2][3], c[3][3])
            self._p6 = None

    def reset_pose(self, x: float, y: float, theta: float) -> None:
        """Put the walker at (x [m], y [m], theta [rad]): known exactly, distance 0; the bias estimate stays."""
        self.x, self.y, self.theta = float(x), float(y), math.remainder(float(theta), _TWO_PI)
        self._check_pose()
        self._terrain_at = (self.terrain, self.y, self.terrain.eval_scalar(self.y))
        self.z = self._terrain_at[2][0]
        self.distance = 0.0
        # the bias and the parameters' uncertainty (O12) stay
        if self._pc is not None:
            self._pc = (0.0,) * 9 + (self._pc[9],)
        else:
            p6 = np.zeros((6, 6))
            p6[3:, 3:] = self._p6[3:, 3:]  # type: ignore[index]
            self._p6 = p6

    def _check_pose(self) -> None:
        if not all(map(math.isfinite, (self.x, self.y, self.theta))):
            msg = f'odometry pose must be finite, got ({self.x!r}, {self.y!r}, {self.theta!r})'
            raise ParameterError(msg)

    # -- inputs -------------------------------------------------------------------------------------

    def add_gyro(self, t: float, rate: float) -> None:
        """A yaw-rate sample [rad/s] at time t [s] (body z, the imu's angular_velocity.z); non-finite: ignored."""
        if self.params.use_gyro and math.isfinite(t) and math.isfinite(rate):
            self._gyro.add(t, rate, self.params.gyro_max_age)

    def update(self, t: float, positions: Sequence[float] | None, speeds: Sequence[float]) -> bool:
        """One wheel sample at time t [s]: positions (phi_r, phi_l) [rad] or None, speeds (w_r, w_l) [rad/s].

        Returns whether the pose moved on (False for the first sample, a sample not newer than the
        last, and a skipped gap, O2); the speeds, positions and stamp are taken in every case.
        """
        p = self._params
        w = w_r, w_l = float(speeds[0]), float(speeds[1])
        phi = (float(positions[0]), float(positions[1])) if positions is not None and len(positions) >= 2 else None
        if phi is not None and not (math.isfinite(phi[0]) and math.isfinite(phi[1])):
            phi = None
        dt = t - self.stamp
        if (odometry_kernel.compiled is not None and phi is not None and self._phi is not None
                and 0.0 < dt <= p.max_gap and self._pc is not None and self._update_compiled(t, dt, phi, w)):
            return True
        moved = False
        if math.isfinite(dt) and dt > 0.0:
            inc = self._increments(dt, phi, w)
            if inc is not None:
                self._step(t, dt, inc[0], inc[1], w, still=inc[2])
                moved = True
            if dt <= p.max_gap:  # no derivative across a gap
                v = 0.5 * p.wheel_radius * (w_r + w_l)
                k = dt / (p.accel_filter + dt) if p.accel_filter > 0 else 1.0
                self.v_dot += k * ((v - self.v) / dt - self.v_dot)
        elif math.isfinite(dt):
            return False  # not newer: nothing changes
        elif phi is not None:  # the first sample: the sub-count estimate starts at the positions
            self._phi_u[:] = self._phi_hat[:] = phi
        self._set_rates(t, dt, w_r, w_l)
        if phi is not None:
            self.positions = phi
        self._phi = phi
        self.wheel_speeds = w
        self.stamp = t
        if not moved:
            self._gam_prev, self._gam_segment = self._gamma(t), self._gyro.segment
        return moved

    def _update_compiled(self, t: float, dt: float, phi: tuple[float, float], w: tuple[float, float]) -> bool:
        """The update by odometry_kernel.sample (the same floats) where it applies; False: it did not, nothing changed.

        The common sample: positions now and before, 0 < dt <= max_gap [s], the 4x4 P, a SigmoidSlope.
        The gyro's increment (O4) and its newest rate are read here, the rest is the kernel's.
        """
        terrain = self.terrain
        if self._k_terrain is not terrain:
            self._k_terrain = terrain
            self._k_consts = odometry_kernel.constants(self._params, (
                self._v_q, self._heading_var, self._position_var, self._gyro_var, self._bias_walk_var,
                self._turn_rate_var), terrain)
        consts = self._k_consts
        if consts is None:
            return False
        gyro = self._gyro
        segment = gyro.segment
        gam = self._gamma(t)  # Gam(t) (O4), and the newest rate (O11), if the gyro is usable (fresh)
        rate = gyro.samples[-1][1] if gam is not None else math.nan
        gam_prev = self._gam_prev
        has_g = (gam is not None and gam_prev is not None and self._gam_segment == segment
                 and gyro.start <= self.stamp + 1e-9)  # as _step
        prev: tuple[float, float] = self._phi  # type: ignore[assignment] - not None here
        w0, hat, unwrapped = self.wheel_speeds, self._phi_hat, self._phi_u
        res = odometry_kernel.compiled(
            consts, t, dt, phi[0], phi[1], w[0], w[1], prev[0], prev[1], w0[0], w0[1], hat[0], hat[1],
            unwrapped[0], unwrapped[1], self.stamp, self._still_since, self.x, self.y, self.theta, self.bias,
            self._win_w, self._win_g, self._win_var, self._pc, self.v, self.v_dot, self.distance,
            has_g, gam - gam_prev if has_g else 0.0, rate)  # type: ignore[operator]
        if not res[0]:
            return False  # where the Python path raises (or may): it runs
        (_, self.x, y_at, zupt, y, self.theta, self.z, z1, z2, z3, self.distance, self.bias, self._win_w, self._win_g,
         self._win_var, self._pc, self._still_since, self._gain, hat[0], hat[1], unwrapped[0], unwrapped[1], jumps,
         refused, self.v, self.omega, self._var_omega, self.v_dot) = res
        self.y = y if zupt else y_at
        self._terrain_at = (terrain, y_at, (self.z, z1, z2, z3))
        if jumps:
            self.jumps += jumps
            self.speed_intervals += jumps
        if refused:
            self.zupt_refused += refused
        self._gam_prev, self._gam_segment = gam, segment
        self._gyro_used = has_g
        self.positions = self._phi = phi
        self.wheel_speeds = w
        self.stamp = t
        return True

    # -- the equations ------------------------------------------------------------------------------

    def _increments(self, dt: float, phi: tuple[float, float] | None,
                    w: tuple[float, float]) -> tuple[float, float, bool] | None:
        """(dphi_r, dphi_l) [rad] of the interval by (O1)-(O2) and whether the counts stood, or None to skip it."""
        p = self._params
        prev, w0 = self._phi, self.wheel_speeds
        hat, unwrapped = self._phi_hat, self._phi_u
        if dt > p.max_gap:
            if phi is None or prev is None:
                return None
            d = (phi[0] - prev[0], phi[1] - prev[1])
            if max(abs(d[0]), abs(d[1])) > p.max_wheel_speed * dt:
                self.jumps += 1
                return None
            for i in (0, 1):
                unwrapped[i] += d[i]
                hat[i] = unwrapped[i]
            return d[0], d[1], False
        pred = (0.5 * (w[0] + w0[0]) * dt, 0.5 * (w[1] + w0[1]) * dt)
        if phi is None or prev is None:
            self.speed_intervals += 1
            if phi is not None:  # positions (again): the sub-count estimate starts from them
                unwrapped[:] = hat[:] = phi
            return pred[0], pred[1], phi is None
        # (O1) unwrapped increments, (O2) plausibility, the sub-count estimate: one wheel at a time
        slack = 0.5 * dt + p.stamp_slack
        half = 0.5 * p.resolution
        d_r = phi[0] - prev[0]
        turns = round((d_r - pred[0]) / _TWO_PI)
        if turns:
            d_r -= _TWO_PI * turns
        d_l = phi[1] - prev[1]
        turns = round((d_l - pred[1]) / _TWO_PI)
        if turns:
            d_l -= _TWO_PI * turns
        still = abs(d_r) <= half and abs(d_l) <= half
        a, b = abs(w[0]), abs(w0[0])
        inc_r = self._wheel_increment(0, d_r, pred[0], (b if b > a else a) * slack + p.position_tolerance)
        a, b = abs(w[1]), abs(w0[1])
        inc_l = self._wheel_increment(1, d_l, pred[1], (b if b > a else a) * slack + p.position_tolerance)
        return inc_r, inc_l, still

    def _wheel_increment(self, i: int, d: float, pred: float, allowed: float) -> float:
        """(O1)-(O2) of wheel ``i``: the increment [rad] of phi_hat_i from the unwrapped change ``d`` [rad].

        ``pred`` [rad] is the speeds' trapezoid, ``allowed`` [rad] the plausibility bound of (O2).
        """
        hat, unwrapped = self._phi_hat, self._phi_u
        inc, hat[i], unwrapped[i], jumped = _wheel_step(d, pred, allowed, hat[i], unwrapped[i], self._params.resolution)
        if jumped:
            self.jumps += 1
            self.speed_intervals += 1
        return inc

    def _gamma(self, t: float) -> float | None:
        """Gam(t) [rad] if the gyro is usable at t (fresh, its segment begun), else None."""
        g = self._gyro
        samples = g.samples
        p = self._params
        if not (p.use_gyro and samples):
            return None
        t_n, w_n, gam_n = samples[-1]
        if t - t_n > p.gyro_max_age:
            return None
        if t >= t_n:
            return gam_n + w_n * (t - t_n)  # held after the newest: _Gyro.integral's first case
        return g.integral(t)

    def _step(self, t: float, dt: float, d_r: float, d_l: float, w: tuple[float, float], *, still: bool) -> None:
        """One interval of (O3)-(O10) [s, rad]: the pose, its covariance, the disagreement window.

        Every sample runs this: the parameters' squares come from :attr:`params` (computed once),
        the 4x4 P is propagated in floats (:func:`_propagated`), the terrain where the last interval
        ended is not evaluated again, and the arithmetic is that of the equations in their order
        (the same floats as evaluating them as written).
        """
        p = self._params
        r, b = p.wheel_radius, p.half_track
        ds = 0.5 * r * (d_r + d_l)
        dth_w = 0.5 * r * (d_r - d_l) / b
        # (O4): the gyro over (t_{k-1}, t_k], if its segment covers it
        gyro = self._gyro
        segment = gyro.segment
        gam = self._gamma(t)
        g_inc: float | None = None
        if (gam is not None and self._gam_prev is not None and self._gam_segment == segment
                and gyro.start <= self.stamp + 1e-9):
            g_inc = gam - self._gam_prev
        self._gam_prev, self._gam_segment = gam, segment
        still_speed = p.standstill_speed
        w0 = self.wheel_speeds
        standing = (still and max(abs(w[0]), abs(w[1])) < still_speed
                    and max(abs(w0[0]), abs(w0[1])) < still_speed)
        if not standing:
            self._still_since = math.inf
        elif self._still_since == math.inf:
            self._still_since = self.stamp
        # a wheel slower than a count per sample reads still: only a standstill that lasts is one
        standstill = standing and t - self._still_since >= p.standstill_time - 1e-9
        # (O5)
        v_q = self._v_q
        v_w = self._heading_var * abs(ds) + (p.track_stddev * dth_w) ** 2 + v_q
        sg2 = self._gyro_var
        pc = self._pc
        v_th = 0.0
        if g_inc is None:
            k_gain, g, dg_db = 1.0, dth_w, 0.0
        else:
            g, dg_db = g_inc - self.bias * dt, -dt
            v_g = sg2 * dt + self._bias_var() * dt * dt
            k_gain = 1.0 if standstill else (v_g / (v_g + v_w) if v_g + v_w > 0.0 else 0.5)
            # (O10): the disagreement window, and its excess in V_th
            decay = math.exp(-dt / p.disagreement_window)
            self._win_w = decay * self._win_w + dth_w
            self._win_g = decay * self._win_g + g
            self._win_var = decay * decay * self._win_var + v_w + v_g
            v_th = self._excess() * p.disagreement_window * dt
        self._gain = k_gain
        self._gyro_used = g_inc is not None
        # (O6), (O7) and the entries of the Jacobians of (O8)
        terrain, y = self.terrain, self.y
        at = self._terrain_at  # the terrain where the last interval ended: here, unless y or the terrain changed
        here = at[2] if at[0] is terrain and at[1] is y else terrain.eval_scalar(y)
        x, y, theta, f02, f12, f23, f11, g00, g10 = _motion_terms(self.x, y, self.theta, ds, dth_w, g, dg_db, k_gain,
                                                                  terrain, here)
        self.x, self.y = x, y
        self.theta = math.remainder(theta, _TWO_PI)
        at = terrain.eval_scalar(y)
        self._terrain_at = (terrain, y, at)
        self.z = at[0]
        self.distance += abs(ds)
        v_th = (1.0 - k_gain) ** 2 * sg2 * dt + k_gain ** 2 * (v_w - v_q) + v_th
        v_s = self._position_var * abs(ds)
        if pc is None:
            self._propagate_consider(ds, dth_w, k_gain, dt, (v_s, v_th), (f02, f12, f23, f11, g00, g10))
        else:
            self._pc = _propagated(pc, f02, f12, f23, f11, g00, g10, v_s, v_th, self._bias_walk_var * dt)
        if standstill and g_inc is not None:
            self._zero_velocity_update(g_inc / dt, sg2 / dt)

    def _propagate_consider(self, ds: float, dth_w: float, k_gain: float, dt: float, noise: tuple[float, float],
                            jac: Sequence[float]) -> None:
        """(O8) with the consider states e_r, e_b of (O12) on the 6x6 P; ``noise`` (V_s, V_th) [m^2, rad^2]."""
        p = self._params
        r, b = p.wheel_radius, p.half_track
        f, gm = _jacobians(*jac)
        f6 = np.eye(6)
        f6[:4, :4] = f
        f6[:4, 4] = gm[:, 0] * (ds / r) + gm[:, 1] * (k_gain * dth_w / r)
        f6[:4, 5] = gm[:, 1] * (-k_gain * dth_w / b)
        g6 = np.zeros((6, 2))
        g6[:4] = gm
        # F P F^T + G diag(V_s, V_th) G^T (.dot: the same products as @, with less dispatch)
        pm = f6.dot(self._p6).dot(f6.T) + (g6 * np.array(noise)).dot(g6.T)
        pm[3, 3] += self._bias_walk_var * dt
        self._p6 = pm

    def _zero_velocity_update(self, z: float, var: float) -> None:
        """(O9): the gyro's reading z [rad/s] at a standstill measures its bias (variance var [(rad/s)^2])."""
        s = self._bias_var() + var
        innovation = z - self.bias
        if not s > 0.0 or innovation * innovation > _GATE * _GATE * s:
            self.zupt_refused += s > 0.0  # beyond 3 sigma: not standing after all, or a gyro glitch
            return
        if self._pc is None:
            pm = self._p6
            assert pm is not None
            k = pm[:, 3] / s
            k_x, k_y, k_th, k_b = k[:4].tolist()  # floats: the pose and the bias stay Python floats
            pm = pm - np.outer(k, pm[3, :])
            self._p6 = 0.5 * (pm + pm.T)
        else:
            # P <- P - k P[b, :], symmetrised: the floats of the 6x6 path's array operations
            p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = self._pc
            k_x, k_y, k_th, k_b = p03 / s, p13 / s, p23 / s, p33 / s
            self._pc = (p00 - k_x * p03, 0.5 * ((p01 - k_x * p13) + (p01 - k_y * p03)),
                        0.5 * ((p02 - k_x * p23) + (p02 - k_th * p03)), 0.5 * ((p03 - k_x * p33) + (p03 - k_b * p03)),
                        p11 - k_y * p13, 0.5 * ((p12 - k_y * p23) + (p12 - k_th * p13)),
                        0.5 * ((p13 - k_y * p33) + (p13 - k_b * p13)), p22 - k_th * p23,
                        0.5 * ((p23 - k_th * p33) + (p23 - k_b * p23)), p33 - k_b * p33)
        self.x += k_x * innovation
        self.y += k_y * innovation
        self.theta = math.remainder(self.theta + k_th * innovation, _TWO_PI)
        self.bias += k_b * innovation

    def _set_rates(self, t: float, dt: float, w_r: float, w_l: float) -> None:
        """(O11): v [m/s] and omega [rad/s] of the sample, and omega's variance."""
        p = self._params
        r, b = p.wheel_radius, p.half_track
        self.v = 0.5 * r * (w_r + w_l)
        omega_w = 0.5 * r * (w_r - w_l) / b
        var_w = self._turn_rate_var
        samples = self._gyro.samples
        latest = samples[-1] if samples else None
        if latest is None or not p.use_gyro or t - latest[0] > p.gyro_max_age:
            self.omega, self._var_omega = omega_w, var_w
            return
        interval = dt if math.isfinite(dt) and dt > 0.0 else 0.005
        var_g = self._gyro_var / interval + self._bias_var()
        omega_g = latest[1] - self.bias
        if var_w + var_g <= 0.0:
            self.omega, self._var_omega = 0.5 * (omega_w + omega_g), 0.0
            return
        k = var_g / (var_w + var_g)
        self.omega = omega_g + k * (omega_w - omega_g)
        self._var_omega = var_w * var_g / (var_w + var_g)

    # -- outputs ------------------------------------------------------------------------------------

    def disagreement_rate(self) -> float:
        """delta_f of (O10) [rad/s]: the windowed wheel-minus-gyro heading rate."""
        return (self._win_w - self._win_g) / self.params.disagreement_window

    def expected_disagreement(self) -> float:
        """The standard deviation [rad/s] of delta_f that the noise model (O5) explains, sqrt(E) of (O10)."""
        return math.sqrt(max(self._win_var, 0.0)) / self.params.disagreement_window

    def _excess(self) -> float:
        """delta_x^2 of (O10) [(rad/s)^2]: the squared disagreement beyond the model, past a 3-sigma gate."""
        rate2 = self.disagreement_rate() ** 2
        expected2 = self.expected_disagreement() ** 2
        return rate2 - expected2 if rate2 > _GATE * _GATE * expected2 else 0.0

    def disagreement(self) -> Disagreement:
        """The wheel/gyro comparison of (O10) and the estimator's counts."""
        ratio = self._win_w / self._win_g if abs(self._win_g) >= _MIN_RATIO_TURN else math.nan
        return Disagreement(self.disagreement_rate(), self.expected_disagreement(), ratio, self._gyro_used,
                            self.bias, math.sqrt(max(self._bias_var(), 0.0)), self.jumps, self.speed_intervals)

    @property
    def gain(self) -> float:
        """K of (O6) in the last interval [1]: 1 = the wheels alone, 0 = the gyro alone."""
        return self._gain

    def pose_covariance(self) -> np.ndarray:
        """The 3x3 covariance of (x [m], y [m], theta [rad]), symmetric (a copy)."""
        if self._pc is None:
            c = self._p6[:3, :3]  # type: ignore[index]
            return 0.5 * (c + c.T)  # a new array
        p00, p01, p02, _, p11, p12, _, p22, _, _ = self._pc
        return np.array(((p00, p01, p02), (p01, p11, p12), (p02, p12, p22)))

    def pose_covariance_upper(self) -> tuple[float, float, float, float, float, float]:
        """:meth:`pose_covariance`'s upper triangle as floats (the same numbers): xx, xy, x th, yy, y th, th th."""
        if self._pc is None:
            c = self.pose_covariance().tolist()
            return c[0][0], c[0][1], c[0][2], c[1][1], c[1][2], c[2][2]
        p00, p01, p02, _, p11, p12, _, p22, _, _ = self._pc
        return p00, p01, p02, p11, p12, p22

    def twist_variances(self, speed_stddev: float) -> tuple[float, float]:
        """Variances of v [(m/s)^2] (the drives' speed noise ``speed_stddev`` [m/s]) and omega [(rad/s)^2]."""
        return speed_stddev ** 2, self._var_omega
