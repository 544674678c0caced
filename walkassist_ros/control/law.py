"""The wheel torque law (13) with the holding brake, evaluated at the wheel-state rate.

The guidance gives gains K for a period; the torque is proportional to the
wheel speed of the moment, so this law runs at the rate of the wheel states
(the node) or of the integrator (the simulation), not once a period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from walkassist_ros.control.params import Mode, RobotParams

__all__ = ['TorqueCommand', 'gravity_torque', 'needs_hold', 'net_push', 'torque_law']


@dataclass(frozen=True, slots=True)
class TorqueCommand:
    """Wheel torques tau_r, tau_l [N m] and whether the holding brake is to be engaged."""

    tau_r: float
    tau_l: float
    hold: bool


def gravity_torque(theta: float, alpha: float, robot: RobotParams) -> float:
    """The active (gravity compensation) torque of each wheel, (1/2) m g r sin(theta) sin(alpha), eq. (13), N m.

    theta [rad] is the heading, alpha [rad] the slope angle; positive uphill.
    """
    return 0.5 * robot.mass * robot.gravity * robot.wheel_radius * math.sin(theta) * math.sin(alpha)


def net_push(force: float, theta: float, alpha: float, robot: RobotParams, mode: Mode) -> float:
    """The force [N] along the heading that drives the walker before braking.

    F with gravity compensated (active), F - m g sin(theta) sin(alpha) with brakes only.
    """
    if mode is Mode.ACTIVE:
        return force
    return force - robot.mass * robot.gravity * math.sin(theta) * math.sin(alpha)


def needs_hold(v: float, push: float, standstill_speed: float, force_tol: float) -> bool:
    """Whether the holding brake must engage now, at the wheel-state rate.

    v [m/s] is the walker's speed, ``push`` [N] the net forward force of
    :func:`net_push`. It engages when the walker stands (|v| < standstill_speed)
    and the push cannot move it forwards (push <= force_tol), and whenever it
    rolls backwards (v <= -standstill_speed): the walker never rolls away.
    """
    return v <= -standstill_speed or (abs(v) < standstill_speed and push <= force_tol)


def torque_law(
    k_r: float, k_l: float, w_r: float, w_l: float, theta: float, alpha: float,
    robot: RobotParams, mode: Mode, *, torque_limit: float = math.inf, hold: bool = False,
    hold_gain: float = 0.0,
) -> TorqueCommand:
    """Law (13): tau = -K w (+ (1/2) m g r sin(theta) sin(alpha) when active), clipped to +-torque_limit.

    k_r, k_l [N m s/rad] are the brake gains, w_r, w_l [rad/s] the wheel speeds,
    theta [rad] the heading, alpha [rad] the slope angle. With ``hold`` the
    brake gain is at least ``hold_gain`` and the holding brake is asked for;
    gravity compensation stays on so that the walker does not roll.
    """
    if hold:
        k_r, k_l = max(k_r, hold_gain), max(k_l, hold_gain)
    active = gravity_torque(theta, alpha, robot) if mode is Mode.ACTIVE else 0.0
    tau_r = -k_r * w_r + active
    tau_l = -k_l * w_l + active
    if tau_r > torque_limit:
        tau_r = torque_limit
    elif tau_r < -torque_limit:
        tau_r = -torque_limit
    if tau_l > torque_limit:
        tau_l = torque_limit
    elif tau_l < -torque_limit:
        tau_l = -torque_limit
    return TorqueCommand(tau_r, tau_l, hold)
