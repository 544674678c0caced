"""mpc_controller's load estimate: the samples of eq. (L1), the mass announced and applied per step, its report."""

from __future__ import annotations

import math
from collections.abc import Sequence

from walkassist_ros.control.law import TorqueCommand
from walkassist_ros.control.load import AnnouncedMass, LoadEstimator
from walkassist_ros.control.params import Config
from walkassist_ros.nodes.diagnostics import OK, WARN, Diagnostics

__all__ = ['LoadTracker']


class LoadTracker:
    """The load estimator (control/load.py) at the model's mass, the announced mass, diagnostics ``load``."""

    def __init__(self, config: Config, diagnostics: Diagnostics) -> None:
        """For ``config`` (load.*, robot.mass [kg], guidance.period [s]); a new Config needs a new tracker."""
        robot = config.robot
        self._config = config
        self._diagnostics = diagnostics
        #: The estimate (control/load.py).
        self.estimator = LoadEstimator(config.load, robot)
        #: The mass [kg] announced at one step and applied at the next (half a period for the drives to get it).
        self.announced = AnnouncedMass(robot.mass, 0.5 * config.guidance.period)
        self._level: bytes | None = None

    def add(self, stamp: float, effort: Sequence[float], last_command: TorqueCommand | None, force: float,
            fx: float, v: float, *, held: bool) -> None:
        """One sample of the estimate, eq. (L1), at ``stamp`` [s]: push [N], imu f_x [m/s^2], torques [N m], v [m/s].

        The torques are the drives' reported efforts (wheel_states.effort, what they apply after the
        governor) when finite, else ``last_command``'s; ``force`` or ``fx`` NaN (missing or stale), a
        hold (``held``) and a standing walker give no sample (the estimate is kept).
        """
        if not self._config.load.enabled:
            return
        effort = effort[:2] if len(effort) >= 2 else ()
        if len(effort) == 2 and math.isfinite(effort[0]) and math.isfinite(effort[1]):
            tau_r, tau_l = float(effort[0]), float(effort[1])
        elif last_command is not None:
            tau_r, tau_l = last_command.tau_r, last_command.tau_l
        else:
            tau_r = tau_l = math.nan
        self.estimator.add(stamp, force, fx, tau_r, tau_l, v, held=held)

    def step(self, t: float) -> float:
        """At a guidance step at t [s]: the mass [kg] announced at the last step, and announce the estimate now."""
        return self.announced.step(t, self.estimator.used())

    def report(self, applied_mass: float, step_count: int) -> None:
        """The estimate on /diagnostics (``load``): WARN at the upper bound (the load may exceed load.max_payload).

        ``applied_mass`` [kg]: the mass of the torque law now; a level change goes out at once,
        the values every 4th step (``step_count``).
        """
        load, config = self.estimator, self._config
        st = load.status()
        values = {'mass_estimate': st.mass, 'mass_used': st.used, 'mass_applied': applied_mass,
                  'mass_announced': self.announced.announced, 'stddev': st.stddev, 'updates': st.updates,
                  'windows': st.windows, 'rejected': st.rejected, 'resets': load.resets,
                  'model_mass': config.robot.mass, 'enabled': config.load.enabled}
        at_bound = config.load.enabled and st.mass >= load.high
        level = WARN if at_bound else OK
        if level != self._level or step_count % 4 == 0:
            text = (f'load estimate at its bound {load.high:g} kg (robot.mass + load.max_payload): the '
                    'walker may carry more' if at_bound else
                    f'load estimate {st.mass:.1f} kg (model {config.robot.mass:g} kg)')
            self._diagnostics.set('load', level, text, values)
            self._level = level
