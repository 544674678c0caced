"""Tests of the safety governor (control/safety.py): regressions, plain unit tests, and the invariant's properties."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.law import gravity_torque
from walkassist_ros.control.params import Config, Mode, RobotParams
from walkassist_ros.control.safety import MIN_ACCEL_DT, Envelope, Governed, GovernorParams, SafetyGovernor
from walkassist_ros.control.terrain import terrain_from_config
from walkassist_ros.sim.walk import run_walk

P = GovernorParams()
UNIT = 0.5 * P.mass * P.gravity * P.wheel_radius  # gravity torque per wheel [N m] per unit of sin(pitch)


# -- regressions: each failed on the governor as first merged ------------------------------------------------


def test_future_sample_does_not_decide_earlier_commands() -> None:
    """A sample stamped after the command's time (the issue's -40 rad/s 90 ms ahead) gives zero torque and hold."""
    gov = SafetyGovernor()
    gov.update_speeds(0.0, 5.0, 5.0)
    gov.update_speeds(0.09, -40.0, -40.0)
    g = gov.govern(0.01, 10.0, 10.0)
    assert (g.tau_r, g.tau_l, g.hold) == (0.0, 0.0, True)
    assert g.clipped == ('unknown_speed',)


def test_future_sample_refused_against_now() -> None:
    """With the receiver's clock, a sample beyond max_future is refused and the real samples decide."""
    gov = SafetyGovernor()
    assert gov.update_speeds(0.0, 5.0, 5.0, now=0.0)
    assert not gov.update_speeds(0.09, -40.0, -40.0, now=0.0)
    assert gov.update_speeds(0.01, 5.0, 5.0, now=0.01)
    g = gov.govern(0.01, 10.0, 10.0)
    assert g.tau_r == g.tau_l == 0.0  # rolling forwards on flat ground: no forward torque
    assert not gov.update_slope(0.5, 9.0, now=0.01)
    assert gov.envelope(0.5) == gov.envelope(0.01)


def test_clock_going_back_forgets_samples_from_its_future() -> None:
    """After the receiver's clock jumps back, samples stamped in its future are forgotten, not kept as freshest."""
    gov = SafetyGovernor()
    assert gov.update_speeds(10.0, -3.0, -3.0, now=10.0)
    assert gov.update_slope(10.0, 0.0, now=10.0)
    assert gov.update_speeds(1.0, 2.0, 2.0, now=1.0)
    assert gov.speeds(1.0) == (2.0, 2.0)
    assert gov.govern(1.0, 5.0, 5.0).tau_r == 0.0  # w = 2 > 0: only braking on flat ground
    assert gov.update_slope(1.0, 0.0, now=1.0)


def test_nan_speed_makes_the_speed_unknown() -> None:
    """A newer non-finite speed sample makes the speed unknown at once (the docstring's rule), not the old one's."""
    gov = SafetyGovernor()
    gov.update_speeds(0.0, 1.0, 1.0)
    assert not gov.update_speeds(0.01, math.nan, 1.0)
    assert gov.speeds(0.01) is None
    g = gov.govern(0.01, -1.0, -1.0)
    assert (g.tau_r, g.tau_l, g.hold) == (0.0, 0.0, True)
    assert not gov.update_speeds(0.005, 1.0, 1.0)  # older than the invalid sample: still refused
    assert gov.update_speeds(0.02, 1.0, 1.0)
    assert gov.govern(0.02, -1.0, -1.0).tau_r == -1.0


def test_huge_speeds_do_not_poison_the_envelope() -> None:
    """Speeds near the float range (their sum overflows) leave v_dot finite: the flat-ground envelope stays small."""
    gov = SafetyGovernor()
    for t, w in ((0.0, 1e308), (0.01, -1e308), (0.02, 0.0)):
        gov.update_speeds(t, w, w)
    gov.update_slope(0.02, 0.0)
    gov.update_speeds(0.025, 5.0, 5.0)
    env = gov.envelope(0.025)
    bound = UNIT * (P.slope_margin + P.accel_max / P.gravity)
    assert math.isfinite(env.lo) and math.isfinite(env.hi)
    assert -bound <= env.lo <= env.hi <= bound
    assert gov.govern(0.025, 10.0, 10.0).tau_r <= bound


def test_tiny_dt_does_not_open_the_envelope() -> None:
    """Two speed samples 1 ns apart (unfiltered v_dot) do not make a huge v_dot that opens the envelope."""
    gov = SafetyGovernor(GovernorParams(accel_filter=0.0))
    gov.update_speeds(0.0, 1.0, 1.0)
    gov.update_speeds(1e-9, 0.999, 0.999)
    gov.update_slope(1e-9, 0.0)
    assert gov.envelope(1e-9).hi == pytest.approx(UNIT * P.slope_margin)
    assert gov.govern(1e-9, 9.0, 9.0).tau_r == pytest.approx(UNIT * P.slope_margin)


def test_stale_v_dot_does_not_open_the_envelope() -> None:
    """Slope readings while the speed is unknown assume the held walker stands (v_dot = 0), not the last v_dot."""
    gov = SafetyGovernor(GovernorParams(accel_filter=0.0))
    gov.update_speeds(0.0, 1.0, 1.0)
    gov.update_speeds(0.01, 0.8, 0.8)  # braking hard, then the speeds stop
    for k in range(2, 100):
        gov.update_slope(k * 0.01, 0.0)  # flat ground
    gov.update_speeds(1.0, 0.0, 0.0)  # standing
    assert gov.envelope(1.0).hi == pytest.approx(UNIT * P.slope_margin)
    assert gov.envelope(1.0).stand_hi == pytest.approx(0.0, abs=1e-6)
    assert gov.govern(1.0, 1.0, 1.0).tau_r == pytest.approx(0.0, abs=1e-6)  # standing: the need alone, none


def test_a_standing_walker_is_never_set_moving() -> None:
    """Standing on flat ground, any command gives at most the measured need (zero), never the margin."""
    gov = SafetyGovernor()
    for k in range(50):
        gov.update_speeds(k * 0.01, 0.0, 0.0)
        gov.update_slope(k * 0.01, 0.0)
    assert gov.envelope(0.49).hi == pytest.approx(UNIT * P.slope_margin)
    g = gov.govern(0.49, 10.0, -10.0)
    assert g.tau_r == pytest.approx(0.0, abs=1e-9) and g.tau_l == pytest.approx(0.0, abs=1e-9)
    assert g.clipped


def test_slope_reading_before_any_speed_is_provisional() -> None:
    """Readings before v_dot is known (a walker pushed from rest, imu first) stop counting once it is known."""
    a, r = 0.7, P.wheel_radius
    gov = SafetyGovernor()
    ratios = []
    for k in range(40):
        t = k * 0.01
        gov.update_slope(t, a)  # flat ground: the accelerometer reads the push
        gov.update_speeds(t, a * t / r, a * t / r)
        ratios.append(gov.envelope(t).hi / (UNIT * P.slope_margin))
    assert ratios[0] == pytest.approx(1.0 + a / P.gravity / P.slope_margin)  # provisional: v_dot = 0
    assert all(x == pytest.approx(1.0) for x in ratios[2:])  # the first reading with a known v_dot restarts


def _accelerate(a: float, rise: float, t_end: float = 3.0) -> tuple[float, float]:
    """Walk on flat ground, accelerating at a [m/s^2] from t = 0.5 s (reached over rise [s]): worst and last |G|."""
    r = P.wheel_radius
    gov = SafetyGovernor()
    worst = last = 0.0
    for k in range(round(t_end / 0.01)):
        for t, imu in ((k * 0.01, False), (k * 0.01 + 0.001, True)):
            x = t - 0.5
            if x < 0.0:
                acc = v = 0.0
            elif x < rise:
                acc, v = a * x / rise, a * x * x / (2.0 * rise)
            else:
                acc, v = a, a * (x - rise / 2.0)
            if imu:
                gov.update_slope(t, acc)  # the accelerometer on flat ground reads only the acceleration
            else:
                gov.update_speeds(t, v / r, v / r)
        env = gov.envelope(k * 0.01 + 0.002)
        last = max(env.hi, -env.lo)
        worst = max(worst, last)
    return worst, last


@pytest.mark.parametrize(('a', 'rise'), [(0.5, 0.1), (1.0, 0.1), (2.0, 0.2), (1.0, 0.0)])
def test_accelerating_on_flat_ground_stays_within_the_margin(a: float, rise: float) -> None:
    """Accelerating on flat ground: the v_dot compensation keeps the envelope at the margin (transients within 15 %)."""
    worst, last = _accelerate(a, rise)
    assert last == pytest.approx(UNIT * P.slope_margin, rel=1e-6)  # steady acceleration: exactly the margin
    tolerance = 1.15 if rise > 0.0 else 1.3  # a step of acceleration: the finite difference lags by one sample
    assert worst <= UNIT * P.slope_margin * tolerance
    assert worst < UNIT * a / P.gravity  # without the compensation it would open by a / g


def test_counts_are_per_command() -> None:
    """A command clipped on both wheels counts once in clipped and once under its reason."""
    gov = SafetyGovernor()
    gov.update_speeds(0.0, 1.0, 1.0)
    g = gov.govern(0.0, 5.0, 5.0)
    assert g.clipped == ('dissipative',)
    c = gov.counts
    assert (c['governed'], c['clipped'], c['dissipative'], c['limit']) == (1, 1, 1, 0)
    g = gov.govern(0.0, -20.0, 5.0)
    assert g.clipped == ('limit', 'dissipative')
    c = gov.counts
    assert (c['governed'], c['clipped'], c['dissipative'], c['limit']) == (2, 2, 2, 1)


@pytest.mark.parametrize('kwargs', [
    {'mass': 1e300, 'gravity': 1e300},  # the gravity torque per unit slope overflows
    {'torque_limit': True},  # a bool is not a number here
    {'mode': 'bogus'},
    {'accel_max': -1.0},
    {'max_future': math.nan},
])
def test_params_refuse_values_that_disable_the_envelope(kwargs: dict) -> None:
    """Parameters that would make the envelope non-finite, or are not numbers or modes, are refused."""
    with pytest.raises(ParameterError, match='governor'):
        GovernorParams(**kwargs)
    assert GovernorParams(mode='passive').mode is Mode.PASSIVE


# -- plain unit tests ---------------------------------------------------------------------------------------


@pytest.mark.parametrize('alpha', [-0.15, -0.05, 0.0, 0.08, 0.15])
@pytest.mark.parametrize('v', [0.0, 0.4])
def test_envelope_contains_law_13_on_a_constant_slope(alpha: float, v: float) -> None:
    """On a constant slope the envelope holds law (13)'s gravity torque at every heading: nominal commands pass."""
    robot = RobotParams()
    params = GovernorParams(mass=robot.mass, wheel_radius=robot.wheel_radius, gravity=robot.gravity)
    for theta in [k * math.pi / 12 for k in range(-12, 12)]:
        gov = SafetyGovernor(params)
        g_13 = gravity_torque(theta, alpha, robot)
        w = v / robot.wheel_radius
        for k in range(40):  # 0.4 s at 100 Hz, walking at constant speed v
            t = k * 0.01
            gov.update_speeds(t, w, w)
            gov.update_slope(t + 0.002, robot.gravity * math.sin(theta) * math.sin(alpha))
        t = 0.395
        env = gov.envelope(t)
        assert env.lo <= g_13 <= env.hi
        assert env.hi - max(g_13, 0.0) <= UNIT * params.slope_margin * 1.0001  # and not wider than the margin
        for gain in (0.0, 0.5, 1.0):  # law (13): -K w + gravity torque, any brake gain
            tau = -gain * w + g_13
            g = gov.govern(t, tau, tau, hold=v == 0.0)
            assert (g.tau_r, g.tau_l, g.clipped) == (tau, tau, ())


@pytest.mark.parametrize('scenario', ['s_shape', 'turn_around'])
def test_paper_runs_pass_the_governor_unchanged(scenario: str) -> None:
    """The S-shaped and turn-around runs' commands (slopes, turns, holds) pass the governor unchanged."""
    config = Config()
    robot = config.robot
    run = run_walk(scenario, config)
    log = run.log
    terrain = terrain_from_config(config.terrain, config.base_dir)
    gov = SafetyGovernor(GovernorParams(torque_limit=config.guidance.torque_limit, mass=robot.mass,
                                        wheel_radius=robot.wheel_radius, gravity=robot.gravity))
    t, v, omega, theta = log['t'], log['v'], log['omega'], log['theta']
    v_dot = np.gradient(v, t)
    b, r = robot.half_track, robot.wheel_radius
    for i in range(len(t)):
        alpha = math.atan(terrain.eval_scalar(log['y'][i])[1])
        gov.update_speeds(t[i], (v[i] + b * omega[i]) / r, (v[i] - b * omega[i]) / r)
        gov.update_slope(t[i], robot.gravity * math.sin(theta[i]) * math.sin(alpha) + v_dot[i])
        g = gov.govern(t[i], log['tau_r'][i], log['tau_l'][i])
        assert not g.clipped, (t[i], g)
    assert gov.counts['governed'] == len(t) > 1000


def test_slope_ramp_after_a_stale_reading() -> None:
    """A stale slope holds the envelope for slope_max_age, shrinks it linearly over slope_ramp, then gives {0}."""
    params = GovernorParams(slope_max_age=0.1, slope_ramp=0.5)
    gov = SafetyGovernor(params)
    gov.update_slope(0.0, 0.1 * params.gravity)  # uphill, v_dot = 0 (no speed: held)
    full = gov.envelope(0.0)
    assert full.lo == 0.0 and full.hi == pytest.approx(UNIT * (0.1 + params.slope_margin))
    assert gov.envelope(0.1) == full
    for frac in (0.1, 0.5, 0.9):
        env = gov.envelope(0.1 + frac * 0.5)
        assert env.hi == pytest.approx(full.hi * (1.0 - frac)) and env.lo == 0.0
    assert gov.envelope(0.6) == gov.envelope(100.0) == gov.envelope(math.nan) == Envelope()
    assert gov.envelope(-params.max_future) == full  # a reading up to max_future ahead still counts
    assert gov.envelope(-2 * params.max_future) == Envelope()  # one from further ahead does not
    assert not gov.update_slope(2.0, math.nan)  # a non-finite reading is ignored: still stale
    assert gov.envelope(2.0) == Envelope()
    assert gov.update_slope(2.0, 0.05 * params.gravity)  # a fresh reading restarts the filters at once
    assert gov.envelope(2.0).hi == pytest.approx(UNIT * (0.05 + params.slope_margin))
    passive = SafetyGovernor(GovernorParams(mode=Mode.PASSIVE))
    passive.update_slope(1.0, 0.1 * params.gravity)
    assert passive.envelope(1.0) == Envelope()


def test_unknown_speed_gives_zero_torque_and_hold() -> None:
    """No sample, a stale one, NaN time or a NaN torque: zero torque and the holding brake."""
    gov = SafetyGovernor()
    assert gov.govern(0.0, 1.0, -1.0) == Governed(0.0, 0.0, True, ('unknown_speed',))
    assert gov.govern(0.0, 0.0, 0.0, hold=True) == Governed(0.0, 0.0, True, ())  # already the safe state
    gov.update_speeds(0.0, 1.0, 1.0)
    assert gov.govern(0.0, -1.0, -1.0) == Governed(-1.0, -1.0, False, ())
    assert gov.govern(P.speed_max_age, -1.0, -1.0).tau_r == -1.0
    assert gov.govern(P.speed_max_age + 1e-6, -1.0, -1.0) == Governed(0.0, 0.0, True, ('unknown_speed',))
    assert gov.govern(math.nan, -1.0, -1.0) == Governed(0.0, 0.0, True, ('unknown_speed',))
    assert gov.govern(0.0, math.nan, -1.0) == Governed(0.0, 0.0, True, ('non_finite',))
    gov.reset()
    assert gov.speeds(0.0) is None
    c = gov.counts
    assert (c['governed'], c['clipped'], c['unknown_speed'], c['non_finite']) == (7, 4, 4, 1)
    assert c['max_clip'] == 1.0


def test_v_dot_restarts_after_a_gap() -> None:
    """The v_dot estimate does not reach across a gap: a walker that stopped during an outage reads flat as flat."""
    gov = SafetyGovernor(GovernorParams(accel_filter=0.0))
    gov.update_speeds(0.0, 20.0, 20.0)
    gov.update_speeds(1.0, 0.0, 0.0)  # 1 s later, standing: no -1.2 m/s^2 from the difference over the gap
    gov.update_slope(1.0, 0.0)
    assert gov.envelope(1.0).hi == pytest.approx(UNIT * P.slope_margin)


# -- the load: the envelope is for the announced mass, never beyond the configured payload ---------------------

_LOADED = GovernorParams(mass=50.0, model_mass=30.0, mass_max_age=1.0)
_UNIT_KG = 0.5 * P.gravity * P.wheel_radius  # gravity torque per wheel [N m] per kg per unit of sin(pitch)


def _loaded(*loads: tuple[float, float]) -> SafetyGovernor:
    gov = SafetyGovernor(_LOADED)
    gov.update_speeds(0.0, 5.0, 5.0)
    gov.update_slope(0.0, 0.1 * P.gravity)
    for t, m in loads:
        gov.update_mass(t, m)
    return gov


def test_without_an_announced_load_the_envelope_is_the_models() -> None:
    """No load announced: the envelope is robot.mass's (model_mass), not the payload bound's."""
    gov = _loaded()
    assert gov.mass(0.0) == 30.0
    assert gov.envelope(0.0).hi == pytest.approx(_UNIT_KG * 30.0 * (0.1 + P.slope_margin))
    assert SafetyGovernor(GovernorParams(mass=40.0)).mass(0.0) == 40.0  # no model_mass: mass, as before


@pytest.mark.parametrize('rogue', [1e9, math.inf, 1e308, 600.0])
def test_a_rogue_load_never_widens_the_envelope_beyond_the_payload(rogue: float) -> None:
    """An announced 1e9 kg (or inf, ignored) gives at most the configured robot.mass + max_payload."""
    gov = _loaded((0.0, rogue))
    assert gov.mass(0.0) <= 50.0
    assert gov.envelope(0.0).hi <= _UNIT_KG * 50.0 * (0.1 + P.slope_margin) * (1 + 1e-12)
    g = gov.govern(0.0, 10.0, 10.0)  # a driving command: clipped to the capped envelope
    assert g.tau_r <= _UNIT_KG * 50.0 * (0.1 + P.slope_margin) * (1 + 1e-12)


def test_a_nan_load_is_ignored_and_the_last_one_stays() -> None:
    """A NaN (or inf) announced load is refused; the envelope stays the one of the last good load."""
    gov = _loaded((0.0, 39.0))
    assert not gov.update_mass(0.1, math.nan) and not gov.update_mass(0.1, -math.inf)
    assert gov.mass(0.1) == 39.0


def test_a_stale_load_falls_back_to_the_model() -> None:
    """An announced load older than mass_max_age no longer counts: robot.mass again."""
    gov = _loaded((0.0, 45.0))
    assert gov.mass(1.0) == 45.0
    assert gov.mass(1.0 + 1e-6) == 30.0
    assert gov.mass(-2 * P.max_future) == 30.0  # nor one stamped ahead of the command's time


def test_the_larger_of_the_last_two_loads_counts() -> None:
    """The controller applies a mass a step after announcing it: the governor allows the larger of the last two."""
    gov = _loaded((0.0, 45.0), (0.25, 35.0))
    assert gov.mass(0.25) == 45.0
    gov.update_mass(0.5, 32.0)
    assert gov.mass(0.5) == 35.0
    gov.update_mass(0.75, -3.0)  # below zero: clamped to 0 (a lighter envelope is the safe side)
    assert gov.mass(0.75) == 32.0
    gov.update_mass(1.0, 0.0)
    assert gov.mass(1.0) == 0.0 and gov.envelope(1.0).hi == 0.0
    gov.reset()
    assert gov.mass(1.0) == 30.0


def test_a_light_load_narrows_the_envelope() -> None:
    """An announced 18 kg walker gets the compensation of 18 kg: a command for 30 kg is clipped to it."""
    gov = _loaded((0.0, 18.0))
    need_30 = _UNIT_KG * 30.0 * 0.1
    g = gov.govern(0.0, need_30 + 0.05, need_30 + 0.05)
    assert g.clipped == ('dissipative',) and g.tau_r == pytest.approx(_UNIT_KG * 18.0 * (0.1 + P.slope_margin))


# -- the invariant, written once ----------------------------------------------------------------------------
#
# An independent statement of what the governor may output, from the operations alone (it does not call
# the governor's allowed_interval, envelope or filters). The filters are not re-implemented: each is a
# convex combination, so their outputs lie in the hull of their inputs since their last restart, and the
# invariant bounds the envelope by that hull. For every command it gives, per wheel, an *outer* interval
# (every output must lie in it) and an *inner* one (every command in it must pass unchanged).

TOL = 1e-9  # relative rounding allowance of the filters


def _clamp(x: float, bound: float) -> float:
    return max(-bound, min(bound, x))


class Invariant:
    """The safety invariant of docs/safety_invariant.md as a checker fed the same operations as the governor."""

    def __init__(self, p: GovernorParams) -> None:
        """A checker for a governor with parameters p."""
        self.p = p
        self.reset()

    def reset(self) -> None:
        """Forget the measurements (what SafetyGovernor.reset does)."""
        self.speed: tuple[float, bool, float, float] | None = None  # freshest recorded (t, valid, w_r, w_l)
        self.segment: list[tuple[float, float]] = []  # (t, mean wheel speed) since v_dot last restarted
        self.acc: tuple[float, float] | None = None  # hull of the saturated finite differences in the segment
        self.slope_t = -math.inf
        self.fx = (0.0, 0.0)  # hull of the saturated f_x since the filters last restarted
        self.s: tuple[float, float] | None = None  # hull of the raw slopes since then
        self.provisional = False  # whether a reading since then came without a known v_dot
        self.load: tuple[float, float, float | None] | None = None  # latest announced (t, m, previous m)

    def _admit(self, t: float, last: float, now: float | None) -> tuple[bool, bool]:
        """(admitted, forget the stream) for a stamp t [s]: the time-order rules."""
        if not math.isfinite(t) or (now is not None and not math.isfinite(now)):
            return False, False
        forget = now is not None and last > now + self.p.max_future
        if forget:
            last = -math.inf
        return t > last and (now is None or t <= now + self.p.max_future), forget

    def speed_known(self, t: float) -> tuple[float, float] | None:
        """The wheel speeds [rad/s] that decide a command at t [s], or None (unknown)."""
        if self.speed is None or not self.speed[1] or not math.isfinite(t):
            return None
        age = t - self.speed[0]
        if age > self.p.speed_max_age or -age > self.p.max_future:
            return None
        return self.speed[2], self.speed[3]

    def update_speeds(self, t: float, w_r: float, w_l: float, now: float | None) -> bool:
        """What update_speeds must return; records the sample as the governor must."""
        p = self.p
        ok, forget = self._admit(t, self.speed[0] if self.speed else -math.inf, now)
        if forget:
            self.speed, self.segment, self.acc = None, [], None
        if not ok:
            return False
        if not (math.isfinite(w_r) and math.isfinite(w_l)):
            self.speed, self.segment, self.acc = (t, False, 0.0, 0.0), [], None
            return False
        if self.speed is None or not self.speed[1] or t - self.speed[0] > p.speed_max_age:
            self.segment, self.acc = [], None
        mean = 0.5 * w_r + 0.5 * w_l
        for t0, m0 in self.segment:
            if t - t0 >= MIN_ACCEL_DT:
                a = _clamp(p.wheel_radius * ((mean - m0) / (t - t0)), p.accel_max)
                self.acc = (a, a) if self.acc is None else (min(self.acc[0], a), max(self.acc[1], a))
        self.segment.append((t, mean))
        self.speed = (t, True, w_r, w_l)
        return True

    def update_slope(self, t: float, fx: float, now: float | None) -> bool:
        """What update_slope must return; widens the slope hull as the reading may."""
        p = self.p
        ok, forget = self._admit(t, self.slope_t, now)
        if forget:
            self.slope_t, self.s = -math.inf, None
        if not (ok and math.isfinite(fx)):
            return False
        fx = _clamp(fx, p.gravity + p.accel_max)
        known = self.speed_known(t) is not None and self.acc is not None
        v_lo, v_hi = self.acc if known and self.acc is not None else (0.0, 0.0)  # unknown: provisional, 0
        if self.s is None or t - self.slope_t > p.slope_max_age or (self.provisional and known):
            self.fx, s_lo, s_hi, self.provisional = (fx, fx), math.inf, -math.inf, False
        else:
            self.fx, (s_lo, s_hi) = (min(self.fx[0], fx), max(self.fx[1], fx)), self.s
        self.provisional = self.provisional or not known
        raw_lo = _clamp((self.fx[0] - v_hi) / p.gravity, 1.0)
        raw_hi = _clamp((self.fx[1] - v_lo) / p.gravity, 1.0)
        self.s = (min(s_lo, raw_lo), max(s_hi, raw_hi))
        self.slope_t = t
        return True

    def update_mass(self, t: float, m: float, now: float | None) -> bool:
        """What update_mass must return; records the announced load as the governor must."""
        ok, forget = self._admit(t, self.load[0] if self.load else -math.inf, now)
        if forget:
            self.load = None
        if not (ok and math.isfinite(m)):
            return False
        self.load = (t, max(0.0, min(m, self.p.mass)), self.load[1] if self.load else None)
        return True

    def mass(self, t: float) -> float:
        """The mass [kg] of the envelope at t: the larger of the last two fresh announced, else the model's."""
        p = self.p
        if self.load is not None and math.isfinite(t) and -p.max_future <= t - self.load[0] <= p.mass_max_age:
            return max(self.load[1], self.load[1] if self.load[2] is None else self.load[2])
        return min(p.mass if p.model_mass is None else p.model_mass, p.mass)

    def envelopes(self, t: float, margin: bool = True) -> tuple[tuple[float, float], tuple[float, float]]:
        """(outer, inner) bounds [N m] on the compensation envelope at t [s] (standing: without the margin)."""
        p = self.p
        if p.mode is Mode.PASSIVE or self.s is None or not math.isfinite(t) or self.slope_t - t > p.max_future:
            return (0.0, 0.0), (0.0, 0.0)
        age = t - self.slope_t
        scale = 1.0 if age <= p.slope_max_age else (
            0.0 if p.slope_ramp == 0.0 else max(0.0, 1.0 - (age - p.slope_max_age) / p.slope_ramp))
        k = 0.5 * self.mass(t) * p.gravity * p.wheel_radius * scale
        s_lo, s_hi = self.s
        if not margin:  # standing: the need alone, with the governor's allowance (5 %, 1e-9 N m)
            return ((k * min(0.0, s_lo) * (1 + 0.05) - 1e-9, k * max(0.0, s_hi) * (1 + 0.05) + 1e-9),
                    (k * min(0.0, s_hi), k * max(0.0, s_lo)))
        m = p.slope_margin
        return ((k * min(0.0, s_lo - m), k * max(0.0, s_hi + m)),
                (k * min(0.0, s_hi - m), k * max(0.0, s_lo + m)))

    def allowed(self, t: float) -> list[tuple[float, tuple[float, float], tuple[float, float]]] | None:
        """Per wheel (w, outer, inner) intervals [N m] of torque at t [s]; None: only zero torque and hold."""
        speeds = self.speed_known(t)
        if speeds is None:
            return None
        p = self.p
        big = p.torque_limit
        out = []
        moving, standing = self.envelopes(t), self.envelopes(t, margin=False)
        for w in speeds:
            bounds = []
            for g_lo, g_hi in (moving if abs(w) > p.standstill_speed else standing):
                lo = -big if w > p.standstill_speed else max(-big, g_lo)  # beyond G only braking
                hi = big if w < -p.standstill_speed else min(big, g_hi)
                bounds.append((lo, hi))
            out.append((w, bounds[0], bounds[1]))
        return out


# -- property-based tests over sequences of operations ------------------------------------------------------
#
# A sequence is a start time and a list of operations in a small language, resolved against a running
# clock and the parameters so that stamps can be duplicates, out of order, exactly on a freshness bound
# or special floats, and torques exactly on an edge of the allowed set:
#   ('advance', dt)                          the clock moves by dt [s] (forwards or back)
#   ('speeds', stamp, w_r, w_l, now)         update_speeds
#   ('slope', stamp, f_x, now)               update_slope
#   ('mass', stamp, m, now)                  update_mass (m a float or ('cap', f): f times params.mass)
#   ('govern', stamp, tau_r, tau_l, hold)    govern, then checked against the invariant and re-governed
#   ('reset',)
# stamp: ('rel', dt) clock + dt; ('abs', t); ('last',) the stream's previous stamp; ('bound', name, f)
# clock + f * params.name. now: None, ('rel', dt) or ('abs', t). A speed is a float or ('ws', f) (f times
# standstill_speed) or ('walk', v, dv) (wheel speeds (v +- dv) / r [m/s]); a torque a float, ('L', f) (f
# times torque_limit), ('edge', set, i, eps) (the invariant's outer or inner interval's end i plus eps
# [N m]) or ('law', K, s) (law (13): -K w + (1/2) m g r s on each wheel's last measured speed).

NAN, INF = math.nan, math.inf
SPECIAL = [NAN, INF, -INF, 1e308, -1e308, 5e-324, -5e-324, 0.0, -0.0, 1.7e9]


class Sequence:
    """Runs the operations on a governor and on the invariant side by side and checks every answer."""

    def __init__(self, p: GovernorParams, start: float) -> None:
        """A fresh governor and checker with parameters p, the clock at start [s]."""
        self.p = p
        self.gov = SafetyGovernor(p)
        self.inv = Invariant(p)
        self.clock = start
        self.last = {'speeds': start, 'slope': start, 'govern': start, 'mass': start}
        self.w = (0.0, 0.0)
        self.tally = dict.fromkeys(('governed', 'clipped', 'limit', 'dissipative', 'unknown_speed', 'non_finite'), 0)
        self.max_clip = 0.0
        unit = 0.5 * p.mass * p.gravity * p.wheel_radius
        self.tol = TOL * (p.torque_limit + unit * (1.0 + p.slope_margin))

    def stamp(self, spec: tuple, stream: str) -> float:
        kind = spec[0]
        if kind == 'rel':
            t = self.clock + spec[1]
        elif kind == 'abs':
            t = spec[1]
        elif kind == 'last':
            t = self.last[stream]
        else:
            t = self.clock + spec[2] * getattr(self.p, spec[1])
        self.last[stream] = t
        return t

    def now(self, spec: tuple | None) -> float | None:
        if spec is None:
            return None
        return self.clock + spec[1] if spec[0] == 'rel' else spec[1]

    def speed(self, spec: float | tuple, sign: float) -> float:
        if not isinstance(spec, tuple):
            return spec
        if spec[0] == 'ws':
            return spec[1] * self.p.standstill_speed
        return (spec[1] + sign * spec[2]) / self.p.wheel_radius

    def torque(self, spec: float | tuple, t: float, wheel: int) -> float:
        if not isinstance(spec, tuple):
            return spec
        if spec[0] == 'L':
            return spec[1] * self.p.torque_limit
        if spec[0] == 'law':
            return -spec[1] * self.w[wheel] + 0.5 * self.p.mass * self.p.gravity * self.p.wheel_radius * spec[2]
        allowed = self.inv.allowed(t)
        if allowed is None:
            return spec[3]
        _, outer, inner = allowed[wheel]
        return (outer if spec[1] == 'outer' else inner)[spec[2]] + spec[3]

    def run(self, ops: list[tuple]) -> None:
        """Every operation in turn, then the counts."""
        for op in ops:
            kind = op[0]
            if kind == 'advance':
                self.clock += op[1]
            elif kind == 'reset':
                self.gov.reset()
                self.inv.reset()
            elif kind == 'speeds':
                t, now = self.stamp(op[1], 'speeds'), self.now(op[4])
                w_r, w_l = self.speed(op[2], 1.0), self.speed(op[3], -1.0)
                self.w = (w_r, w_l)
                got = self.gov.update_speeds(t, w_r, w_l, now=now)
                assert got == self.inv.update_speeds(t, w_r, w_l, now), op
            elif kind == 'slope':
                t, now = self.stamp(op[1], 'slope'), self.now(op[3])
                got = self.gov.update_slope(t, op[2], now=now)
                assert got == self.inv.update_slope(t, op[2], now), op
            elif kind == 'mass':
                t, now = self.stamp(op[1], 'mass'), self.now(op[3])
                m = op[2][1] * self.p.mass if isinstance(op[2], tuple) else op[2]
                got = self.gov.update_mass(t, m, now=now)
                assert got == self.inv.update_mass(t, m, now), op
            else:
                t = self.stamp(op[1], 'govern')
                self.command(t, self.torque(op[2], t, 0), self.torque(op[3], t, 1), op[4])
        counts = self.gov.counts
        assert {k: counts[k] for k in self.tally} == self.tally
        assert counts['max_clip'] == self.max_clip

    def command(self, t: float, tau_r: float, tau_l: float, hold: object) -> None:
        """Govern once and check the output against the invariant; then govern the output again."""
        p, tol = self.p, self.tol
        allowed = self.inv.allowed(t)
        assert self.gov.speeds(t) == (None if allowed is None else (allowed[0][0], allowed[1][0]))
        env = self.gov.envelope(t)
        # the envelope's mass: the checker's, and never beyond the configured payload, whatever was announced
        assert self.gov.mass(t) == self.inv.mass(t) <= p.mass
        (o_lo, o_hi), (i_lo, i_hi) = self.inv.envelopes(t)
        assert o_lo - tol <= env.lo <= min(0.0, i_lo + tol) and max(0.0, i_hi - tol) <= env.hi <= o_hi + tol
        g = self.gov.govern(t, tau_r, tau_l, hold)
        out = (g.tau_r, g.tau_l)
        assert all(math.isfinite(x) and abs(x) <= p.torque_limit for x in out), g
        assert isinstance(g.hold, bool)
        self.tally['governed'] += 1
        if not (math.isfinite(tau_r) and math.isfinite(tau_l)):
            assert g == Governed(0.0, 0.0, True, ('non_finite',))
            self.tally['non_finite'] += 1
        elif allowed is None:  # the speed unknown: zero torque and the holding brake
            assert out == (0.0, 0.0) and g.hold
            unchanged = tau_r == 0.0 and tau_l == 0.0 and bool(hold)
            assert g.clipped == (() if unchanged else ('unknown_speed',))
            self.tally['unknown_speed'] += 1
        else:
            assert g.hold is bool(hold)  # a hold passes through, none is released
            for tau, o, (w, outer, inner) in zip((tau_r, tau_l), out, allowed):
                assert outer[0] - tol <= o <= outer[1] + tol, (tau, o, w, outer)
                if inner[0] + tol <= tau <= inner[1] - tol:
                    assert o == tau, (tau, o, w, inner)  # a command inside the allowed set passes unchanged
                if tau > inner[1]:
                    assert inner[1] - tol <= o <= tau  # clipped to the set's edge, not beyond
                if tau < inner[0]:
                    assert tau <= o <= inner[0] + tol
                if p.mode is Mode.PASSIVE:
                    assert o * w <= 0.0  # brakes only take energy out
                    assert o == 0.0 or abs(w) > p.standstill_speed  # and do nothing at standstill
            assert bool(g.clipped) == (out != (tau_r, tau_l))
            assert set(g.clipped) <= {'limit', 'dissipative'}
            limited = any(abs(x) > p.torque_limit and abs(o) == p.torque_limit for x, o in zip((tau_r, tau_l), out))
            assert ('limit' in g.clipped) == limited  # the torque limit named only where it was the bound
        if math.isfinite(tau_r) and math.isfinite(tau_l):
            self.max_clip = max(self.max_clip, abs(out[0] - tau_r), abs(out[1] - tau_l))
        self.tally['clipped'] += bool(g.clipped)
        for reason in ('limit', 'dissipative'):
            self.tally[reason] += reason in g.clipped
        again = self.gov.govern(t, g.tau_r, g.tau_l, g.hold)  # idempotent: the output is inside the set
        assert (again.tau_r, again.tau_l, again.hold, again.clipped) == (g.tau_r, g.tau_l, g.hold, ())
        self.tally['governed'] += 1
        self.tally['unknown_speed'] += allowed is None


def _params(mode: st.SearchStrategy) -> st.SearchStrategy:
    """Random valid GovernorParams, in the given mode (Hypothesis's floats favour the bounds)."""
    f = st.floats
    return st.builds(
        GovernorParams, mode=mode, torque_limit=f(1e-3, 1e6), mass=f(0.0, 500.0), wheel_radius=f(1e-3, 2.0),
        gravity=f(1.0, 30.0), standstill_speed=f(0.0, 1.0), slope_margin=f(0.0, 1.0), speed_max_age=f(1e-3, 1.0),
        slope_max_age=f(1e-3, 2.0), slope_ramp=f(0.0, 3.0), accel_filter=f(0.0, 1.0), slope_filter=f(0.0, 1.0),
        accel_max=f(0.0, 20.0), max_future=f(0.0, 0.1), model_mass=st.one_of(st.none(), f(0.0, 600.0)),
        mass_max_age=f(1e-3, 2.0))


# Each argument is one or two draws (a float, or one of a list of hostile specials), to keep generation fast.
_BOUNDS = [('bound', name, k) for name in ('speed_max_age', 'slope_max_age', 'max_future')
           for k in (-1.0, 1.0, -1.0 - 1e-9, 1.0 + 1e-9, -1.0 + 1e-9, 1.0 - 1e-9, -2.0, 2.0)]
_STAMP = st.one_of(st.floats(-0.12, 0.12).map(lambda dt: ('rel', dt)), st.sampled_from(
    [('rel', x) for x in (0.0, 0.0, 1e-9, -1e-9, 5e-4, 1e-3, -0.01)] + _BOUNDS + [('last',)] * 4
    + [('abs', x) for x in SPECIAL]))
_GOVERN_STAMP = st.one_of(st.just(('rel', 0.0)), _STAMP)
_NOW = st.sampled_from([None, None, ('rel', 0.0), ('rel', 0.0), ('rel', -0.01), ('rel', 0.01), ('rel', -0.1),
                        ('rel', 0.1), ('abs', NAN), ('abs', INF), ('abs', -INF)])
_SPEED = st.one_of(st.floats(-30.0, 30.0), st.floats(-0.05, 0.05), st.sampled_from(
    SPECIAL + [('ws', k) for k in (1.0, -1.0, 1.0 + 1e-9, -1.0 - 1e-9, 0.5, 2.0)]))
_FX = st.one_of(st.floats(-12.0, 12.0), st.floats(-2.0, 2.0), st.sampled_from(SPECIAL))
_TORQUE = st.one_of(st.floats(-15.0, 15.0), st.sampled_from(
    SPECIAL + [('L', k) for k in (1.0, -1.0, 1.0 + 1e-9, -1.0 - 1e-9, 0.5, -2.0)]
    + [('edge', which, end, eps) for which in ('outer', 'inner') for end in (0, 1)
       for eps in (-1e-6, 0.0, 0.0, 1e-6, -0.5, 0.5)]))
_HOLD = st.sampled_from([False, True, 0, 1])
_ADVANCE = st.one_of(st.floats(0.0, 0.06),
                     st.sampled_from([0.0, 1e-3, 0.01, 0.1, 1.0, 30.0, -0.01, -0.05, -1.0, -100.0]))
_SPEEDS_OP = st.tuples(st.just('speeds'), _STAMP, _SPEED, _SPEED, _NOW)
_SLOPE_OP = st.tuples(st.just('slope'), _STAMP, _FX, _NOW)
_GOVERN_OP = st.tuples(st.just('govern'), _GOVERN_STAMP, _TORQUE, _TORQUE, _HOLD)
_MASS = st.one_of(st.floats(-10.0, 600.0), st.sampled_from(
    SPECIAL + [('cap', k) for k in (0.0, 0.5, 1.0, 1.0 + 1e-9, 2.0, 1e6)]))
_MASS_OP = st.tuples(st.just('mass'), _STAMP, _MASS, _NOW)
_ADVANCE_OP = st.tuples(st.just('advance'), _ADVANCE)
_HOSTILE_OP = st.one_of(_SPEEDS_OP, _GOVERN_OP, _SLOPE_OP, _ADVANCE_OP, _SPEEDS_OP, _GOVERN_OP, _SLOPE_OP, _ADVANCE_OP,
                        _MASS_OP, st.just(('reset',)))
#: Adversarial sequences: every operation with random and hostile arguments.
HOSTILE = st.lists(_HOSTILE_OP, max_size=16)
_START = st.one_of(st.sampled_from([0.0, 1.7e9, 1e3]), st.floats(-1e6, 1e6))
_STEP = st.sampled_from(['ok'] * 10 + ['skip', 'push', 'pull', 'hostile', 'hold'])


@st.composite
def walks(draw: st.DrawFn) -> list[tuple]:
    """Draw a plausible walk: speeds, accelerometer and law 13 at 50-200 Hz, with occasional faults mixed in."""
    dt = draw(st.sampled_from([0.005, 0.01, 0.02]))
    v, dv, a = draw(st.floats(-0.5, 1.5)), draw(st.floats(-0.1, 0.1)), draw(st.floats(-1.0, 1.0))
    s = draw(st.floats(-0.15, 0.15))  # sin(heading) sin(slope)
    lag_w, lag_a = draw(st.floats(0.0, 0.004)), draw(st.floats(0.0, 0.004))  # stamps behind the clock
    now = draw(st.sampled_from([None, ('rel', 0.0)]))
    gain = draw(st.sampled_from([0.0, 0.2, 1.0, 3.0]))
    load = draw(st.sampled_from([None, 0.6, 1.0, 1.6, 50.0]))  # announced load over the cap (None: none)
    ops: list[tuple] = []
    for _ in range(draw(st.integers(3, 12))):
        step = draw(_STEP)
        ops.append(('advance', dt))
        v += a * dt
        if step == 'hostile':
            ops.append(draw(_HOSTILE_OP))
        if step != 'skip':
            ops.append(('speeds', ('rel', -lag_w), ('walk', v, dv), ('walk', v, dv), now))
        ops.append(('slope', ('rel', -lag_a), 9.81 * s + a, now))
        if load is not None and step != 'skip':
            ops.append(('mass', ('rel', -lag_a), ('cap', load), now))
        extra = {'push': 0.5, 'pull': -0.5}.get(step, 0.0)  # a guidance bug beyond gravity compensation
        ops.append(('govern', ('rel', 0.0), ('law', gain, s + extra), ('law', gain, s), step == 'hold'))
    return ops


def _check_many(strategy: st.SearchStrategy, examples: int) -> None:
    """Run ``examples`` generated (params, start, ops) sequences and check that all of them did run."""
    ran = [0]

    @settings(max_examples=examples, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(strategy)
    def check(case: tuple[GovernorParams, float, list[tuple]]) -> None:
        params, start, ops = case
        Sequence(params, start).run(ops)
        ran[0] += 1

    log = logging.getLogger('walkassist_ros.control.safety')
    log.disabled = True  # each fresh governor logs its first clips: thousands of records otherwise
    try:
        check()
    finally:
        log.disabled = False
    assert ran[0] >= examples


#: Generated sequences per property test (10,000 in all).
EXAMPLES = {'active': 3000, 'passive': 2000, 'default': 1500, 'walks': 3500}


def test_invariant_holds_in_active_mode() -> None:
    """Hostile sequences, random parameters, active mode: every output satisfies the invariant."""
    _check_many(st.tuples(_params(st.just(Mode.ACTIVE)), _START, HOSTILE), EXAMPLES['active'])


def test_invariant_holds_in_passive_mode() -> None:
    """Hostile sequences, random parameters, passive mode: brakes only, nothing at standstill."""
    _check_many(st.tuples(_params(st.just(Mode.PASSIVE)), _START, HOSTILE), EXAMPLES['passive'])


def test_invariant_holds_with_the_default_parameters() -> None:
    """Hostile sequences with the parameters the nodes run by default."""
    _check_many(st.tuples(st.just(GovernorParams()), _START, HOSTILE), EXAMPLES['default'])


def test_invariant_holds_on_plausible_walks() -> None:
    """Plausible walks with faults mixed in, random parameters and mode: law (13) mostly passes, never beyond."""
    _check_many(st.tuples(_params(st.sampled_from(list(Mode))), _START, walks()), EXAMPLES['walks'])


def test_the_property_tests_run_ten_thousand_sequences() -> None:
    """The property tests together generate at least the 10,000 sequences the issue asks for."""
    assert sum(EXAMPLES.values()) >= 10_000
