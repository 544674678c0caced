"""The safety governor: the last stage before the drives, which no bug of the guidance can bypass.

The walker's promise (the paper's premise) is that the brakes only take energy
out and that active torque only cancels gravity. The governor enforces it per
wheel on every torque command, with the freshest *measured* wheel speed w
[rad/s] and the freshest *measured* slope, whatever the command says:

**The invariant** (docs/safety.md). Let G = [g_lo, g_hi] be the gravity-compensation
envelope, g_lo <= 0 <= g_hi [N m] (passive mode: G = {0}). A torque tau [N m]
sent to a drive satisfies

* |tau| <= torque_limit, always;
* w >  w_s: tau <= g_hi (beyond the compensation, only braking: (tau - g) w <= 0 for a g in G);
* w < -w_s: tau >= g_lo;
* |w| <= w_s (standing, the sign of the speed unknown): tau in G;
* the speed unknown (no sample, a stale one older than ``speed_max_age``, or NaN): tau = 0
  and the holding brake.

w_s is ``standstill_speed`` [rad/s]. The holding brake itself is a brake: a hold
request passes through. The compensation envelope comes from the accelerometer:
on a slope it reads the specific force f_x = g sin(theta) sin(alpha) + v_dot along
the heading (:mod:`walkassist_ros.control.slope`), so the gravity torque that
law (13) adds per wheel, (1/2) m g r sin(theta) sin(alpha), is (1/2) m r (f_x - v_dot)
with v_dot estimated from the measured wheel speeds. With s = (f_x - v_dot)/g
low-pass filtered over ``slope_filter`` [s] and m the largest mass the walker may
carry (``mass`` [kg]),

    g_lo = (1/2) m g r min(0, s - slope_margin),   g_hi = (1/2) m g r max(0, s + slope_margin).

When the slope reading goes stale (older than ``slope_max_age``) the envelope
holds its last value for that age and then shrinks linearly to {0} over
``slope_ramp`` [s]; without any slope reading it is {0}. What the governor
clips is counted (:attr:`SafetyGovernor.counts`) and the largest clip kept.

The class is plain Python (no rclpy), not thread-safe: the owner serialises calls.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Mode

__all__ = ['Envelope', 'GovernorParams', 'Governed', 'SafetyGovernor', 'allowed_interval']

_log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class GovernorParams:
    """Parameters of the governor, SI units (see the module docstring)."""

    mode: Mode = Mode.ACTIVE
    #: Largest torque per wheel [N m].
    torque_limit: float = 10.0
    #: Largest mass [kg] that gravity compensation may carry (the walker's model mass plus the payload bound).
    mass: float = 30.0
    #: Wheel radius r [m].
    wheel_radius: float = 0.0605
    #: Gravitational acceleration g [m/s^2].
    gravity: float = 9.81
    #: Wheel speed [rad/s] at or below which a wheel counts as standing (its sign unknown).
    standstill_speed: float = 0.01
    #: Widening of the compensation envelope, on sin(pitch) (0.02: about 1.1 degrees).
    slope_margin: float = 0.02
    #: A wheel speed older than this [s] is unknown: zero torque and the holding brake.
    speed_max_age: float = 0.05
    #: A slope reading older than this [s] starts the envelope's ramp to zero.
    slope_max_age: float = 0.1
    #: Time [s] over which the envelope shrinks to zero once the slope is stale.
    slope_ramp: float = 0.5
    #: Time constant [s] of the v_dot estimate from the wheel speeds.
    accel_filter: float = 0.05
    #: Time constant [s] of the low-pass filter on s = (f_x - v_dot) / g.
    slope_filter: float = 0.05

    def __post_init__(self) -> None:
        """Refuse values that would disable the envelope (non-finite, negative, zero ages)."""
        if not isinstance(self.mode, Mode):
            object.__setattr__(self, 'mode', Mode(self.mode))
        positive = ('torque_limit', 'wheel_radius', 'gravity', 'speed_max_age', 'slope_max_age')
        nonnegative = ('mass', 'standstill_speed', 'slope_margin', 'slope_ramp', 'accel_filter', 'slope_filter')
        for name in positive + nonnegative:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                msg = f'governor.{name} must be a finite number, got {value!r}'
                raise ParameterError(msg)
            if value < 0 or (name in positive and value == 0):
                msg = f'governor.{name} must be {"> 0" if name in positive else ">= 0"}, got {value!r}'
                raise ParameterError(msg)
        if self.slope_margin > 1.0:
            msg = f'governor.slope_margin must be at most 1 (a sine), got {self.slope_margin!r}'
            raise ParameterError(msg)


@dataclass(frozen=True, slots=True)
class Envelope:
    """The gravity-compensation envelope [g_lo, g_hi] [N m] per wheel, g_lo <= 0 <= g_hi."""

    lo: float = 0.0
    hi: float = 0.0


@dataclass(frozen=True, slots=True)
class Governed:
    """A governed command: torques [N m], holding brake, and what was clipped (empty: nothing)."""

    tau_r: float
    tau_l: float
    hold: bool
    clipped: tuple[str, ...] = ()

    @property
    def changed(self) -> bool:
        """Whether the governor changed the command."""
        return bool(self.clipped)


def allowed_interval(w: float, envelope: Envelope, torque_limit: float,
                     standstill_speed: float) -> tuple[float, float]:
    """The interval [lo, hi] [N m] of torques the invariant allows a wheel turning at w [rad/s].

    See the module docstring: beyond the envelope only braking, within the torque limit.
    """
    if w > standstill_speed:
        lo, hi = -torque_limit, envelope.hi
    elif w < -standstill_speed:
        lo, hi = envelope.lo, torque_limit
    else:
        lo, hi = envelope.lo, envelope.hi
    return max(lo, -torque_limit), min(hi, torque_limit)


@dataclass(slots=True)
class _Speeds:
    t: float = -math.inf
    w_r: float = 0.0
    w_l: float = 0.0
    v_dot: float = 0.0


@dataclass(slots=True)
class _Slope:
    t: float = -math.inf
    s: float | None = None


@dataclass(slots=True)
class _Counts:
    governed: int = 0
    clipped: int = 0
    limit: int = 0
    dissipative: int = 0
    unknown_speed: int = 0
    non_finite: int = 0
    max_clip: float = 0.0
    by_reason: dict[str, int] = field(default_factory=dict)


class SafetyGovernor:
    """The invariant of the module docstring, applied to each command with the freshest measurements."""

    def __init__(self, params: GovernorParams | None = None) -> None:
        """A governor with ``params`` (defaults: the walker of the paper, active mode)."""
        self.params = params or GovernorParams()
        self._speeds = _Speeds()
        self._slope = _Slope()
        self._counts = _Counts()

    # -- measurements ------------------------------------------------------------------------
    def update_speeds(self, t: float, w_r: float, w_l: float) -> bool:
        """A measured wheel-speed pair [rad/s] at t [s]; False (ignored) if not finite or not newer."""
        sp = self._speeds
        if not (math.isfinite(t) and math.isfinite(w_r) and math.isfinite(w_l)) or t <= sp.t:
            return False
        p = self.params
        if math.isfinite(sp.t):
            dt = t - sp.t
            acc = 0.5 * p.wheel_radius * ((w_r + w_l) - (sp.w_r + sp.w_l)) / dt
            k = dt / (p.accel_filter + dt) if p.accel_filter > 0 else 1.0
            sp.v_dot += k * (acc - sp.v_dot)
        sp.t, sp.w_r, sp.w_l = t, w_r, w_l
        return True

    def update_slope(self, t: float, fx: float) -> bool:
        """A measured forward specific force f_x [m/s^2] at t [s]; False (ignored) if not finite or not newer."""
        sl = self._slope
        if not (math.isfinite(t) and math.isfinite(fx)) or t <= sl.t:
            return False
        p = self.params
        raw = max(-1.0, min(1.0, (fx - self._speeds.v_dot) / p.gravity))
        if sl.s is None or not math.isfinite(sl.t) or p.slope_filter == 0.0 or t - sl.t > p.slope_max_age:
            sl.s = raw
        else:
            dt = t - sl.t
            sl.s += dt / (p.slope_filter + dt) * (raw - sl.s)
        sl.t = t
        return True

    def reset(self) -> None:
        """Forget the measurements (speeds unknown, envelope {0}); the counts stay."""
        self._speeds = _Speeds()
        self._slope = _Slope()

    # -- what the invariant allows -------------------------------------------------------------
    def speeds(self, t: float) -> tuple[float, float] | None:
        """The freshest measured wheel speeds [rad/s] at t [s], or None if unknown (none, or stale)."""
        sp = self._speeds
        if not math.isfinite(t) or t - sp.t > self.params.speed_max_age:
            return None
        return sp.w_r, sp.w_l

    def envelope(self, t: float) -> Envelope:
        """The compensation envelope [N m] at t [s] (see the module docstring)."""
        p = self.params
        sl = self._slope
        if p.mode is Mode.PASSIVE or sl.s is None or not math.isfinite(t):
            return Envelope()
        age = t - sl.t
        scale = 1.0
        if age > p.slope_max_age:
            scale = 0.0 if p.slope_ramp <= 0 else max(0.0, 1.0 - (age - p.slope_max_age) / p.slope_ramp)
        if scale <= 0.0:
            return Envelope()
        unit = 0.5 * p.mass * p.gravity * p.wheel_radius * scale
        return Envelope(unit * min(0.0, sl.s - p.slope_margin), unit * max(0.0, sl.s + p.slope_margin))

    # -- the command -------------------------------------------------------------------------
    def govern(self, t: float, tau_r: float, tau_l: float, hold: bool = False) -> Governed:
        """The command (torques [N m], holding brake) as the invariant allows it at t [s]."""
        c = self._counts
        c.governed += 1
        p = self.params
        if not (math.isfinite(tau_r) and math.isfinite(tau_l)):
            c.non_finite += 1
            return self._count(Governed(0.0, 0.0, True, ('non_finite',)), math.inf)
        speeds = self.speeds(t)
        if speeds is None:
            c.unknown_speed += 1
            clip = max(abs(tau_r), abs(tau_l))
            reason = ('unknown_speed',) if clip > 0.0 or not hold else ()
            return self._count(Governed(0.0, 0.0, True, reason), clip)
        env = self.envelope(t)
        out = []
        reasons: list[str] = []
        worst = 0.0
        for tau, w in ((tau_r, speeds[0]), (tau_l, speeds[1])):
            lo, hi = allowed_interval(w, env, p.torque_limit, p.standstill_speed)
            gov = min(max(tau, lo), hi)
            if gov != tau:
                worst = max(worst, abs(gov - tau))
                if abs(tau) > p.torque_limit and (gov == p.torque_limit or gov == -p.torque_limit):
                    reasons.append('limit')
                    c.limit += 1
                else:
                    reasons.append('dissipative')
                    c.dissipative += 1
            out.append(gov)
        return self._count(Governed(out[0], out[1], bool(hold), tuple(dict.fromkeys(reasons))), worst)

    def _count(self, g: Governed, clip: float) -> Governed:
        if g.clipped:
            c = self._counts
            c.clipped += 1
            if math.isfinite(clip):
                c.max_clip = max(c.max_clip, clip)
            for r in g.clipped:
                c.by_reason[r] = c.by_reason.get(r, 0) + 1
            if c.clipped == 1:
                _log.warning('safety governor clipped a command (%s)', ', '.join(g.clipped))
        return g

    @property
    def counts(self) -> dict[str, float]:
        """Commands governed and clipped (in all, by reason), and the largest clip [N m]."""
        c = self._counts
        return {'governed': c.governed, 'clipped': c.clipped, 'limit': c.limit, 'dissipative': c.dissipative,
                'unknown_speed': c.unknown_speed, 'non_finite': c.non_finite, 'max_clip': c.max_clip}
