"""The fast paths of the mock's simulation give the numbers of the plain ones, bit for bit.

Plant: the inline RK4 of constant torques (``drive``) against the generic stage callback;
the walker (history and samples, with the watchdog's brake, the lock and the release)
against a plant that takes only the generic path; the stream faults' pass-through against
their delay line.
"""

from __future__ import annotations

import math

import pytest

from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.terrain import SigmoidSlope
from walkassist_ros.sim.faults import DelayLine, Dropout, NaNValues, StreamFaults, Window
from walkassist_ros.sim.plant import Plant, PlantState
from walkassist_ros.sim.user import UserForce
from walkassist_ros.sim.walker import SimulatedWalker


def _state(s: PlantState) -> tuple[float | bool, ...]:
    return (s.x, s.y, s.z, s.theta, s.v, s.omega, s.user_work, s.gravity_work, s.locked, s.distance)


def test_constant_torques_inline_equal_the_stage_callback() -> None:
    robot, terrain = Config().robot, SigmoidSlope(0.3, 2.0, 1.0)
    user = UserForce()
    start = PlantState(0.2, 0.1, terrain.eval_scalar(0.1)[0], 1.2, 0.3, 0.05)
    fast = Plant(robot, terrain, user, start.copy(), step=1e-3)
    plain = Plant(robot, terrain, user, start.copy(), step=1e-3)
    for k in range(400):
        tau = (1.5 + 0.1 * (k % 7), 1.4 + 0.1 * (k % 5))
        fast.advance(0.005, lambda _t, _s, tau=tau: tau, drive=tau)
        plain.advance(0.005, lambda _t, _s, tau=tau: tau)
        assert _state(fast.state) == _state(plain.state) and fast.t == plain.t, k
    assert fast.state.z - start.z > 0.05 and fast.state.theta != start.theta  # up the slope, turning


def _walk(generic: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[list[tuple[float, ...]], list[object]]:
    """A walk of commands, a silence (watchdog brake and lock) and a release; the history and the samples."""
    with monkeypatch.context() as m:
        if generic:
            plain = Plant.advance

            def advance(self: Plant, duration: float, torques: object, on_step: object = None, **_: object) -> None:
                plain(self, duration, torques, on_step)  # type: ignore[arg-type]

            m.setattr(Plant, 'advance', advance)
        config = Config()
        walker = SimulatedWalker(config, SigmoidSlope(0.3, 2.0, 1.0), Pose2D(0.0, 0.0, 1.4), UserForce(),
                                 history=True)
        samples: list[object] = []
        for k in range(600):
            if not 200 <= k < 300:  # 0.5 s without a command: the watchdog brakes, the walker stands and locks
                walker.command(0.2 + 0.05 * math.sin(k / 20), -0.1 if k > 400 else 0.15, hold=k > 550)
            walker.advance()
            samples.append(walker.samples())
        assert walker.history is not None
        return walker.history, samples


def test_the_walker_on_the_fast_paths_equals_the_generic_path(monkeypatch: pytest.MonkeyPatch) -> None:
    fast, fast_samples = _walk(False, monkeypatch)
    plain, plain_samples = _walk(True, monkeypatch)
    assert fast == plain and repr(fast_samples) == repr(plain_samples)
    assert any(row[5] == 0.0 for row in fast[200:300]) and fast[-1][5] != 0.0  # locked, then walking again


def test_stream_faults_pass_through_equals_the_delay_line(monkeypatch: pytest.MonkeyPatch) -> None:
    def run(fast: bool) -> list[object]:
        faults: StreamFaults[float] = StreamFaults(Dropout(Window(0.2, 0.1)), NaNValues(Window(0.4, 0.05)),
                                                   DelayLine(0.03, 0.5, seed=4, window=Window(0.6, 0.2)))
        if not fast:
            monkeypatch.setattr(faults.delay, 'passthrough', lambda _t: False)
        out = [faults.emit(k * 0.005, float(k), lambda _x: math.nan) for k in range(250)]
        return [*out, faults.delay._last_due, faults.delay.pending]  # noqa: SLF001

    fast, plain = run(True), run(False)
    assert repr(fast) == repr(plain)
    assert [] in fast and any(len(x) > 1 for x in fast if isinstance(x, list))  # dropped, and delivered together
