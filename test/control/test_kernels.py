"""Tests of the compiled index kernel (control/kernels.py): the numpy path's numbers, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from walkassist_ros.control import gains as gains_module
from walkassist_ros.control import kernels
from walkassist_ros.control.flatness import boundary_conditions
from walkassist_ros.control.gains import evaluate_candidates
from walkassist_ros.control.params import Mode, RobotParams
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.terrain import CubicSlope
from walkassist_ros.control.trajectory import SpeedCost, plan_constant_speed

ROBOT = RobotParams()

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason='numba is not installed: the numpy path runs')


def _evaluations(mode: Mode, slope: CubicSlope, base, force: float) -> list:  # noqa: ANN001
    out = []
    for times in (np.linspace(0.0, 0.25, 26), np.linspace(0.0, 0.1, 26), np.linspace(0.0, base.tf, 40)):
        for a in (gains_module._ONE, 0.98 ** np.arange(1.0, 9.0), 1.02 ** np.arange(9.0, 41.0)):
            ev = evaluate_candidates(base, a, times, force, slope, ROBOT, mode, 1.0, len(times) - 3)
            out.append((ev.p, ev.v, ev.omega, ev.K_r, ev.K_l))
    return out


@pytest.mark.parametrize('mode', [Mode.ACTIVE, Mode.PASSIVE])
def test_the_kernel_gives_the_numpy_numbers_bit_for_bit(mode: Mode, monkeypatch: pytest.MonkeyPatch) -> None:
    """evaluate_candidates by the kernel equals the numpy path (index_terms) byte for byte, a standstill included."""
    kernels.prepare()
    assert kernels.ready()
    slope = CubicSlope.fit(0.0, 0.0, 0.02, 3.0, 0.15, 0.3)
    plans = [plan_constant_speed(0.0, 0.0, math.pi / 2, 0.31, 0.05, Pose2D(1.0, 3.0, math.pi / 2), slope),
             plan_constant_speed(0.0, 0.0, 0.3, 0.2, -0.1, Pose2D(-1.0, 2.0, 2.0), slope)]
    for base in plans:
        for force in (10.0, 2.0):
            compiled = _evaluations(mode, slope, base, force)
            with monkeypatch.context() as m:
                m.setattr(kernels, '_kernel', None)  # the numpy path
                assert not kernels.ready()
                reference = _evaluations(mode, slope, base, force)
            for got_all, want_all in zip(compiled, reference):
                for got, want in zip(got_all, want_all):
                    assert got.shape == want.shape and got.tobytes() == want.tobytes()
    assert kernels.ready()


def test_prepare_reports_its_time_and_is_done_once() -> None:
    """prepare() compiles once: a second call returns the first call's seconds."""
    first = kernels.prepare()
    assert first is not None and first > 0.0
    assert kernels.prepare() == first


def test_the_speed_cost_kernel_gives_the_numpy_numbers_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """J(t_f) of eq. (24) by the kernel equals SpeedCost's numpy numbers byte for byte."""
    kernels.prepare()
    slope = CubicSlope.fit(0.0, 0.0, 0.02, 3.0, 0.15, 0.3)
    start = boundary_conditions(0.0, 0.0, math.pi / 2, 0.25, 0.05, 0.0, slope)
    end = boundary_conditions(2.0, 3.0, 0.6, 0.25, 0.0, 0.0, slope)
    bc = np.array([start.y1, start.y2, end.y1, end.y2])
    tf = np.geomspace(2.0, 40.0, 24)
    for samples in (16, 24):
        got = SpeedCost(bc, 0.25, slope, samples)(tf)
        with monkeypatch.context() as m:
            m.setattr(kernels, '_speed', None)
            m.setattr(kernels, '_kernel', None)
            want = SpeedCost(bc, 0.25, slope, samples)(tf)
        assert got.tobytes() == want.tobytes()
