"""Tests of the simulated walker against the paper's Section VII (the issue's acceptance figures)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from walkassist_ros.control.params import Config, LoadParams, Mode, RobotParams
from walkassist_ros.control.terrain import FlatGround, SigmoidSlope
from walkassist_ros.sim.plant import Plant, PlantState
from walkassist_ros.sim.walk import PAPER, SimOptions, SimResult, run_walk

_CACHE: dict[str, SimResult] = {}


def _run(name: str) -> SimResult:
    if name not in _CACHE:
        _CACHE[name] = run_walk(name)
    return _CACHE[name]


@pytest.mark.parametrize('name', ['s_shape', 'turn_around'])
def test_active_mode_reaches_the_goal_within_1mm(name: str) -> None:
    """Both scenarios in active mode end within 1e-3 m and 1e-3 rad of the goal."""
    r = _run(name)
    assert r.goal_reached, r.message
    assert abs(r.final_error['x']) < 1e-3
    assert abs(r.final_error['y']) < 1e-3
    assert abs(r.final_error['theta']) < 1e-3
    assert len(r.path.waypoints) - 1 == PAPER[name]['waypoints']


@pytest.mark.parametrize('name', ['s_shape', 'turn_around'])
def test_energy_difference_is_m_g_dz(name: str) -> None:
    """Brakes-only energy minus active energy equals m g (z_end - z_start) within 1 %."""
    r = _run(name)
    assert r.user_energy_brakes_only is not None
    diff = r.user_energy_brakes_only - r.user_energy
    assert diff == pytest.approx(r.gravity_energy, rel=0.01, abs=0.05)


def test_s_shape_figures_near_the_paper() -> None:
    """S-shaped: energy about the paper's, m g dz = 87.85 J, mean speed within 20 %."""
    r = _run('s_shape')
    assert r.gravity_energy == pytest.approx(87.85, abs=0.05)
    assert r.mean_speed == pytest.approx(PAPER['s_shape']['mean_speed'], rel=0.2)
    assert r.user_energy == pytest.approx(PAPER['s_shape']['user_energy'], rel=0.15)
    assert r.duration == pytest.approx(r.path_length / r.mean_speed)


@pytest.mark.parametrize('name', ['s_shape', 'turn_around'])
def test_gains_non_negative_and_torque_signs(name: str) -> None:
    """K >= 0 throughout; the active torque is positive uphill and negative downhill."""
    r = _run(name)
    assert r.min_gain >= 0.0
    assert np.all(r.log['K_r'] >= 0) and np.all(r.log['K_l'] >= 0)
    assert r.torque_sign_ok


def test_log_is_complete_and_fast_enough() -> None:
    """The time series has every column at 100 Hz or faster and no NaN."""
    r = _run('s_shape')
    t = r.log['t']
    assert np.max(np.diff(t)) <= 0.01 + 1e-9
    for col, values in r.log.items():
        assert np.isfinite(values).all(), col


@pytest.mark.parametrize('seed', range(20))
def test_force_noise_25_percent(seed: int) -> None:
    """With 25 % force noise every seed of the S-shaped run reaches the goal within 0.05 m."""
    r = run_walk('s_shape', options=SimOptions(force_noise=0.25, seed=seed))
    assert r.goal_reached, r.message
    assert math.hypot(r.final_error['x'], r.final_error['y']) < 0.05


def test_brakes_only_stalls_and_holds() -> None:
    """Brakes only: the 10 N push cannot climb, the run says so, the brakes hold, energy is integrated."""
    r = run_walk('s_shape', Config(mode=Mode.PASSIVE))
    assert not r.goal_reached and r.stalled
    assert 'cannot move' in r.message
    assert r.log['v'][-1] == 0.0
    assert np.min(r.log['v']) >= -0.005  # the holding brake engages within one integrator step
    assert np.min(np.diff(r.log['y'])) >= -1e-4  # never rolls back downhill
    assert r.user_energy_brakes_only == r.user_energy
    assert r.user_energy == pytest.approx(float(np.sum(r.log['F'][1:] * r.log['v'][1:] * np.diff(r.log['t']))),
                                          rel=0.02)


def test_plant_free_push_on_flat_ground() -> None:
    """With no torque on flat ground v = F t / m and the user's work is the kinetic energy."""
    robot = RobotParams()
    plant = Plant(robot, FlatGround(), lambda _t: 6.0, PlantState(theta=0.3))
    plant.advance(2.0, lambda _t, _s: (0.0, 0.0))
    s = plant.state
    assert s.v == pytest.approx(6.0 * 2.0 / 30.0)
    assert s.user_work == pytest.approx(0.5 * 30.0 * s.v**2)
    assert s.x == pytest.approx(0.5 * 0.2 * 4.0 * math.cos(0.3))


def test_plant_gravity_work_matches_height() -> None:
    """On the slope the integrated gravity work equals m g dz of the terrain."""
    slope = SigmoidSlope()
    plant = Plant(RobotParams(), slope, lambda _t: 50.0, PlantState(y=2.0, z=slope.eval_scalar(2.0)[0], theta=1.2))
    plant.advance(3.0, lambda _t, _s: (0.0, 0.0))
    s = plant.state
    assert s.z == pytest.approx(slope.eval_scalar(s.y)[0], abs=1e-8)
    assert s.gravity_work == pytest.approx(30 * 9.81 * (s.z - slope.eval_scalar(2.0)[0]), rel=1e-6)


def test_locked_plant_stays() -> None:
    """A locked (holding brake) walker does not move whatever the force."""
    plant = Plant(RobotParams(), SigmoidSlope(), lambda _t: -20.0, PlantState(y=3.0, theta=math.pi / 2))
    plant.lock()
    plant.advance(1.0, lambda _t, _s: (0.0, 0.0))
    assert (plant.state.x, plant.state.y, plant.state.v) == (0.0, 3.0, 0.0)


def test_realistic_sensors_still_reach_the_goal() -> None:
    """With 4096-count encoders (speed from counts at 100 Hz) and a noisy accelerometer the goal is within 1 cm."""
    r = run_walk('s_shape', options=SimOptions(encoder_counts=4096, accel_noise=0.05, seed=3))
    assert r.goal_reached, r.message
    assert math.hypot(r.final_error['x'], r.final_error['y']) < 0.01


def test_plant_equal_to_the_model_changes_nothing() -> None:
    """A plant robot equal to the model's gives the nominal run, number for number."""
    config = Config()
    same = run_walk('s_shape', config, plant_robot=dataclasses.replace(config.robot))
    nominal = run_walk('s_shape', config)
    assert same.summary() | {'mpc_step_ms': None} == nominal.summary() | {'mpc_step_ms': None}


def test_plant_mass_is_the_plant_s_not_the_model_s() -> None:
    """A heavier plant than the model walks differently: the plant integrates its own mass (eq. 12)."""
    config = Config(load=LoadParams(enabled=False))  # the model's mass throughout (no load estimate)
    heavy = run_walk('s_shape', config, SimOptions(t_max=20.0),
                     plant_robot=dataclasses.replace(config.robot, mass=39.0))
    nominal = run_walk('s_shape', config, SimOptions(t_max=20.0))
    rise = heavy.log['z'][-1] - heavy.log['z'][0]
    assert heavy.gravity_energy == pytest.approx(39.0 * config.robot.gravity * rise, rel=1e-3)
    assert heavy.log['z'][-1] < nominal.log['z'][-1] - 0.05  # the model's gravity compensation is short


def test_stage_torques_integrate_as_the_state_callback() -> None:
    """Plant.advance with ``at`` gives the states of the (t, state) callback bit for bit, through a lock too."""
    slope = SigmoidSlope()

    def law(t: float, y: float, theta: float, v: float, omega: float, z1: float) -> tuple[float, float]:
        return -0.4 * (v + 0.2 * omega) + 0.1 * math.sin(t) + 0.05 * math.atan(z1), -0.3 * v + 0.02 * theta + y * 1e-3

    def torques(t: float, s: PlantState) -> tuple[float, float]:
        return law(t, s.y, s.theta, s.v, s.omega, slope.eval_scalar(s.y)[1])

    runs = []
    for at in (None, law):
        plant = Plant(RobotParams(), slope, lambda t: 12.0 + math.sin(t), PlantState(y=2.0, theta=1.2, v=0.2))
        seen: list[tuple[float, ...]] = []

        def on_step(t: float, s: PlantState, plant: Plant = plant, seen: list[tuple[float, ...]] = seen) -> None:
            seen.append((t, s.x, s.y, s.z, s.theta, s.v, s.omega, s.user_work, s.gravity_work, s.distance, s.locked))
            if len(seen) == 100:
                plant.lock()
            elif len(seen) == 150:
                plant.unlock()

        plant.advance(1.0, torques, on_step, at=at)
        plant.advance(0.0051, torques, on_step, at=at)  # a shortened last step
        runs.append(repr(seen))
    assert runs[0] == runs[1]
