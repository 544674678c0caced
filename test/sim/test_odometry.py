"""walkassist sim with the node's odometry (sim/odometry.py): the pose the guidance gets comes from the encoders."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.sim.odometry import OdometrySensors
from walkassist_ros.sim.walk import SimOptions, SimResult, run_walk

CFG = Config()
R, B = CFG.robot.wheel_radius, CFG.robot.half_track


def _dist(err: dict[str, float]) -> float:
    return math.hypot(err['x'], err['y'])


def test_the_ideal_pose_is_the_default_and_reports_no_belief() -> None:
    """pose='ideal' (the default): the paper's figures, no believed error in the summary."""
    result = run_walk('s_shape')
    assert result.believed_error is None and 'believed_error' not in result.summary()
    assert result.duration == pytest.approx(32.121, abs=5e-4)


def test_odometry_with_the_models_wheels_reaches_the_goal() -> None:
    """Plant = model, 4096 counts and a noisy gyro: the true and the believed end both within 2 cm."""
    opts = SimOptions(pose='odometry', odometry=OdometrySensors(gyro_noise=0.005))
    result = run_walk('s_shape', CFG, opts)
    assert result.goal_reached, result.message
    assert _dist(result.final_error) < 0.02 and _dist(result.believed_error) < 0.01
    assert result.summary()['pose'] == 'odometry' and result.odometry['distance'] > 8.0


def test_a_wrong_wheel_radius_walks_the_walker_off_while_the_controller_believes_it_arrived() -> None:
    """Issue 14: the wheel radius 5 % off: the true end 0.4 m off the goal, the believed one within 1 cm."""
    plant = dataclasses.replace(CFG.robot, wheel_radius=1.05 * R)
    result = run_walk('s_shape', CFG, SimOptions(pose='odometry'), plant_robot=plant)
    assert result.goal_reached
    assert _dist(result.final_error) > 0.3 and _dist(result.believed_error) < 0.01


def _mahalanobis(result: SimResult) -> float:
    """sqrt(e^T P^-1 e) of the odometry's position error e (true minus believed) and its covariance P [1]."""
    o, t, b = result.odometry, result.final_error, result.believed_error
    e = np.array([t['x'] - b['x'], t['y'] - b['y']])
    c = o['rho_xy'] * o['sigma_x'] * o['sigma_y']
    p = np.array([[o['sigma_x'] ** 2, c], [c, o['sigma_y'] ** 2]])
    return float(math.sqrt(e @ np.linalg.solve(p, e)))


@pytest.mark.parametrize('route', ['s_shape', 'turn_around'])
def test_the_radius_uncertainty_covers_the_true_error(route: str) -> None:
    """Uncalibrated (5 % off) but told sigma_r = 2 % of r (O12): the error within 3 sigma; told nothing: beyond 4."""
    plant = dataclasses.replace(CFG.robot, wheel_radius=1.05 * R)
    told, untold = (run_walk(route, CFG, SimOptions(pose='odometry', odometry=OdometrySensors(wheel_radius_std=s)),
                             plant_robot=plant) for s in (0.02 * R, 0.0))
    assert _dist(told.final_error) > 0.1
    assert _mahalanobis(told) <= 3.0 < 4.0 < _mahalanobis(untold)


def test_bad_pose_source_and_sensors_are_refused() -> None:
    """A pose source or sensor value out of range is a ParameterError naming it."""
    with pytest.raises(ParameterError, match='pose must be one of ideal, odometry'):
        SimOptions(pose='gps')
    with pytest.raises(ParameterError, match='gyro_noise'):
        OdometrySensors(gyro_noise=math.nan)
    with pytest.raises(ParameterError, match='sample rate'):
        OdometrySensors(rate=0.0)
