"""walkassist sim with the node's odometry (sim/odometry.py): the pose the guidance gets comes from the encoders."""

from __future__ import annotations

import dataclasses
import math

import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.sim.odometry import OdometrySensors
from walkassist_ros.sim.walk import SimOptions, run_walk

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


def test_the_radius_uncertainty_covers_the_true_error() -> None:
    """Uncalibrated (5 % off) but told sigma_r = 2 % of r: the true end error within 3 sigma; told nothing: not."""
    plant = dataclasses.replace(CFG.robot, wheel_radius=1.05 * R)
    for sigma_r, inside in ((0.02 * R, True), (0.0, False)):
        opts = SimOptions(pose='odometry', odometry=OdometrySensors(wheel_radius_std=sigma_r))
        result = run_walk('s_shape', CFG, opts, plant_robot=plant)
        sigma = math.hypot(result.odometry['sigma_x'], result.odometry['sigma_y'])
        assert (_dist(result.final_error) <= 3.0 * sigma) is inside, (sigma_r, sigma)


def test_bad_pose_source_and_sensors_are_refused() -> None:
    """A pose source or sensor value out of range is a ParameterError naming it."""
    with pytest.raises(ParameterError, match='pose must be one of ideal, odometry'):
        SimOptions(pose='gps')
    with pytest.raises(ParameterError, match='gyro_noise'):
        OdometrySensors(gyro_noise=math.nan)
    with pytest.raises(ParameterError, match='sample rate'):
        OdometrySensors(rate=0.0)
