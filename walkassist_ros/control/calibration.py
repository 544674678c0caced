"""Odometry calibration: the wheel radius r and half track b from wheel turns and a known motion.

The odometry (control/odometry.py, O3) turns the wheels' increments into motion with the
model's r and b; worn tyres (r a few per cent smaller) or a track measured between the wrong
points (b) make it walk the walker where it is not (issue 14: 5 % in r, 0.2-0.7 m at the end
of a 9 m route). In the spirit of Borenstein and Feng's UMBmark, a calibration session is a
motion whose true course is known, a straight run and turns on the spot measured on a marked
floor, or any walk beside a motion-capture system (or, in the simulator, the plant's true
pose): the wheel turns say how far and how much the wheels think the walker went, the
ground truth how far and how much it did, and least squares finds the r and b that make them
agree. The two estimates are linear and apart:

(C1) wheel sums and differences over an interval [rad]: u = (dphi_r + dphi_l) / 2,
     w = (dphi_r - dphi_l) / 2 (dphi_i the unwrapped increments of the wheel positions).
(C2) the measurement model, (O3) with the true r and b:
     distance ds = r u [m], heading change dtheta = (r / b) w = c w [rad], c = r / b [1].
(C3) the distance the ground truth gives over an interval, from the chord |dp| [m] between
     its positions (3-D: on a slope the wheels roll along the surface) and its heading change
     dtheta: ds = sign(dp . h_m) |dp| (dtheta / 2) / sin(dtheta / 2), h_m the heading at the
     interval's middle (the arc of constant curvature through the chord; 1 for a straight run).
(C4) least squares, each equation weighted alike: r^ = sum(u ds) / sum(u^2),
     c^ = sum(w dtheta) / sum(w^2), b^ = r^ / c^.
(C5) the remaining uncertainty from the residuals e_d = ds - r^ u, e_t = dtheta - c^ w:
     s_d^2 = max(sum(e_d^2) / (n_d - 1), sigma_d^2), var(r^) = s_d^2 / sum(u^2), and so for c^ with
     s_t^2 = max(sum(e_t^2) / (n_t - 1), sigma_t^2), var(c^) = s_t^2 / sum(w^2); sigma_d [m] and
     sigma_t [rad] the measurement's own standard deviation per equation (a tape's, a mocap's;
     0: the residuals alone), which stands in for the residuals where there is one equation only.
     b^ = r^ / c^ to first order: var(b^) = b^2 (var(r^) / r^2 + var(c^) / c^2).

Observability: r needs distance (sum |ds| >= min_distance), b needs turning (sum |dtheta| >=
min_turn: straight runs say nothing about b, and a session without turns is refused rather
than answered with a wild b); an estimate whose relative uncertainty exceeds
max_relative_std, that lies more than max_deviation from the model's value, or whose sign
is wrong (the wheels turn against the measured motion: swapped wheels, another session's
ground truth) is refused with the reason. No rclpy here: walkassist_ros/session/calibrate.py reads the
sessions from bags, the CLI (``walkassist calibrate``) writes the parameter file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from walkassist_ros.control.errors import CalibrationError
from walkassist_ros.control.params import BOUNDS

__all__ = ['Calibration', 'Equations', 'calibrate', 'interval_equations', 'pose_equations', 'track_equations',
           'unwrap_positions']

FloatArray = npt.NDArray[np.float64]

_TWO_PI = 2.0 * math.pi


def _empty() -> FloatArray:
    return np.zeros(0)


@dataclass(frozen=True)
class Equations:
    """The equations (C2) of sessions: distance rows (u [rad], ds [m]) and turn rows (w [rad], dtheta [rad]).

    ``distance_std`` [m] and ``turn_std`` [rad]: sigma_d, sigma_t of (C5), the measurement's own
    standard deviation per row (0: unknown, the residuals alone).
    """

    u: FloatArray = field(default_factory=_empty)
    ds: FloatArray = field(default_factory=_empty)
    w: FloatArray = field(default_factory=_empty)
    dtheta: FloatArray = field(default_factory=_empty)
    distance_std: float = 0.0
    turn_std: float = 0.0

    def __add__(self, other: Equations) -> Equations:
        """Both sessions' rows; the larger measurement standard deviation of the two."""
        return Equations(np.concatenate([self.u, other.u]), np.concatenate([self.ds, other.ds]),
                         np.concatenate([self.w, other.w]), np.concatenate([self.dtheta, other.dtheta]),
                         max(self.distance_std, other.distance_std), max(self.turn_std, other.turn_std))


@dataclass(frozen=True, slots=True)
class Calibration:
    """The estimate (C4) and its standard deviations (C5); lengths in m, angles in rad."""

    wheel_radius: float
    half_track: float
    wheel_radius_std: float
    half_track_std: float
    #: c = r / b [1] and its standard deviation.
    turn_scale: float
    turn_scale_std: float
    #: The model's values the estimate was checked against [m].
    model_wheel_radius: float
    model_half_track: float
    #: Rows used, the ground truth's total distance [m] and turn [rad], the residuals' rms [m, rad].
    distance_rows: int
    turn_rows: int
    distance: float
    turn: float
    distance_rms: float
    turn_rms: float

    def summary(self) -> dict[str, float | int]:
        """The JSON-ready figures, with the relative changes from the model [1]."""
        return {
            'wheel_radius': self.wheel_radius, 'wheel_radius_std': self.wheel_radius_std,
            'half_track': self.half_track, 'half_track_std': self.half_track_std,
            'wheel_radius_change': self.wheel_radius / self.model_wheel_radius - 1.0,
            'half_track_change': self.half_track / self.model_half_track - 1.0,
            'distance_rows': self.distance_rows, 'turn_rows': self.turn_rows, 'distance': self.distance,
            'turn': self.turn, 'distance_rms': self.distance_rms, 'turn_rms': self.turn_rms,
        }


def unwrap_positions(t: FloatArray, phi: FloatArray, speed: FloatArray | None = None) -> FloatArray:
    """Wheel positions [rad] at times t [s] unwrapped as (O1) does: against the speeds' trapezoid [rad/s] if given.

    A drive that wraps its angle at 2 pi and one that does not give the same positions; without
    speeds the increments are taken within (-pi, pi] (numpy's unwrap).
    """
    phi = np.asarray(phi, dtype=float)
    if len(phi) < 2:
        return phi.copy()
    d = np.diff(phi)
    if speed is not None:
        pred = 0.5 * (speed[1:] + speed[:-1]) * np.diff(t)
        d = d - _TWO_PI * np.round((d - pred) / _TWO_PI)
    else:
        d = np.remainder(d + math.pi, _TWO_PI) - math.pi
    return np.concatenate([[phi[0]], phi[0] + np.cumsum(d)])


def _wrap(a: FloatArray) -> FloatArray:
    return np.remainder(np.asarray(a) + math.pi, _TWO_PI) - math.pi


def _arc(chord: FloatArray, dtheta: FloatArray) -> FloatArray:
    """(C3): the arc length [m] of constant curvature through a chord [m] that turns dtheta [rad]."""
    half = 0.5 * np.abs(dtheta)
    ratio = np.ones_like(half)
    turning = half > 1e-9
    ratio[turning] = half[turning] / np.sin(half[turning])
    return chord * ratio


def interval_equations(phi_r: FloatArray, phi_l: FloatArray, x: FloatArray, y: FloatArray, z: FloatArray,
                       theta: FloatArray, *, distance_std: float = 0.0, turn_std: float = 0.0) -> Equations:
    """The rows (C1)-(C3) of consecutive samples of a ground-truth track and the wheel positions at its stamps.

    ``phi_r``, ``phi_l`` [rad] unwrapped (:func:`unwrap_positions`) and sampled at the ground
    truth's times; x, y, z [m] and theta [rad] the true pose. Each interval between consecutive
    samples gives one distance row and one turn row; pick the samples (every 0.5 s, say) so that
    an interval is long beside the ground truth's noise and short beside a turn of pi.
    """
    arrays = [np.asarray(a, dtype=float) for a in (phi_r, phi_l, x, y, z, theta)]
    n = len(arrays[0])
    if any(len(a) != n for a in arrays):
        msg = f'interval_equations: arrays of different lengths {[len(a) for a in arrays]}'
        raise CalibrationError(msg)
    phi_r, phi_l, x, y, z, theta = arrays
    if n < 2:
        return Equations(distance_std=distance_std, turn_std=turn_std)
    dr, dl = np.diff(phi_r), np.diff(phi_l)
    dtheta = _wrap(np.diff(theta))
    dx, dy, dz = np.diff(x), np.diff(y), np.diff(z)
    th_m = theta[:-1] + 0.5 * dtheta
    along = dx * np.cos(th_m) + dy * np.sin(th_m)
    chord = np.sqrt(dx * dx + dy * dy + dz * dz) * np.where(along < 0.0, -1.0, 1.0)
    return Equations(0.5 * (dr + dl), _arc(chord, dtheta), 0.5 * (dr - dl), dtheta, distance_std, turn_std)


def track_equations(wheel_t: FloatArray, phi_r: FloatArray, phi_l: FloatArray, truth_t: FloatArray,
                    x: FloatArray, y: FloatArray, z: FloatArray, theta: FloatArray, *, segment: float = 0.5,
                    speeds: tuple[FloatArray, FloatArray] | None = None, distance_std: float = 0.0,
                    turn_std: float = 0.0) -> Equations:
    """The rows of a recorded session: wheel positions at ``wheel_t`` [s], a ground-truth track at ``truth_t`` [s].

    The positions [rad] are unwrapped (against the wheel ``speeds`` [rad/s] where given) and
    interpolated linearly to the ground truth's stamps within the wheels' span; of those,
    samples at least ``segment`` [s] apart make the intervals of :func:`interval_equations`.
    """
    wheel_t, truth_t = np.asarray(wheel_t, dtype=float), np.asarray(truth_t, dtype=float)
    if not (math.isfinite(segment) and segment > 0.0):
        msg = f'the calibration segment must be a finite number > 0 s, got {segment!r}'
        raise CalibrationError(msg)
    order = np.argsort(wheel_t, kind='stable')
    wheel_t = wheel_t[order]
    sp = (None, None) if speeds is None else (np.asarray(speeds[0])[order], np.asarray(speeds[1])[order])
    ur = unwrap_positions(wheel_t, np.asarray(phi_r, dtype=float)[order], sp[0])
    ul = unwrap_positions(wheel_t, np.asarray(phi_l, dtype=float)[order], sp[1])
    t_order = np.argsort(truth_t, kind='stable')
    truth = [np.asarray(a, dtype=float)[t_order] for a in (x, y, z, theta)]
    truth_t = truth_t[t_order]
    if len(wheel_t) < 2 or len(truth_t) < 2:
        return Equations(distance_std=distance_std, turn_std=turn_std)
    inside = (truth_t >= wheel_t[0]) & (truth_t <= wheel_t[-1])
    picked: list[int] = []
    for k in np.flatnonzero(inside):
        if not picked or truth_t[k] - truth_t[picked[-1]] >= segment - 1e-9:
            picked.append(int(k))
    idx = np.asarray(picked, dtype=int)
    t = truth_t[idx]
    return interval_equations(np.interp(t, wheel_t, ur), np.interp(t, wheel_t, ul), *(a[idx] for a in truth),
                              distance_std=distance_std, turn_std=turn_std)


def pose_equations(phi_r: FloatArray, phi_l: FloatArray, start: tuple[float, float, float],
                   end: tuple[float, float, float], model_radius: float, model_half_track: float, *,
                   distance_std: float, turn_std: float, straight_ratio: float = 0.999) -> Equations:
    """The rows of a session whose start and end poses (x [m], y [m], theta [rad]) were measured (UMBmark).

    ``phi_r``, ``phi_l`` [rad] are the whole session's unwrapped wheel positions. The turn row
    compares the wheels' w with the measured heading change, the whole turns (2 pi k) taken from
    the model's c = r / b (a session may turn on the spot several times). The distance row
    compares u with the measured chord, corrected (C3) by the shape of the course as the wheels
    saw it: rho = |sum ds_k e^(i theta_k)| / sum |ds_k| with the model's r and b; it is used only
    where the course is a straight run (rho >= ``straight_ratio`` and at least 0.5 m), where
    the chord is the distance whatever r and b. ``distance_std`` [m], ``turn_std`` [rad]: the
    standard deviations of the measured distance and heading change (both ends' measurement).
    """
    phi_r, phi_l = np.asarray(phi_r, dtype=float), np.asarray(phi_l, dtype=float)
    if len(phi_r) < 2 or len(phi_r) != len(phi_l):
        msg = f'a session needs at least two wheel samples of both wheels, got {len(phi_r)} and {len(phi_l)}'
        raise CalibrationError(msg)
    c0 = model_radius / model_half_track
    w_total = 0.5 * ((phi_r[-1] - phi_r[0]) - (phi_l[-1] - phi_l[0]))
    measured = math.remainder(end[2] - start[2], _TWO_PI)
    turns = round((c0 * w_total - measured) / _TWO_PI)
    dtheta = measured + _TWO_PI * turns
    rows_u, rows_ds = [], []
    du = 0.5 * (np.diff(phi_r) + np.diff(phi_l))
    heading = start[2] + c0 * 0.5 * np.cumsum(np.diff(phi_r) - np.diff(phi_l))
    travelled = float(np.sum(np.abs(du))) * model_radius
    if travelled >= 0.5:
        rho = abs(np.sum(du * np.exp(1j * heading))) * model_radius / travelled
        if rho >= straight_ratio:
            chord = math.hypot(end[0] - start[0], end[1] - start[1])
            u_total = float(np.sum(du))
            rows_u.append(u_total)
            rows_ds.append(math.copysign(chord / rho, u_total))
    return Equations(np.asarray(rows_u, dtype=float), np.asarray(rows_ds, dtype=float), np.asarray([w_total]),
                     np.asarray([dtheta]), distance_std, turn_std)


def _fit(a: FloatArray, y: FloatArray, floor: float, what: str) -> tuple[float, float, float]:
    """(C4)-(C5) for y = k a: k^, its standard deviation and the residuals' rms."""
    saa = float(np.dot(a, a))
    k = float(np.dot(a, y)) / saa
    e = y - k * a
    n = len(a)
    rms = math.sqrt(float(np.dot(e, e)) / n)
    if n >= 2:
        s2 = max(float(np.dot(e, e)) / (n - 1), floor * floor)
    elif floor > 0.0:
        s2 = floor * floor
    else:
        msg = (f"one {what} measurement and no uncertainty for it: give the measurement's standard deviation "
               '(walkassist calibrate --pose-std), or more sessions')
        raise CalibrationError(msg)
    return k, math.sqrt(s2 / saa), rms


def calibrate(eqs: Equations, model_radius: float, model_half_track: float, *, min_distance: float = 1.0,
              min_turn: float = 1.0, max_relative_std: float = 0.02, max_deviation: float = 0.3) -> Calibration:
    """r, b and their standard deviations from ``eqs`` by (C4)-(C5), checked (module docstring).

    ``model_radius`` and ``model_half_track`` [m] are the model's values (the parameter file's);
    ``min_distance`` [m] and ``min_turn`` [rad] the least ground-truth distance and turn;
    ``max_relative_std`` [1] the largest relative standard deviation accepted, ``max_deviation``
    [1] the largest relative change from the model. Raises CalibrationError with the reason.
    """
    finite = all(np.all(np.isfinite(a)) for a in (eqs.u, eqs.ds, eqs.w, eqs.dtheta))
    if not finite:
        msg = 'the sessions hold non-finite wheel positions or ground truth'
        raise CalibrationError(msg)
    distance = float(np.sum(np.abs(eqs.ds)))
    turn = float(np.sum(np.abs(eqs.dtheta)))
    if len(eqs.u) == 0 or distance < min_distance or float(np.dot(eqs.u, eqs.u)) == 0.0:
        msg = (f'the sessions travel {distance:.3g} m; the wheel radius needs at least {min_distance:g} m of '
               'walking with a known distance (a straight run between two marks: docs/calibration.md)')
        raise CalibrationError(msg)
    if len(eqs.w) == 0 or turn < min_turn or float(np.dot(eqs.w, eqs.w)) == 0.0:
        msg = (f'the sessions turn {turn:.3g} rad in total; the half track needs at least {min_turn:g} rad of '
               'turning with a known heading (turns on the spot or curves): straight runs say nothing about it')
        raise CalibrationError(msg)
    r, r_std, d_rms = _fit(eqs.u, eqs.ds, eqs.distance_std, 'distance')
    c, c_std, t_rms = _fit(eqs.w, eqs.dtheta, eqs.turn_std, 'heading')
    if r <= 0.0:
        msg = (f'the wheels roll against the measured motion (wheel radius estimate {r:.4g} m): wheel positions '
               'of the opposite sign, or a ground truth of another session')
        raise CalibrationError(msg)
    if c <= 0.0:
        msg = (f'the wheels turn against the measured heading (r / b estimate {c:.4g}): wheel_right and '
               'wheel_left swapped, or a ground truth of another session')
        raise CalibrationError(msg)
    b = r / c
    b_std = b * math.sqrt((r_std / r) ** 2 + (c_std / c) ** 2)
    for name, value, std, model in (('wheel radius', r, r_std, model_radius),
                                    ('half track', b, b_std, model_half_track)):
        if std / value > max_relative_std:
            msg = (f'the {name} is not observable from these sessions: estimate {value:.4g} m +- {std:.2g} m '
                   f'({100 * std / value:.2g} %, more than {100 * max_relative_std:g} %); the wheels and the '
                   f'ground truth disagree (residual rms {d_rms:.3g} m, {t_rms:.3g} rad: slip, unsynchronised '
                   'clocks, a ground truth of another session) or the sessions are too short')
            raise CalibrationError(msg)
        if abs(value / model - 1.0) > max_deviation:
            msg = (f"the {name} estimate {value:.4g} m is {100 * (value / model - 1.0):+.3g} % from the model's "
                   f'{model:.4g} m (more than {100 * max_deviation:g} %): the wheel positions and the ground truth '
                   'do not belong together (units, joint order, another session), or the model is wrong')
            raise CalibrationError(msg)
    for key, value in (('robot.wheel_radius', r), ('robot.half_track', b)):
        if not BOUNDS[key].contains(value):
            msg = f'the estimate of {key}, {value:.6g} m, lies outside its bounds {BOUNDS[key]}'
            raise CalibrationError(msg)
    return Calibration(r, b, r_std, b_std, c, c_std, model_radius, model_half_track, len(eqs.u), len(eqs.w),
                       distance, turn, d_rms, t_rms)
