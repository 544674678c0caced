"""The safety governor: the last stage before the drives, which no bug of the guidance can bypass.

The walker's promise (the paper's premise) is that the brakes only take energy
out and that active torque only cancels gravity. The governor enforces it per
wheel on every torque command, with the freshest *measured* wheel speed w
[rad/s] and the freshest *measured* slope, whatever the command says.

**The invariant** (docs/safety_invariant.md, docs/safety.md). Let G = [g_lo, g_hi] be the
gravity-compensation envelope, g_lo <= 0 <= g_hi [N m] (passive mode: G = {0}). A torque
tau [N m] sent to a drive satisfies

* |tau| <= torque_limit, always, and tau is finite;
* w >  w_s: tau <= g_hi (beyond the compensation, only braking: (tau - g) w <= 0 for a g in G);
* w < -w_s: tau >= g_lo;
* |w| <= w_s (standing, the sign of the speed unknown): tau in G_0, the measured need
  alone without the margin (widened by ``STAND_ALLOWANCE`` = 5 % of the need for the guidance's
  own estimate of it, nothing on flat ground): a standing walker is never set moving;
* the speed unknown: tau = 0 and the holding brake.

w_s is ``standstill_speed`` [rad/s]. The holding brake itself is a brake: a hold
request passes through, and the governor never releases one. A non-finite torque
gives zero torque and the holding brake.

**Which sample decides.** Every stamp is on one clock (the receiving node's), in seconds. A
measurement is refused when its stamp is not finite, not newer than the freshest one recorded,
or (with ``now=``) more than ``max_future`` [s] ahead. At a command's time t the freshest speed
sample (stamp t_w) decides only when -max_future <= t - t_w <= speed_max_age [s]; otherwise, or
after a newer non-finite sample, the speed is unknown.

**The envelope.** The accelerometer reads f_x = g sin(theta) sin(alpha) + v_dot [m/s^2] along the
heading (:mod:`walkassist_ros.control.slope`), so law (13)'s gravity torque per wheel,
(1/2) m g r sin(theta) sin(alpha), is (1/2) m r (f_x - v_dot). With v_dot [m/s^2] estimated from
the measured wheel speeds (lag-matched to the filtered f_x), s = clamp((f_x - v_dot)/g, -1, 1)
filtered over ``slope_filter`` [s] and m the mass the compensation may carry now [kg] (the load,
below),

    g_lo = (1/2) m g r k min(0, s - slope_margin),   g_hi = (1/2) m g r k max(0, s + slope_margin),

with k = 1 while the freshest slope reading is at most ``slope_max_age`` [s] old, then falling
linearly to 0 over ``slope_ramp`` [s]; without a usable slope reading G = {0}. The filters, the
provisional readings and their restarts: docs/safety_invariant.md, "As formulas".

**The load.** The controller estimates the walker's effective mass (control/load.py) and
announces each mass a guidance step before it applies it (:meth:`update_mass`, stamped, with
the time-order rules of the other streams). ``mass`` [kg] is the largest mass the compensation
may ever carry (robot.mass + the configured payload): every announced mass is clamped to
[0, ``mass``], a non-finite one is ignored (the last one stays). At t, m is the larger of the
last two announced masses while the latest is at most ``mass_max_age`` [s] old (and not stamped
more than ``max_future`` ahead), else ``model_mass`` (the model's robot.mass; None: ``mass``),
at most ``mass``. So the envelope is the one for the estimated load, and no estimate, rogue,
NaN or stale, widens it beyond the configured payload.

What the governor clips is counted (:attr:`SafetyGovernor.counts`, per command) and the
largest clip kept; the first clip of each reason is logged once.

The class is plain Python (no rclpy), not thread-safe: the owner serialises calls.
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Mode

__all__ = ['MIN_ACCEL_DT', 'Envelope', 'GovernorParams', 'Governed', 'SafetyGovernor', 'allowed_interval']

_log = logging.getLogger(__name__)

#: Shortest interval [s] of the finite differences behind the v_dot estimate (a division by a tiny dt
#: would make any speed noise a huge acceleration).
MIN_ACCEL_DT = 1e-3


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
    #: Time constant [s] of the v_dot estimate from the wheel speeds (and of the same filter on f_x).
    accel_filter: float = 0.05
    #: Time constant [s] of the low-pass filter on s = (f_x - v_dot) / g.
    slope_filter: float = 0.05
    #: Largest |v_dot| [m/s^2] the estimate may take (a walker pushed on foot accelerates well below it;
    #: it bounds what a glitch of the speeds can do to the envelope: at most accel_max / g on s).
    accel_max: float = 2.0
    #: How far [s] a stamp may lie ahead of the time it is used at (the nodes' FUTURE_TOLERANCE).
    max_future: float = 0.02
    #: Mass [kg] of the envelope without a fresh announced load (the model's robot.mass); None: ``mass``.
    model_mass: float | None = None
    #: An announced load older than this [s] no longer counts: the envelope is ``model_mass``'s.
    mass_max_age: float = 1.0

    def __post_init__(self) -> None:
        """Refuse values that would disable the envelope (non-finite, negative, zero ages, overflowing)."""
        if not isinstance(self.mode, Mode):
            try:
                object.__setattr__(self, 'mode', Mode(self.mode))
            except ValueError:
                msg = f'governor mode must be one of {[m.value for m in Mode]}, got {self.mode!r}'
                raise ParameterError(msg) from None
        positive = ('torque_limit', 'wheel_radius', 'gravity', 'speed_max_age', 'slope_max_age', 'mass_max_age')
        nonnegative = ('mass', 'standstill_speed', 'slope_margin', 'slope_ramp', 'accel_filter', 'slope_filter',
                       'accel_max', 'max_future') + (('model_mass',) if self.model_mass is not None else ())
        for name in positive + nonnegative:
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, numbers.Real) and math.isfinite(value)):
                msg = f'governor.{name} must be a finite number, got {value!r}'
                raise ParameterError(msg)
            if value < 0 or (name in positive and value == 0):
                msg = f'governor.{name} must be {"> 0" if name in positive else ">= 0"}, got {value!r}'
                raise ParameterError(msg)
        if self.slope_margin > 1.0:
            msg = f'governor.slope_margin must be at most 1 (a sine), got {self.slope_margin!r}'
            raise ParameterError(msg)
        unit = 0.5 * self.mass * self.gravity * self.wheel_radius
        if not (math.isfinite(unit * (1.0 + self.slope_margin)) and math.isfinite(self.gravity + self.accel_max)):
            msg = (f'governor: the gravity torque (1/2) m g r = {unit!r} N m (mass {self.mass!r} kg, gravity '
                   f'{self.gravity!r} m/s^2, wheel_radius {self.wheel_radius!r} m) or gravity + accel_max '
                   'must be finite')
            raise ParameterError(msg)


@dataclass(frozen=True, slots=True)
class Envelope:
    """The gravity-compensation envelope [g_lo, g_hi] [N m] per wheel, g_lo <= 0 <= g_hi.

    ``stand_lo``, ``stand_hi`` [N m]: the same without ``slope_margin`` (the measured need
    alone), which is what a standing wheel may get.
    """

    lo: float = 0.0
    hi: float = 0.0
    stand_lo: float = 0.0
    stand_hi: float = 0.0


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


#: Allowance of the standing envelope beyond the measured need: relative (the guidance estimates the
#: same slope with filters of its own; 5 % of the need, nothing on flat ground), and absolute [N m]
#: for rounding (physically nothing).
STAND_ALLOWANCE = 0.05
_ROUNDING_ABS = 1e-9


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
        lo, hi = envelope.stand_lo, envelope.stand_hi
    return max(lo, -torque_limit), min(hi, torque_limit)


def _saturate(x: float, bound: float) -> float:
    """Clamp x to [-bound, bound]; NaN (which cannot arise from finite inputs here) gives 0."""
    if x > bound:
        return bound
    if x < -bound:
        return -bound
    return x if x == x else 0.0


def _blend(old: float, new: float, dt: float, time_constant: float) -> float:
    """One step of the first-order low-pass filter, a convex combination (cannot overflow)."""
    if time_constant <= 0.0:
        return new
    k = dt / (time_constant + dt)
    return (1.0 - k) * old + k * new


@dataclass(slots=True)
class _Speeds:
    t: float = -math.inf  # stamp of the freshest sample recorded (valid or not)
    valid: bool = False  # whether that sample's speeds are finite
    w_r: float = 0.0
    w_l: float = 0.0
    v_dot: float = 0.0  # [m/s^2]
    t_ref: float = -math.inf  # the sample the next finite difference starts from
    m_ref: float = 0.0  # its mean wheel speed [rad/s]
    h: float = 0.0  # the interval [s] of the last finite difference
    derived: bool = False  # whether v_dot rests on a finite difference of this segment


@dataclass(slots=True)
class _Slope:
    t: float = -math.inf
    fx: float = 0.0  # f_x through the v_dot filter [m/s^2]
    s: float | None = None
    provisional: bool = False  # whether the filters hold a reading taken without a known v_dot


@dataclass(slots=True)
class _Mass:
    t: float = -math.inf  # stamp of the latest announced load
    m: float | None = None  # the latest announced load [kg], clamped to [0, mass]
    prev: float | None = None  # the one before it [kg]


@dataclass(slots=True)
class _Counts:
    governed: int = 0
    clipped: int = 0
    limit: int = 0
    dissipative: int = 0
    unknown_speed: int = 0
    non_finite: int = 0
    max_clip: float = 0.0


class SafetyGovernor:
    """The invariant of the module docstring, applied to each command with the freshest measurements."""

    def __init__(self, params: GovernorParams | None = None) -> None:
        """A governor with ``params`` (defaults: the walker of the paper, active mode)."""
        self.params = params or GovernorParams()
        self._speeds = _Speeds()
        self._slope = _Slope()
        self._mass = _Mass()
        self._counts = _Counts()
        self._logged: set[str] = set()

    # -- measurements ------------------------------------------------------------------------
    def _admit(self, t: float, last_t: float, now: float | None) -> tuple[bool, bool]:
        """(admitted, forget): the time-order rules of the module docstring for a stamp t [s]."""
        if not math.isfinite(t):
            return False, False
        if now is None:
            return t > last_t, False
        if not math.isfinite(now):
            return False, False
        horizon = now + self.params.max_future
        forget = last_t > horizon
        return t <= horizon and (forget or t > last_t), forget

    def update_speeds(self, t: float, w_r: float, w_l: float, *, now: float | None = None) -> bool:
        """A measured wheel-speed pair [rad/s] at t [s]; True if it is now the freshest speed.

        False if refused (stamp not finite, not newer, or with ``now`` [s], the receiver's clock,
        more than ``max_future`` ahead of it) or if a speed is not finite: such a sample, if its
        stamp is admitted, makes the speed unknown from t on.
        """
        ok, forget = self._admit(t, self._speeds.t, now)
        if forget:
            self._speeds = _Speeds()
        if not ok:
            return False
        sp, p = self._speeds, self.params
        if not (math.isfinite(w_r) and math.isfinite(w_l)):
            self._speeds = _Speeds(t=t)
            return False
        mean = 0.5 * w_r + 0.5 * w_l
        if sp.valid and t - sp.t <= p.speed_max_age:
            dt = t - sp.t_ref
            if dt >= MIN_ACCEL_DT:
                acc = _saturate(p.wheel_radius * ((mean - sp.m_ref) / dt), p.accel_max)
                # the first difference starts the filter (no lag from 0); it stays within +-accel_max
                sp.v_dot = _blend(sp.v_dot, acc, dt, p.accel_filter) if sp.derived else acc
                sp.t_ref, sp.m_ref, sp.h, sp.derived = t, mean, dt, True
        else:  # no derivative across a gap, an invalid sample or a restart
            sp.v_dot, sp.t_ref, sp.m_ref, sp.h, sp.derived = 0.0, t, mean, 0.0, False
        sp.t, sp.valid, sp.w_r, sp.w_l = t, True, w_r, w_l
        return True

    def update_slope(self, t: float, fx: float, *, now: float | None = None) -> bool:
        """A measured forward specific force f_x [m/s^2] at t [s]; True if accepted.

        False (ignored) if f_x is not finite or the stamp is refused (as for :meth:`update_speeds`).
        """
        ok, forget = self._admit(t, self._slope.t, now)
        if forget:
            self._slope = _Slope()
        if not (ok and math.isfinite(fx)):
            return False
        sl, p = self._slope, self.params
        fx = _saturate(fx, p.gravity + p.accel_max)
        known = self._speed_known(t) and self._speeds.derived
        v_dot = self._speeds.v_dot if known else 0.0
        restart = sl.s is None or t - sl.t > p.slope_max_age or (sl.provisional and known)
        lag = p.accel_filter + 0.5 * min(self._speeds.h, p.speed_max_age)
        sl.fx = fx if restart else _blend(sl.fx, fx, t - sl.t, lag)
        raw = _saturate((sl.fx - v_dot) / p.gravity, 1.0)
        sl.s = raw if restart or sl.s is None else _blend(sl.s, raw, t - sl.t, p.slope_filter)
        sl.t, sl.provisional = t, not known or (sl.provisional and not restart)
        return True

    def update_mass(self, t: float, mass: float, *, now: float | None = None) -> bool:
        """The load [kg] the controller announced at t [s]; True if accepted (see the module docstring).

        False (ignored, the last one stays) if ``mass`` is not finite or the stamp is refused as for
        :meth:`update_speeds`. An accepted mass is clamped to [0, ``mass``].
        """
        ok, forget = self._admit(t, self._mass.t, now)
        if forget:
            self._mass = _Mass()
        if not (ok and isinstance(mass, numbers.Real) and math.isfinite(mass)):
            return False
        m = min(max(float(mass), 0.0), self.params.mass)
        self._mass = _Mass(t, m, self._mass.m)
        return True

    def mass(self, t: float) -> float:
        """The mass [kg] the compensation envelope is for at t [s] (see the module docstring)."""
        p, ms = self.params, self._mass
        if ms.m is not None and math.isfinite(t):
            age = t - ms.t
            if -age <= p.max_future and age <= p.mass_max_age:
                return ms.m if ms.prev is None else max(ms.m, ms.prev)
        return min(p.mass if p.model_mass is None else p.model_mass, p.mass)

    def reset(self) -> None:
        """Forget the measurements (speeds unknown, envelope {0}, no announced load); the counts stay."""
        self._speeds = _Speeds()
        self._slope = _Slope()
        self._mass = _Mass()

    # -- what the invariant allows -------------------------------------------------------------
    def _speed_known(self, t: float) -> bool:
        sp, p = self._speeds, self.params
        if not (sp.valid and math.isfinite(t)):
            return False
        age = t - sp.t
        return age <= p.speed_max_age and -age <= p.max_future

    def speeds(self, t: float) -> tuple[float, float] | None:
        """The freshest measured wheel speeds [rad/s] at t [s], or None if unknown (see the module docstring)."""
        if not self._speed_known(t):
            return None
        return self._speeds.w_r, self._speeds.w_l

    def envelope(self, t: float) -> Envelope:
        """The compensation envelope [N m] at t [s] (see the module docstring)."""
        p = self.params
        sl = self._slope
        if p.mode is Mode.PASSIVE or sl.s is None or not math.isfinite(t):
            return Envelope()
        age = t - sl.t
        if -age > p.max_future:
            return Envelope()
        scale = 1.0
        if age > p.slope_max_age:
            scale = 0.0 if p.slope_ramp <= 0 else max(0.0, 1.0 - (age - p.slope_max_age) / p.slope_ramp)
        if scale <= 0.0:
            return Envelope()
        unit = 0.5 * self.mass(t) * p.gravity * p.wheel_radius * scale
        # standing: the need alone, up to rounding (the guidance computes the same torque another way)
        need_lo, need_hi = unit * min(0.0, sl.s), unit * max(0.0, sl.s)
        return Envelope(unit * min(0.0, sl.s - p.slope_margin), unit * max(0.0, sl.s + p.slope_margin),
                        need_lo * (1.0 + STAND_ALLOWANCE) - _ROUNDING_ABS,
                        need_hi * (1.0 + STAND_ALLOWANCE) + _ROUNDING_ABS)

    # -- the command -------------------------------------------------------------------------
    def govern(self, t: float, tau_r: float, tau_l: float, hold: bool = False) -> Governed:
        """The command (torques [N m], holding brake) as the invariant allows it at t [s]."""
        c = self._counts
        c.governed += 1
        p = self.params
        if not (math.isfinite(tau_r) and math.isfinite(tau_l)):
            c.non_finite += 1
            return self._count(Governed(0.0, 0.0, True, ('non_finite',)), 0.0)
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
                limited = abs(tau) > p.torque_limit and abs(gov) == p.torque_limit
                reasons.append('limit' if limited else 'dissipative')
            out.append(gov)
        return self._count(Governed(out[0], out[1], bool(hold), tuple(dict.fromkeys(reasons))), worst)

    def _count(self, g: Governed, clip: float) -> Governed:
        if g.clipped:
            c = self._counts
            c.clipped += 1
            c.max_clip = max(c.max_clip, clip)
            for r in g.clipped:
                setattr(c, r, getattr(c, r) + (r in ('limit', 'dissipative')))
                if r not in self._logged:
                    self._logged.add(r)
                    _log.warning('safety governor clipped a command (%s); further clips are counted, not logged',
                                 r)
        return g

    @property
    def counts(self) -> dict[str, float]:
        """Per command: governed, clipped (in all, and by reason), and the largest clip [N m].

        ``limit``/``dissipative``: commands with a wheel clipped for that reason; ``unknown_speed``:
        commands with finite torques governed while the speed was unknown (zero torque and hold,
        clipped unless they asked for exactly that); ``non_finite``: commands with a non-finite torque
        (always clipped). ``max_clip`` is the largest |governed - commanded| [N m] of a finite command.
        """
        c = self._counts
        return {'governed': c.governed, 'clipped': c.clipped, 'limit': c.limit, 'dissipative': c.dissipative,
                'unknown_speed': c.unknown_speed, 'non_finite': c.non_finite, 'max_clip': c.max_clip}
