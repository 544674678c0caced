"""Tests of the safety governor (control/safety.py): regressions, plain unit tests, and the invariant's properties."""

from __future__ import annotations

import math

import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Mode
from walkassist_ros.control.safety import GovernorParams, SafetyGovernor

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
    assert gov.govern(1.0, 1.0, 1.0).tau_r == pytest.approx(UNIT * P.slope_margin)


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
