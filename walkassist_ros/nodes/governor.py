"""The safety governor's node side: its parameters and its report on /diagnostics.

Every node that hands torques to drives (wheel_drives, mock_hardware) builds a
:class:`~walkassist_ros.control.safety.SafetyGovernor` from these parameters, feeds it
the drives' own wheel speeds and the accelerometer's forward specific force, and
passes every command through :meth:`~walkassist_ros.control.safety.SafetyGovernor.govern`.
The robot values (``mode``, ``robot.mass``, ``robot.wheel_radius``, ``robot.gravity``)
are read from the same parameter names as the library Config, so one parameter file
sets both the guidance and its governor.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from walkassist_ros.control.params import Mode
from walkassist_ros.control.safety import GovernorParams, SafetyGovernor
from walkassist_ros.nodes.diagnostics import OK, WARN, Diagnostics
from walkassist_ros.nodes.params import ParamSpec

__all__ = ['GOVERNOR_ROBOT_SPECS', 'GOVERNOR_SPECS', 'GovernorReport', 'governor_from_values']

_D = GovernorParams()

#: The governor's own parameters (``governor.*``).
GOVERNOR_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('governor.max_payload', 20.0, 'largest mass beyond robot.mass that gravity compensation may carry '
              "(the controller's announced load estimate is clamped to robot.mass + this)", 'kg', 0.0, 500.0),
    ParamSpec('governor.load_max_age', _D.mass_max_age, "an announced load (the controller's load topic) older than "
              'this no longer counts: the envelope is for robot.mass', 's', 1e-3, 60.0),
    ParamSpec('governor.standstill_speed', _D.standstill_speed, 'wheel speed at or below which a wheel counts '
              'as standing: only the compensation envelope is allowed', 'rad/s', 0.0, 1.0),
    ParamSpec('governor.slope_margin', _D.slope_margin, 'widening of the compensation envelope on sin(pitch)',
              '', 0.0, 0.2),
    ParamSpec('governor.speed_max_age', _D.speed_max_age, 'a measured wheel speed older than this is unknown: '
              'zero torque and the holding brake', 's', 1e-3, 1.0),
    ParamSpec('governor.slope_max_age', _D.slope_max_age, 'a slope reading older than this starts the '
              "envelope's ramp to zero", 's', 1e-3, 10.0),
    ParamSpec('governor.slope_ramp', _D.slope_ramp, 'time over which the envelope shrinks to zero once the '
              'slope is stale', 's', 0.0, 60.0),
    ParamSpec('governor.accel_filter', _D.accel_filter, 'time constant of the v_dot estimate from the wheel '
              'speeds', 's', 0.0, 10.0),
    ParamSpec('governor.slope_filter', _D.slope_filter, 'time constant of the filter on the measured slope',
              's', 0.0, 10.0),
)

#: The robot values the governor needs, under the library Config's names (for nodes that do not
#: declare the whole Config).
GOVERNOR_ROBOT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('mode', Mode.ACTIVE.value, 'active: brakes + gravity compensation; passive: brakes only', '',
              choices=tuple(m.value for m in Mode)),
    ParamSpec('robot.mass', 30.0, 'mass m of the walker (and the part of the user it carries)', 'kg', 1e-3, 1000.0),
    ParamSpec('robot.wheel_radius', 0.0605, 'wheel radius r', 'm', 1e-3, 2.0),
    ParamSpec('robot.gravity', 9.81, 'gravitational acceleration g', 'm/s^2', 1.0, 30.0),
)


def governor_from_values(values: Mapping[str, Any], torque_limit: float) -> SafetyGovernor:
    """A governor from parameter values (``mode``, ``robot.*``, ``governor.*``) and the torque limit [N m]."""
    return SafetyGovernor(GovernorParams(
        mode=Mode(values['mode']), torque_limit=float(torque_limit),
        mass=float(values['robot.mass']) + float(values['governor.max_payload']),
        model_mass=float(values['robot.mass']), mass_max_age=float(values['governor.load_max_age']),
        wheel_radius=float(values['robot.wheel_radius']), gravity=float(values['robot.gravity']),
        standstill_speed=float(values['governor.standstill_speed']),
        slope_margin=float(values['governor.slope_margin']),
        speed_max_age=float(values['governor.speed_max_age']),
        slope_max_age=float(values['governor.slope_max_age']), slope_ramp=float(values['governor.slope_ramp']),
        accel_filter=float(values['governor.accel_filter']), slope_filter=float(values['governor.slope_filter'])))


class GovernorReport:
    """The status ``'<node>: governor'``: WARN while commands were clipped since the last report, else OK.

    Call :meth:`report` periodically (e.g. once a second); the counts go in the key-values.
    """

    def __init__(self, diag: Diagnostics, governor: SafetyGovernor) -> None:
        """Report ``governor``'s counts on ``diag``."""
        self._diag = diag
        self.governor = governor
        self._seen = 0

    def report(self) -> None:
        """Set the status from the counts (the message stays the same while the level does)."""
        c = self.governor.counts
        if c['clipped'] > self._seen:
            self._diag.set('governor', WARN, 'commands clipped to the safety envelope', c)
        else:
            self._diag.set('governor', OK, 'commands within the safety envelope', c)
        self._seen = int(c['clipped'])
