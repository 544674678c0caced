"""Odometry calibration (control/calibration.py, C1-C5) on simulated sessions: estimates, uncertainty, refusals."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from walkassist_ros.control.calibration import (
    Equations,
    calibrate,
    pose_equations,
    track_equations,
    unwrap_positions,
)
from walkassist_ros.control.errors import CalibrationError
from walkassist_ros.control.params import Config
from walkassist_ros.sim.calibration_session import CalibrationRoute, Session, simulate_session

MODEL = Config().robot
R, B = MODEL.wheel_radius, MODEL.half_track
#: The worn walker of issue 14: wheel radius 5 % and half track 3 % off the model.
PLANT = dataclasses.replace(MODEL, wheel_radius=R * 1.05, half_track=B * 1.03)


def _equations(s: Session, **kwargs: float) -> Equations:
    return track_equations(s.wheel_ns * 1e-9, s.positions[:, 0], s.positions[:, 1], s.truth_ns * 1e-9, *s.truth.T,
                           speeds=(s.speeds[:, 0], s.speeds[:, 1]), **kwargs)


@pytest.mark.parametrize('route', [
    CalibrationRoute(),
    CalibrationRoute(length=1.5, encoder_counts=1024),
    CalibrationRoute(truth_noise=0.001, truth_heading_noise=0.002, seed=4),
], ids=['default', 'short-coarse', 'mocap-noise'])
def test_recovers_radius_and_track_within_their_uncertainty(route: CalibrationRoute) -> None:
    """From one session the estimate lies within 3 sigma of the plant's r and b, and sigma is small."""
    c = calibrate(_equations(simulate_session(PLANT, route)), R, B)
    assert abs(c.wheel_radius - PLANT.wheel_radius) <= 3.0 * c.wheel_radius_std
    assert abs(c.half_track - PLANT.half_track) <= 3.0 * c.half_track_std
    assert c.wheel_radius_std < 2e-3 * R and c.half_track_std < 5e-3 * B
    assert c.summary()['wheel_radius_change'] == pytest.approx(0.05, abs=1e-3)


def test_uncertainty_follows_the_residuals() -> None:
    """A noisier ground truth gives a larger stated uncertainty (C5), still covering the error."""
    clean = calibrate(_equations(simulate_session(PLANT)), R, B)
    noisy = calibrate(_equations(simulate_session(PLANT, CalibrationRoute(truth_noise=0.003, seed=1))), R, B)
    assert noisy.wheel_radius_std > 10 * clean.wheel_radius_std
    assert abs(noisy.wheel_radius - PLANT.wheel_radius) <= 3.0 * noisy.wheel_radius_std


def test_measurement_std_is_a_floor() -> None:
    """sigma_d, sigma_t of (C5): the stated uncertainty is never below what the measurement allows."""
    eqs = _equations(simulate_session(PLANT), distance_std=0.01, turn_std=0.01)
    c = calibrate(eqs, R, B)
    assert c.wheel_radius_std == pytest.approx(0.01 / math.sqrt(float(np.dot(eqs.u, eqs.u))))


def test_no_turning_is_refused_not_a_wild_half_track() -> None:
    """Straight runs say nothing about b: a clear error, not an estimate."""
    s = simulate_session(PLANT, CalibrationRoute(turn=0.0))
    with pytest.raises(CalibrationError, match='half track needs at least 1 rad of turning'):
        calibrate(_equations(s), R, B)


def test_too_short_is_refused() -> None:
    """A session that hardly moves cannot give the wheel radius."""
    s = simulate_session(PLANT, CalibrationRoute(length=0.2))
    with pytest.raises(CalibrationError, match='wheel radius needs at least 1 m'):
        calibrate(_equations(s), R, B)


def test_swapped_wheels_are_refused() -> None:
    """wheel_right and wheel_left swapped: the wheels turn against the measured heading."""
    s = simulate_session(PLANT)
    swapped = dataclasses.replace(s, positions=s.positions[:, ::-1].copy(), speeds=s.speeds[:, ::-1].copy())
    with pytest.raises(CalibrationError, match='swapped'):
        calibrate(_equations(swapped), R, B)


def test_another_sessions_truth_is_refused() -> None:
    """Wheels of one session against the ground truth of another: refused, not averaged."""
    a = simulate_session(PLANT)
    b = simulate_session(PLANT, CalibrationRoute(length=2.0, turn=2.0 * math.pi))
    n = min(len(a.truth_ns), len(b.truth_ns))
    mixed = dataclasses.replace(a, truth_ns=a.truth_ns[:n], truth=b.truth[:n])
    with pytest.raises(CalibrationError, match='not observable|from the model|against'):
        calibrate(_equations(mixed), R, B)


def test_non_finite_rows_are_refused() -> None:
    """A NaN in the rows is an error, not a NaN radius."""
    eqs = Equations(np.array([1.0, math.nan]), np.array([0.06, 0.06]), np.array([1.0]), np.array([0.2]))
    with pytest.raises(CalibrationError, match='non-finite'):
        calibrate(eqs, R, B)


def test_wrapped_positions_give_the_same_increments() -> None:
    """A drive that wraps its angle at 2 pi gives the positions of one that does not (O1)."""
    s = simulate_session(PLANT, CalibrationRoute(length=1.5))
    t = s.wheel_ns * 1e-9
    wrapped = np.remainder(s.positions[:, 0], 2.0 * math.pi)
    np.testing.assert_allclose(unwrap_positions(t, wrapped, s.speeds[:, 0]) - wrapped[0],
                               s.positions[:, 0] - s.positions[0, 0], atol=1e-9)


def _pose(s: Session, k: int) -> tuple[float, float, float]:
    x, y, _, th = s.truth[k]
    return float(x), float(y), float(th)


def test_measured_start_and_end_poses() -> None:
    """UMBmark: a straight run and three turns on the spot, only their end poses known, give r and b."""
    run = simulate_session(PLANT, CalibrationRoute(length=8.0, turn=0.0, laps=1))
    spin = simulate_session(PLANT, CalibrationRoute(length=0.0, turn=3.0 * 2.0 * math.pi, laps=1))
    # the run's first leg only (out, not back): its end is where the first pause ends
    out = int(np.argmax(np.abs(run.truth[:, 1] - run.truth[0, 1]) > 8.0 - 1e-6))
    k_wheel = int(np.searchsorted(run.wheel_ns, run.truth_ns[out]))
    eqs = pose_equations(run.positions[:k_wheel + 1, 0], run.positions[:k_wheel + 1, 1], _pose(run, 0),
                         _pose(run, out), R, B, distance_std=0.003, turn_std=0.005)
    k_spin = int(np.argmax(np.abs(spin.truth[:, 3] - spin.truth[0, 3]) > 6.0 * math.pi - 1e-9))
    k_wheel = int(np.searchsorted(spin.wheel_ns, spin.truth_ns[k_spin]))
    eqs = eqs + pose_equations(spin.positions[:k_wheel + 1, 0], spin.positions[:k_wheel + 1, 1], _pose(spin, 0),
                               _pose(spin, k_spin), R, B, distance_std=0.003, turn_std=0.005)
    assert len(eqs.u) == 1 and len(eqs.w) == 2  # the spin has no distance row (not a straight run)
    assert eqs.dtheta[1] == pytest.approx(6.0 * math.pi, abs=1e-6)  # whole turns from the model's c
    c = calibrate(eqs, R, B)
    assert abs(c.wheel_radius - PLANT.wheel_radius) <= 3.0 * c.wheel_radius_std
    assert abs(c.half_track - PLANT.half_track) <= 3.0 * c.half_track_std
    assert c.wheel_radius_std == pytest.approx(0.003 / 8.0 * PLANT.wheel_radius, rel=0.01)


def test_one_measurement_without_its_uncertainty_is_refused() -> None:
    """One distance row and no measurement standard deviation: no uncertainty can be stated."""
    eqs = Equations(np.array([100.0]), np.array([6.3]), np.array([10.0, 20.0]), np.array([2.0, 4.1]))
    with pytest.raises(CalibrationError, match='one distance measurement and no uncertainty'):
        calibrate(eqs, R, B)
