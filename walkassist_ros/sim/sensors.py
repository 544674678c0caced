"""Sensor models of the simulated walker: wheel encoders, handle force sensor, accelerometer, yaw-rate gyro."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.slope import specific_force

__all__ = ['Accelerometer', 'Encoder', 'ForceSensor', 'Gyro']


@dataclass(slots=True)
class Encoder:
    """A wheel encoder with ``counts_per_rev`` counts per wheel revolution (0: ideal).

    ``read(angle, t)`` gives the quantised angle [rad] and the speed [rad/s]
    from the count difference since the previous reading.
    """

    counts_per_rev: int = 0
    _last: tuple[float, int] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        """Validate."""
        if self.counts_per_rev < 0:
            msg = f'encoder counts_per_rev must be >= 0, got {self.counts_per_rev!r}'
            raise ParameterError(msg)

    def counts(self, angle: float) -> int:
        """Counts for a wheel angle [rad]."""
        return math.floor(angle / (2.0 * math.pi) * self.counts_per_rev)

    def read(self, angle: float, speed: float, t: float) -> tuple[float, float]:
        """Measured angle [rad] and speed [rad/s] at time t [s] for the true angle and speed."""
        if self.counts_per_rev == 0:
            return angle, speed
        c = self.counts(angle)
        res = 2.0 * math.pi / self.counts_per_rev
        last, self._last = self._last, (t, c)
        if last is None or t <= last[0]:
            return c * res, speed
        return c * res, (c - last[1]) * res / (t - last[0])


@dataclass(slots=True)
class ForceSensor:
    """The handle force sensor: F (1 + U(-noise, noise)) [N], drawn anew at each reading, seeded."""

    noise: float = 0.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Validate and seed."""
        if not (math.isfinite(self.noise) and 0.0 <= self.noise < 1.0):
            msg = f'force noise must be a fraction in [0, 1), got {self.noise!r}'
            raise ParameterError(msg)
        self._rng = np.random.default_rng(self.seed)

    def read(self, force: float) -> float:
        """Measured force [N] for the true force [N]."""
        if self.noise == 0.0:
            return force
        return force * (1.0 + self._rng.uniform(-self.noise, self.noise))


@dataclass(slots=True)
class Accelerometer:
    """A three-axis accelerometer in body axes with white noise of ``noise`` [m/s^2] per axis, seeded."""

    noise: float = 0.0
    gravity: float = 9.81
    seed: int = 1
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Validate and seed."""
        if not (math.isfinite(self.noise) and self.noise >= 0.0):
            msg = f'accelerometer noise must be >= 0, got {self.noise!r}'
            raise ParameterError(msg)
        self._rng = np.random.default_rng(self.seed)

    def read(self, alpha: float, theta: float, v_dot: float, v: float, omega: float) -> tuple[float, float, float]:
        """Specific force (fx, fy, fz) [m/s^2] for slope alpha [rad], heading theta [rad] and the motion."""
        f = specific_force(alpha, theta, v_dot, v, omega, self.gravity)
        if self.noise == 0.0:
            return f
        n = self._rng.normal(0.0, self.noise, 3)
        return f[0] + n[0], f[1] + n[1], f[2] + n[2]


@dataclass(slots=True)
class Gyro:
    """A three-axis rate gyro in body axes: the true rates + ``bias`` [rad/s] (yaw only) + white noise.

    ``noise`` [rad/s] is the standard deviation of each reading (at 200 Hz, 0.005 rad/s is a
    density of 3.5e-4 rad/s/sqrt(Hz), a consumer MEMS part), drawn anew per reading, seeded.
    """

    noise: float = 0.0
    bias: float = 0.0
    seed: int = 3
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Validate and seed."""
        if not (math.isfinite(self.noise) and self.noise >= 0.0):
            msg = f'gyro noise must be >= 0 rad/s, got {self.noise!r}'
            raise ParameterError(msg)
        if not math.isfinite(self.bias):
            msg = f'gyro bias must be finite, got {self.bias!r}'
            raise ParameterError(msg)
        self._rng = np.random.default_rng(self.seed)

    def read(self, omega: float) -> tuple[float, float, float]:
        """Measured (wx, wy, wz) [rad/s] for the true yaw rate omega [rad/s] (no roll or pitch rate)."""
        if self.noise == 0.0:
            return 0.0, 0.0, omega + self.bias
        n = self._rng.normal(0.0, self.noise, 3)
        return float(n[0]), float(n[1]), omega + self.bias + float(n[2])
