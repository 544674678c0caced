"""The slope angle from an accelerometer on the walker (body axes x forward, y left, z up, REP 103).

At rest the accelerometer reads the specific force g (sin(a) sin(th), sin(a) cos(th), cos(a))
for slope angle a and heading th; a moving walker adds its own acceleration,
v_dot along x and v omega along y. Removing those and projecting on the
heading gives the signed slope angle; sin(th) sin(a), the term gravity
compensation (13) needs, is the forward component over g.
"""

from __future__ import annotations

import math

__all__ = ['slope_from_specific_force', 'specific_force']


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
