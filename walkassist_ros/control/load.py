"""The walker's effective mass, estimated online from eq. (12) along the path: eqs. (L1)-(L6) of docs/load.md.

Along the heading, eq. (12) reads m v_dot = F + (tau_r + tau_l)/r - m g sin(theta) sin(alpha),
so with the accelerometer's forward specific force f_x = v_dot + g sin(theta) sin(alpha)
(:mod:`walkassist_ros.control.slope`)

    m f_x = F + (tau_r + tau_l) / r                                          (L1)

which is linear in the one unknown m and needs no derivative of a measured signal. Its
integral over a window of ``window`` seconds (the sums of the samples times their intervals),

    X = (1/T) int f_x dt,   Y = (1/T) int (F + (tau_r + tau_l)/r) dt,   Y = m X + e     (L2, L3)

is a scalar regression with noise e (``noise`` [N]). Recursive least squares with exponential
forgetting lambda = exp(-window/memory), run once per window with enough excitation
(abs(X) >= ``min_excitation``), P bounded by the prior's variance P0 = prior_stddev^2:

    P- = min(P / lambda, P0),  K = P- X / (noise^2 + P- X^2),
    m = clamp(m + K (Y - m X), min_mass, robot.mass + max_payload),  P = (1 - K X) P-    (L4)

starting from m = robot.mass, P = P0. A load that changes (the user leans on the walker) shows
as residuals Y - m X beyond ``reset_residual`` x noise: after two such windows in a row, of one
sign, P is reset to P0 before the update (covariance resetting), so the estimate converges again
as from the start instead of at the forgetting's pace. A sample counts only when every value is finite, the
walker moves (abs(v) >= ``min_speed``) and the holding brake is not engaged (its torque is
not in tau); any other sample, or a gap longer than ``max_gap``, restarts the window, so the
estimate is kept, not updated, while the walker stands, is held, or a sensor fails. The
standard deviation of the estimate is sqrt(P) (L5). What the controller uses is the
estimate with a dead band around the model (L6):

    m_used = robot.mass + sign(d) max(0, abs(d) - deadband),  d = m - robot.mass

so a walker that is what the model says runs with the model's mass, bit for bit.

:class:`AnnouncedMass` is the hand-over to the safety governor: a mass is announced (published)
at one guidance step and applied from the next step at least ``lead`` seconds later, so the
governor, which allows the larger of the last two masses it was told, knows it before the
drives get a torque for it (docs/safety_invariant.md).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from walkassist_ros.control.params import LoadParams, RobotParams

__all__ = ['AnnouncedMass', 'LoadEstimator', 'LoadStatus']

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class LoadStatus:
    """The estimator's state for diagnostics: masses [kg], its stddev [kg], counts, the last window's X [m/s^2]."""

    mass: float
    used: float
    stddev: float
    updates: int
    windows: int
    rejected: int
    excitation: float


class LoadEstimator:
    """Recursive least squares on eq. (L3) with forgetting, eq. (L4); fed sample by sample."""

    def __init__(self, params: LoadParams, robot: RobotParams) -> None:
        """Start at the model's mass robot.mass [kg] with the prior's variance (see the module docstring)."""
        self.params = params
        self.robot = robot
        self.low, self.high = params.bounds(robot)
        self._lambda = math.exp(-params.window / params.memory)
        self._p0 = params.prior_stddev ** 2
        self._r = params.noise ** 2
        self._inv_r = 1.0 / robot.wheel_radius
        self.reset()

    def reset(self) -> None:
        """Back to the prior: m = robot.mass [kg], P = P0; the window restarts."""
        self.mass = self.robot.mass
        self.P = self._p0
        self.updates = 0
        self.windows = 0
        self.rejected = 0
        self.excitation = 0.0
        self.resets = 0
        self._last_residual = 0.0
        self._restart(-math.inf)

    def _restart(self, t: float) -> None:
        self._t_last = t
        self._span = 0.0
        self._sx = 0.0
        self._sy = 0.0

    def add(self, t: float, force: float, specific_force: float, tau_r: float, tau_l: float, v: float, *,
            held: bool = False) -> bool:
        """One sample at t [s]: handle force F [N], forward specific force f_x [m/s^2], applied torques [N m], v [m/s].

        ``held``: the holding brake is engaged (its torque is unknown). Returns True when the
        sample closed a window that updated the estimate. A sample that does not count (see
        the module docstring) restarts the window; the estimate is kept.
        """
        p = self.params
        isfinite = math.isfinite
        if not (isfinite(t) and isfinite(force) and isfinite(specific_force) and isfinite(tau_r) and isfinite(tau_l)
                and isfinite(v)):
            if math.isfinite(t):
                self._restart(t)
            else:
                self._restart(-math.inf)
            return False
        dt = t - self._t_last
        if held or abs(v) < p.min_speed or not 0.0 < dt <= p.max_gap:
            self._restart(t)
            return False
        self._t_last = t
        self._span += dt
        self._sx += specific_force * dt
        self._sy += (force + (tau_r + tau_l) * self._inv_r) * dt
        if self._span < p.window - 1e-9:
            return False
        span, sx, sy = self._span, self._sx, self._sy
        self._restart(t)
        return self.update(sx / span, sy / span)

    def update(self, x: float, y: float) -> bool:
        """One step of eq. (L4) with the window means X [m/s^2] and Y [N]; False (no update) below the excitation."""
        self.windows += 1
        self.excitation = x
        if not (math.isfinite(x) and math.isfinite(y)) or abs(x) < self.params.min_excitation:
            self.rejected += 1
            return False
        residual = y - self.mass * x
        big = self.params.reset_residual * self.params.noise
        p_pred = min(self.P / self._lambda, self._p0)
        if abs(residual) > big and abs(self._last_residual) > big and residual * self._last_residual > 0.0:
            p_pred = self._p0  # the load changed: converge again as from the prior
            self.resets += 1
        self._last_residual = residual
        k = p_pred * x / (self._r + p_pred * x * x)
        m = self.mass + k * residual
        self.mass = min(max(m, self.low), self.high)
        self.P = (1.0 - k * x) * p_pred
        self.updates += 1
        return True

    @property
    def stddev(self) -> float:
        """Standard deviation of the estimate [kg], sqrt(P), eq. (L5)."""
        return math.sqrt(max(self.P, 0.0))

    def used(self) -> float:
        """The mass the controller uses [kg]: the estimate with the dead band around robot.mass, eq. (L6)."""
        if not self.params.enabled:
            return self.robot.mass
        d = self.mass - self.robot.mass
        excess = abs(d) - self.params.deadband
        if excess <= 0.0:
            return self.robot.mass
        return min(max(self.robot.mass + math.copysign(excess, d), self.low), self.high)

    def status(self) -> LoadStatus:
        """The estimator's state (for /diagnostics)."""
        return LoadStatus(self.mass, self.used(), self.stddev, self.updates, self.windows, self.rejected,
                          self.excitation)


class AnnouncedMass:
    """The mass [kg] the controller applies: announced at one step, applied from a step ``lead`` [s] later or more.

    :meth:`step` at each guidance step returns the mass to apply now; :attr:`announced` is the
    mass to publish with that step (the governor allows the larger of the last two it was told).
    """

    def __init__(self, model_mass: float, lead: float) -> None:
        """Apply ``model_mass`` [kg] until a mass is announced; ``lead`` [s]: least time from announce to apply."""
        self.applied = model_mass
        self.announced = model_mass
        self.lead = lead
        self._t_announced = -math.inf

    def step(self, t: float, estimate: float) -> float:
        """At a guidance step at t [s] with the current ``estimate`` [kg]: the mass to apply from now on."""
        if math.isfinite(t) and t - self._t_announced >= self.lead:
            self.applied = self.announced
            if math.isfinite(estimate):
                self.announced = estimate
            self._t_announced = t
        return self.applied
