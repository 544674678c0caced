"""The slope angle from an accelerometer on the walker (body axes x forward, y left, z up, REP 103).

At rest the accelerometer reads the specific force g (sin(a) sin(th), sin(a) cos(th), cos(a))
for slope angle a and heading th; a moving walker adds its own acceleration,
v_dot along x and v omega along y. Removing those and projecting on the
heading gives the signed slope angle; sin(th) sin(a), the term gravity
compensation (13) needs, is the forward component over g.
"""

from __future__ import annotations

import math

__all__ = ['SlopeEstimator', 'slope_from_specific_force', 'specific_force']


def specific_force(alpha: float, theta: float, v_dot: float, v: float, omega: float,
                   gravity: float = 9.81) -> tuple[float, float, float]:
    """Body-axis specific force [m/s^2] on slope angle alpha [rad] at heading theta [rad].

    v_dot [m/s^2] adds along x, the centripetal v omega [m/s^2] along y.
    """
    sa = math.sin(alpha)
    return (gravity * sa * math.sin(theta) + v_dot, gravity * sa * math.cos(theta) + v * omega,
            gravity * math.cos(alpha))


def slope_from_specific_force(fx: float, fy: float, fz: float, theta: float, v_dot: float = 0.0,
                              v: float = 0.0, omega: float = 0.0) -> float:
    """Signed slope angle alpha [rad] from a specific force [m/s^2], heading theta [rad] and the motion.

    alpha = atan2((fx - v_dot) sin(theta) + (fy - v omega) cos(theta), fz).
    """
    gx, gy = fx - v_dot, fy - v * omega
    return math.atan2(gx * math.sin(theta) + gy * math.cos(theta), fz)


class SlopeEstimator:
    """The slope angle from the accelerometer, low-pass filtered with ``time_constant`` [s].

    The accelerometer also reads the walker's own acceleration, and gravity
    compensation (13) turns the slope estimate into torque, which accelerates
    the walker: a loop with a gain of one through the v_dot estimate. Unfiltered,
    the torque rings (about 5 Hz, up to 1.5 N m in the first seconds from rest).
    The slope under a walking user changes over metres, i.e. seconds, so a
    first-order filter of a few hundredths of a second takes the loop gain at
    the ringing frequency well below one at the cost of a small lag (measured
    in the node graph: 0.05 s takes the torque's deviation from `walkassist
    sim` after the first second from 1.1 N m to 0.07 N m).
    """

    def __init__(self, time_constant: float = 0.05) -> None:
        """A filter of ``time_constant`` [s] (0: no filtering)."""
        if not (math.isfinite(time_constant) and time_constant >= 0.0):
            msg = f'slope filter time constant must be >= 0 s, got {time_constant!r}'
            raise ValueError(msg)
        self.time_constant = time_constant
        self.alpha: float | None = None
        self._t: float | None = None

    def reset(self, alpha: float | None = None) -> None:
        """Forget the history (start again from ``alpha`` [rad] if given)."""
        self.alpha = alpha
        self._t = None

    def update(self, t: float, fx: float, fy: float, fz: float, theta: float, v_dot: float = 0.0,
               v: float = 0.0, omega: float = 0.0) -> float:
        """Add a reading at time t [s] (see :func:`slope_from_specific_force`); the filtered alpha [rad]."""
        raw = slope_from_specific_force(fx, fy, fz, theta, v_dot, v, omega)
        if self.alpha is None or self._t is None or self.time_constant == 0.0:
            self.alpha = raw
        else:
            dt = t - self._t
            if dt > 0.0:
                k = dt / (self.time_constant + dt)
                self.alpha += k * (raw - self.alpha)
        self._t = t
        return self.alpha
