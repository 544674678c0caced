"""Tests of the slope from the accelerometer."""

from __future__ import annotations

import math

import pytest

from walkassist_ros.control.slope import SlopeEstimator, slope_from_specific_force, specific_force


@pytest.mark.parametrize('theta', [0.0, 0.7, math.pi / 2, -2.0])
def test_slope_round_trip_with_motion(theta: float) -> None:
    """The slope comes back from the specific force once the walker's own acceleration is removed."""
    f = specific_force(0.12, theta, 0.4, 0.3, 0.2)
    assert slope_from_specific_force(*f, theta, 0.4, 0.3, 0.2) == pytest.approx(0.12, abs=1e-12)


def test_estimator_filters_and_resets() -> None:
    """The estimator follows a step with its time constant and restarts after reset."""
    est = SlopeEstimator(0.05)
    f0, f1 = specific_force(0.0, 1.0, 0.0, 0.0, 0.0), specific_force(0.1, 1.0, 0.0, 0.0, 0.0)
    assert est.update(0.0, *f0, 1.0) == pytest.approx(0.0)
    for k in range(1, 11):  # 0.05 s of samples at 200 Hz
        alpha = est.update(k * 0.005, *f1, 1.0)
    assert 0.05 < alpha < 0.08  # about 1 - 1/e of the step after one time constant
    est.reset()
    assert est.update(1.0, *f1, 1.0) == pytest.approx(0.1)
    with pytest.raises(ValueError, match='time constant'):
        SlopeEstimator(-1.0)
