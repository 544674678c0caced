"""The online load estimate, eqs. (L1)-(L6): convergence, bounds, bad input, no excitation, the hand-over."""

from __future__ import annotations

import dataclasses
import math

import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.guidance import Action, Guidance, Measurement
from walkassist_ros.control.load import AnnouncedMass, LoadEstimator
from walkassist_ros.control.params import Config, LoadParams, RobotParams, config_from_mapping
from walkassist_ros.control.path import Pose2D

ROBOT = RobotParams()
G = ROBOT.gravity
R = ROBOT.wheel_radius
PERIOD = 0.25


class Walk:
    """Samples of eq. (12) along the path at 200 Hz: a walker of ``mass`` [kg] at ``v`` [m/s] on slope sine ``s``.

    The torques are law (13)'s compensation for the model's 30 kg and a brake -K w; f_x is what
    the accelerometer reads for the acceleration they give (the speed is held, as in a short window).
    """

    def __init__(self, mass: float, s: float = 0.12, force: float = 10.0, v: float = 0.3) -> None:
        self.mass, self.s, self.force, self.v, self.t = mass, s, force, v, 0.0

    def samples(self, duration: float, est: LoadEstimator, **kw: object) -> None:
        """Feed ``est`` for ``duration`` [s]; each sample as the sensors see it (kw override the values)."""
        dt = 0.005
        for _ in range(round(duration / dt)):
            # compensation for the model's mass and a brake -K w that keeps the speed about steady
            tau = 0.5 * ROBOT.mass * G * R * self.s - 0.05 * self.v / R
            v_dot = (2.0 * tau / R + self.force) / self.mass - G * self.s
            f_x = v_dot + G * self.s
            self.t += dt
            values = {'force': self.force, 'specific_force': f_x, 'tau_r': tau, 'tau_l': tau, 'v': self.v}
            values.update(kw)  # type: ignore[arg-type]
            held = bool(values.pop('held', False))
            est.add(self.t, held=held, **values)  # type: ignore[arg-type]


def _est(**kw: object) -> LoadEstimator:
    return LoadEstimator(LoadParams(**kw), ROBOT)  # type: ignore[arg-type]


@pytest.mark.parametrize('mass', [18.0, 24.0, 39.0, 48.0])
def test_converges_within_a_few_periods(mass: float) -> None:
    """From the model's 30 kg to the walker's mass within 0.5 kg in four periods (1 s) on the default slope."""
    est = _est()
    Walk(mass).samples(4 * PERIOD, est)
    assert est.updates == 3  # the first sample starts the first window
    assert est.mass == pytest.approx(mass, abs=0.5)
    assert est.used() == pytest.approx(mass, abs=0.5 + 0.5)


def test_converges_again_after_a_sudden_load_change() -> None:
    """The user leans on the walker mid-route (30 -> 45 kg): the estimate follows within a few periods."""
    est = _est()
    walk = Walk(30.0)
    walk.samples(10.0, est)
    assert est.mass == pytest.approx(30.0, abs=0.05)
    walk.mass = 45.0
    walk.samples(5 * PERIOD, est)
    assert est.mass == pytest.approx(45.0, abs=0.5) and est.resets == 1
    walk.mass = 30.0
    walk.samples(5 * PERIOD, est)
    assert est.mass == pytest.approx(30.0, abs=0.5) and est.resets == 2


def test_pushes_that_stop_still_give_the_mass() -> None:
    """Released handles (F = 0), the brakes alone: eq. (L1) still holds and the estimate converges."""
    est = _est()
    Walk(40.0, s=-0.12, force=0.0).samples(2.0, est)
    assert est.mass == pytest.approx(40.0, abs=0.5)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize('field', ['force', 'specific_force', 'tau_r', 'tau_l', 'v'])
def test_non_finite_input_is_ignored_and_the_estimate_kept(field: str, bad: float) -> None:
    """A NaN/inf value restarts the window: no update, the estimate stays where it was."""
    est = _est()
    walk = Walk(40.0)
    walk.samples(1.0, est)
    before, updates = est.mass, est.updates
    walk.samples(2.0, est, **{field: bad})
    assert est.mass == before and est.updates == updates and math.isfinite(est.mass)
    walk.samples(1.0, est)  # good samples again: updates again
    assert est.updates > updates


def test_a_non_finite_stamp_is_ignored() -> None:
    """A NaN time is no sample: the estimate stays, the next good samples count."""
    est = _est()
    est.add(math.nan, 10.0, 1.0, 0.5, 0.5, 0.3)
    assert est.mass == ROBOT.mass and est.windows == 0
    Walk(40.0).samples(1.0, est)
    assert est.mass == pytest.approx(40.0, abs=0.5)


def test_standing_still_does_not_update() -> None:
    """Standing (v = 0, the brakes may hold it): no window closes, the estimate is kept."""
    est = _est()
    Walk(40.0).samples(3.0, est, v=0.0)
    assert est.windows == 0 and est.mass == ROBOT.mass


def test_the_holding_brake_does_not_update() -> None:
    """With the holding brake engaged its torque is not in tau: no update, whatever the samples say."""
    est = _est()
    Walk(40.0).samples(3.0, est, held=True)
    assert est.windows == 0 and est.mass == ROBOT.mass


def test_flat_ground_at_a_steady_speed_does_not_update() -> None:
    """No excitation (f_x about 0): m cannot be told from the push; windows are rejected, the estimate kept."""
    est = _est()
    Walk(40.0, s=0.0, force=0.0, v=0.3).samples(2.0, est, specific_force=0.0, tau_r=0.0, tau_l=0.0)
    assert est.windows == 7 and est.rejected == 7 and est.mass == ROBOT.mass


def test_a_gap_restarts_the_window() -> None:
    """Samples further apart than max_gap never make a window."""
    est = _est()
    for k in range(40):
        est.add(0.2 * k, 10.0, 1.2, 0.5, 0.5, 0.3)
    assert est.windows == 0


@pytest.mark.parametrize(('mass', 'bound', 'used'), [(200.0, 50.0, 49.5), (3.0, 15.0, 15.5)])
def test_the_estimate_stays_within_its_bounds(mass: float, bound: float, used: float) -> None:
    """Bounded by [load.min_mass, robot.mass + load.max_payload], whatever the samples say (used: the dead band in)."""
    est = _est()
    Walk(mass).samples(3.0, est)
    assert est.mass == bound and est.used() == used


def test_the_dead_band_keeps_the_model_when_it_is_right() -> None:
    """An estimate within load.deadband of robot.mass uses robot.mass itself; beyond it, continuously."""
    est = _est(deadband=0.5)
    est.mass = 30.4
    assert est.used() == 30.0
    est.mass = 29.6
    assert est.used() == 30.0
    est.mass = 31.0
    assert est.used() == pytest.approx(30.5)
    est.mass = 28.0
    assert est.used() == pytest.approx(28.5)


def test_disabled_uses_the_model() -> None:
    """load.enabled false: the model's mass, whatever the estimate."""
    est = _est(enabled=False)
    Walk(45.0).samples(2.0, est)
    assert est.used() == ROBOT.mass


def test_the_announced_mass_is_applied_a_step_later() -> None:
    """A mass is applied only from a step at least ``lead`` after it was announced."""
    a = AnnouncedMass(30.0, 0.125)
    assert a.step(0.0, 40.0) == 30.0 and a.announced == 40.0
    assert a.step(0.05, 45.0) == 30.0 and a.announced == 40.0  # too soon: nothing changes
    assert a.step(0.25, 45.0) == 40.0 and a.announced == 45.0
    assert a.step(0.5, math.nan) == 45.0 and a.announced == 45.0  # a non-finite estimate is not announced


@pytest.mark.parametrize(('kwargs', 'words'), [
    ({'max_payload': -1.0}, 'load.max_payload'), ({'window': math.nan}, 'load.window'),
    ({'memory': 0.0}, 'load.memory'), ({'noise': math.inf}, 'load.noise'), ({'enabled': 1}, 'true or false'),
])
def test_bad_load_parameters_are_refused(kwargs: dict, words: str) -> None:
    """Out of bounds, NaN, inf, a number for the switch: ParameterError naming the parameter."""
    with pytest.raises(ParameterError, match=words):
        LoadParams(**kwargs)


def test_min_mass_above_the_model_counts_as_the_model() -> None:
    """load.min_mass above robot.mass: the lower bound is robot.mass (the prior stays inside the bounds)."""
    config = config_from_mapping({'robot': {'mass': 10.0}, 'load': {'min_mass': 15.0}})
    assert LoadEstimator(config.load, config.robot).low == 10.0
    assert config_from_mapping({'load': {'enabled': False}}).load.enabled is False
    with pytest.raises(ParameterError, match='load.enabled must be true or false'):
        config_from_mapping({'load': {'enabled': 'yes'}})


def test_the_guidance_uses_the_mass_of_the_measurement() -> None:
    """Measurement.mass enters the gains (20), the holding brake's push and the goal braking; None is the model."""
    config = Config()
    g = Guidance(config)
    g.plan_route(Pose2D(0.0, 0.0, math.pi / 2), Pose2D(6.0, 6.0, math.pi / 2))
    m = Measurement(0.0, 0.0, 0.0, math.pi / 2, 0.25, 0.0, 10.0, 0.0)
    k_model = g.step(m).schedule.gains(0.1)
    assert g.robot is g.model
    k_heavy = g.step(dataclasses.replace(m, mass=45.0)).schedule.gains(0.1)
    assert g.robot.mass == 45.0 and k_heavy != k_model
    assert g.step(dataclasses.replace(m, mass=30.0)).schedule.gains(0.1) == k_model
    assert g.step(dataclasses.replace(m, mass=math.nan)).action is Action.INVALID
    assert g.step(dataclasses.replace(m, mass=-1.0)).action is Action.INVALID
