"""A simulated calibration session: the walker pushed along a straight run and turned on the spot.

The route is that of the calibration procedure on a real walker (docs/calibration.md), in
the spirit of UMBmark: from rest, ``laps`` times: a straight run of ``length`` [m], a turn on
the spot of ``turn`` [rad] (an about-turn: pi), the run back, the turn back, with a pause
[s] between legs (the walker stands: the gyro's bias can be learnt, the ends can be
measured). Speed and turn rate follow trapezoids (``speed`` [m/s], ``turn_rate`` [rad/s],
ramps of ``accel`` [m/s^2] and ``turn_accel`` [rad/s^2]) on a flat floor.

The walker is the plant's robot (``plant``: its wheel radius r_true and half track b_true,
e.g. 1.05 and 1.03 times the model's): the course is integrated kinematically (the user
pushes and turns it as told; straight legs do not turn, turns do not move the centre, so
the midpoint rule is exact), the wheels turn phi_i = (s +- b_true (theta - theta_0)) /
r_true [rad] as :meth:`~walkassist_ros.sim.plant.Plant.wheel_angles` has them, read at
``rate`` [Hz] by encoders of ``encoder_counts`` counts per revolution (the count's floor),
and the true pose is sampled every ``truth_every``-th wheel sample (mock_hardware's
``ground_truth``: 40 Hz) with optional white noise of ``truth_noise`` [m] per coordinate and
``truth_heading_noise`` [rad] (a motion-capture system's). Times are integer nanoseconds
from ``start_ns``. :func:`walkassist_ros.session.calibrate.write_session` records it as a bag of
``wheel_states`` and ``ground_truth``, as ``walkassist record`` would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import RobotParams
from walkassist_ros.sim.sensors import Encoder

__all__ = ['CalibrationRoute', 'Session', 'simulate_session']

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CalibrationRoute:
    """The course and sensors of a simulated calibration session (see the module docstring; SI units)."""

    length: float = 5.0
    turn: float = math.pi
    laps: int = 1
    speed: float = 0.4
    turn_rate: float = 0.5
    accel: float = 0.5
    turn_accel: float = 1.0
    pause: float = 1.0
    rate: float = 200.0
    truth_every: int = 5
    encoder_counts: int = 4096
    truth_noise: float = 0.0
    truth_heading_noise: float = 0.0
    seed: int = 0
    start: tuple[float, float, float] = (0.0, 0.0, math.pi / 2)
    start_ns: int = 1_000_000_000

    def __post_init__(self) -> None:
        """Validate: lengths, speeds and rates finite and positive, counts and noises >= 0."""
        for name in ('speed', 'turn_rate', 'accel', 'turn_accel', 'rate'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f'calibration route {name} must be a finite number > 0, got {value!r}'
                raise ParameterError(msg)
        for name in ('length', 'turn', 'pause', 'truth_noise', 'truth_heading_noise'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f'calibration route {name} must be a finite number >= 0, got {value!r}'
                raise ParameterError(msg)
        for name in ('laps', 'truth_every', 'encoder_counts', 'seed', 'start_ns'):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= (1 if name in ('laps', 'truth_every') else 0)):
                msg = f'calibration route {name} must be an integer >= {1 if name in ("laps", "truth_every") else 0}'
                msg += f', got {value!r}'
                raise ParameterError(msg)
        if not all(math.isfinite(v) for v in self.start):
            msg = f'calibration route start must be finite, got {self.start!r}'
            raise ParameterError(msg)


@dataclass(frozen=True)
class Session:
    """A simulated session: wheel samples (stamps [ns], positions [rad], speeds [rad/s]) and the true track."""

    wheel_ns: npt.NDArray[np.int64]
    #: Encoder positions (phi_r, phi_l) [rad], shape (n, 2), and the true wheel speeds [rad/s].
    positions: FloatArray
    speeds: FloatArray
    truth_ns: npt.NDArray[np.int64]
    #: The (noisy) ground truth x, y, z [m], theta [rad], shape (m, 4), and the true speeds v [m/s], omega [rad/s].
    truth: FloatArray
    truth_twist: FloatArray
    #: The plant's true wheel radius and half track [m].
    wheel_radius: float
    half_track: float


def _trapezoid(extent: float, peak: float, ramp: float) -> tuple[float, float, float]:
    """(duration [s], peak rate, ramp time [s]) of a trapezoid covering ``extent`` at ``peak`` with slope ``ramp``."""
    t_ramp = peak / ramp
    if extent <= peak * t_ramp:  # a triangle: the peak is never reached
        t_ramp = math.sqrt(extent / ramp)
        return 2.0 * t_ramp, ramp * t_ramp, t_ramp
    return extent / peak + t_ramp, peak, t_ramp


def _rate(t: float, duration: float, peak: float, t_ramp: float) -> float:
    if t <= 0.0 or t >= duration:
        return 0.0
    return peak * min(1.0, t / t_ramp, (duration - t) / t_ramp)


def _legs(route: CalibrationRoute) -> list[tuple[str, float, float, float, float]]:
    """(kind 'v' | 'w' | 'stop', duration [s], signed peak, ramp [s], start time [s]) of every leg."""
    legs: list[tuple[str, float, float, float, float]] = []
    t = 0.0

    def add(kind: str, extent: float, peak: float, ramp: float) -> None:
        nonlocal t
        if kind == 'stop' or extent == 0.0:
            legs.append(('stop', route.pause, 0.0, 1.0, t))
            t += route.pause
            return
        duration, top, t_ramp = _trapezoid(abs(extent), peak, ramp)
        legs.append((kind, duration, math.copysign(top, extent), t_ramp, t))
        t += duration

    add('stop', 0.0, 0.0, 1.0)
    for _ in range(route.laps):
        for sense in (1.0, -1.0):
            add('v', route.length, route.speed, route.accel)
            add('stop', 0.0, 0.0, 1.0)
            add('w', sense * route.turn, route.turn_rate, route.turn_accel)
            add('stop', 0.0, 0.0, 1.0)
    return legs


def simulate_session(plant: RobotParams, route: CalibrationRoute | None = None) -> Session:
    """The wheel samples and ground truth of ``route`` walked by the robot ``plant`` (see the module docstring)."""
    route = route or CalibrationRoute()
    legs = _legs(route)
    end = legs[-1][4] + legs[-1][1]
    dt = 1.0 / route.rate
    n = int(math.floor(end / dt + 1e-9)) + 1
    sub = 4  # integration steps per sample (exact for pure runs and turns; the ramps' ends need no more)
    h = dt / sub
    r, b = plant.wheel_radius, plant.half_track
    x, y, theta = route.start
    s = 0.0
    theta0 = theta
    enc = Encoder(route.encoder_counts)
    res = 2.0 * math.pi / route.encoder_counts if route.encoder_counts else 0.0
    rng = np.random.default_rng(route.seed)
    positions = np.zeros((n, 2))
    speeds = np.zeros((n, 2))
    truth_rows: list[tuple[float, float, float, float]] = []
    twist_rows: list[tuple[float, float]] = []
    truth_idx: list[int] = []
    leg = 0

    def rates(t: float) -> tuple[float, float]:
        nonlocal leg
        while leg + 1 < len(legs) and t >= legs[leg + 1][4]:
            leg += 1
        kind, duration, peak, ramp, t0 = legs[leg]
        value = _rate(t - t0, duration, peak, ramp) if kind != 'stop' else 0.0
        return (value, 0.0) if kind == 'v' else (0.0, value) if kind == 'w' else (0.0, 0.0)

    for k in range(n):
        t = k * dt
        if k:
            for j in range(sub):
                tm = t - dt + (j + 0.5) * h
                v, w = rates(tm)
                th_m = theta + 0.5 * w * h
                x += v * h * math.cos(th_m)
                y += v * h * math.sin(th_m)
                theta += w * h
                s += v * h
        v, w = rates(t)
        phi_r, phi_l = (s + b * (theta - theta0)) / r, (s - b * (theta - theta0)) / r
        if route.encoder_counts:
            phi_r, phi_l = enc.counts(phi_r) * res, enc.counts(phi_l) * res
        positions[k] = (phi_r, phi_l)
        speeds[k] = ((v + b * w) / r, (v - b * w) / r)
        if k % route.truth_every == 0:
            noise = rng.normal(0.0, 1.0, 3) if (route.truth_noise or route.truth_heading_noise) else np.zeros(3)
            truth_rows.append((x + route.truth_noise * noise[0], y + route.truth_noise * noise[1], 0.0,
                               theta + route.truth_heading_noise * noise[2]))
            twist_rows.append((v, w))
            truth_idx.append(k)
    step_ns = round(1e9 / route.rate)
    wheel_ns = route.start_ns + step_ns * np.arange(n, dtype=np.int64)
    return Session(wheel_ns, positions, speeds, wheel_ns[np.asarray(truth_idx, dtype=int)],
                   np.asarray(truth_rows, dtype=float), np.asarray(twist_rows, dtype=float), r, b)
