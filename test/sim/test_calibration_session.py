"""Issue 14's Done-when: one simulated calibration session, and the worn walker's routes end on their goals."""

from __future__ import annotations

import dataclasses
import math

import pytest

from walkassist_ros.control.calibration import calibrate, track_equations
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.session.calibrate import CHECK_ROUTES, check_routes
from walkassist_ros.sim.calibration_session import CalibrationRoute, simulate_session
from walkassist_ros.sim.odometry import OdometrySensors

CFG = Config()
R, B = CFG.robot.wheel_radius, CFG.robot.half_track
PLANT = dataclasses.replace(CFG.robot, wheel_radius=1.05 * R, half_track=1.03 * B)


def test_the_session_is_the_procedure() -> None:
    """Out, about-turn, back, about-turn: the walker ends where it began, 10 m walked and 2 pi turned."""
    s = simulate_session(PLANT)
    assert s.truth[-1, :2] == pytest.approx(s.truth[0, :2], abs=1e-9)
    assert s.truth[-1, 3] - s.truth[0, 3] == pytest.approx(0.0, abs=1e-9)
    assert max(abs(s.truth[:, 1] - s.truth[0, 1])) == pytest.approx(5.0, abs=1e-6)
    assert (s.wheel_ns[1] - s.wheel_ns[0]) == 5_000_000 and (s.truth_ns[1] - s.truth_ns[0]) == 25_000_000
    # the encoders see the plant's wheels: 5 m on a 5 % larger wheel is 5 % fewer radians
    k = int(abs(s.truth[:, 1] - s.truth[0, 1]).argmax()) * 5
    assert s.positions[k, 0] == pytest.approx(5.0 / PLANT.wheel_radius, abs=2e-3)
    with pytest.raises(ParameterError, match='speed'):
        CalibrationRoute(speed=0.0)


@pytest.mark.parametrize('gyro', [True, False], ids=['wheels+gyro', 'wheels-alone'])
def test_after_calibration_the_worn_walker_ends_on_every_goal(gyro: bool) -> None:
    """Wheel radius 5 % and half track 3 % off: calibrated from one session, all seven routes within 0.05 m."""
    s = simulate_session(PLANT)
    eqs = track_equations(s.wheel_ns * 1e-9, s.positions[:, 0], s.positions[:, 1], s.truth_ns * 1e-9, *s.truth.T,
                          speeds=(s.speeds[:, 0], s.speeds[:, 1]))
    cal = calibrate(eqs, R, B)
    model = CFG.replace(robot=dataclasses.replace(CFG.robot, wheel_radius=cal.wheel_radius,
                                                  half_track=cal.half_track))
    sensors = OdometrySensors(gyro_noise=0.005, use_gyro=gyro, wheel_radius_std=cal.wheel_radius_std,
                              half_track_std=cal.half_track_std)
    rows = check_routes(model, PLANT, sensors)
    assert [r['route'] for r in rows] == list(CHECK_ROUTES)
    for r in rows:
        assert r['goal_reached'] and r['true_error'] < 0.05, r
    # before: the same routes with the model's wheels end far off (the 0.2-0.7 m)
    before = check_routes(CFG, PLANT, dataclasses.replace(sensors, wheel_radius_std=0.0, half_track_std=0.0),
                          ('s_shape',))
    assert before[0]['true_error'] > 0.3 and not math.isnan(before[0]['believed_error'])
