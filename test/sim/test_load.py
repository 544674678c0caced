"""The walker heavier or lighter than the model (0.6x-1.6x its mass): the load estimate gets every route there."""

from __future__ import annotations

import dataclasses

import pytest

from walkassist_ros.control.params import Config, Mode, RobotParams
from walkassist_ros.sim.trials import TRIAL_ROUTES
from walkassist_ros.sim.walk import SimOptions, run_walk

CONFIG = Config()
#: The routes of issue 14's first Done-when bullet.
ROUTES = ('s_shape', 'turn_around', 'random_0', 'random_1', 'random_2', 'random_3', 'random_4')
#: Plant mass over the model's: the ends of the range and two inside it.
FACTORS = (0.6, 0.8, 1.3, 1.6)


def _plant(factor: float) -> RobotParams:
    return dataclasses.replace(CONFIG.robot, mass=CONFIG.robot.mass * factor)


@pytest.mark.parametrize('factor', FACTORS)
@pytest.mark.parametrize('route', ROUTES)
def test_every_route_is_reached_with_the_plant_mass_off_the_model(route: str, factor: float) -> None:
    """Active mode, plant mass 0.6x-1.6x the model's: the goal within 0.05 m on the true pose."""
    r = run_walk(TRIAL_ROUTES[route], CONFIG, plant_robot=_plant(factor))
    assert r.goal_reached, r.message
    assert abs(complex(r.final_error['x'], r.final_error['y'])) < 0.05
    assert r.mass_log[-1][1] == pytest.approx(CONFIG.robot.mass * factor, rel=0.02)


@pytest.mark.parametrize('factor', [0.6, 1.6])
def test_with_sensor_noise_the_ends_of_the_range_are_reached(factor: float) -> None:
    """25 % force noise, 0.05 m/s^2 accelerometer noise, 4096-count encoders: still within 0.05 m."""
    opts = SimOptions(force_noise=0.25, accel_noise=0.05, encoder_counts=4096)
    for route in ('s_shape', 'turn_around'):
        r = run_walk(TRIAL_ROUTES[route], CONFIG, opts, plant_robot=_plant(factor))
        assert r.goal_reached, (route, r.message)
        assert abs(complex(r.final_error['x'], r.final_error['y'])) < 0.05


@pytest.mark.parametrize('scenario', ['s_shape', 'turn_around'])
@pytest.mark.parametrize('mode', [Mode.ACTIVE, Mode.PASSIVE])
def test_the_nominal_runs_are_bit_identical_with_the_estimate(scenario: str, mode: Mode) -> None:
    """Plant = model: with the estimate on, every logged number equals the run without it (load.enabled false)."""
    on = run_walk(scenario, CONFIG.replace(mode=mode))
    off = run_walk(scenario, CONFIG.replace(mode=mode, load=dataclasses.replace(CONFIG.load, enabled=False)))
    assert on.summary()['duration'] == off.summary()['duration']
    assert on.user_energy == off.user_energy and on.final_error == off.final_error
    for name, series in on.log.items():
        assert (series == off.log[name]).all(), name
    assert {m for _, _, m in on.mass_log} == {CONFIG.robot.mass}


def test_passive_mode_estimates_the_load_too() -> None:
    """Brakes only, downhill with a 1.3x plant: the estimate converges and the gains use it; the goal is reached."""
    r = run_walk(TRIAL_ROUTES['downhill'], CONFIG.replace(mode=Mode.PASSIVE), plant_robot=_plant(1.3))
    assert r.goal_reached, r.message
    assert r.mass_log[-1][1] == pytest.approx(39.0, rel=0.02)
    assert r.mass_log[-1][2] == pytest.approx(39.0 - CONFIG.load.deadband, rel=0.02)
