"""Unit tests of the fault injection models (walkassist_ros/sim/faults.py): no ROS."""

from __future__ import annotations

import itertools
import math

import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.sim.faults import DelayLine, Dropout, NaNValues, StreamFaults, StuckEncoder, Window


def test_window_default_never_opens_and_bounds_are_half_open() -> None:
    assert not any(Window().active(t) for t in (0.0, 1e6, -1e6))
    w = Window(1.0, 0.5)
    assert [w.active(t) for t in (0.999, 1.0, 1.25, 1.4999, 1.5)] == [False, True, True, True, False]
    assert w.end == 1.5


@pytest.mark.parametrize(('start', 'duration'), [(math.nan, 1.0), (0.0, -1.0), (0.0, math.nan), ('1', 1.0)])
def test_window_refuses_bad_times(start: object, duration: object) -> None:
    with pytest.raises(ParameterError):
        Window(start, duration)  # type: ignore[arg-type]


def test_dropout_and_nan_act_only_in_their_window() -> None:
    drop, nan = Dropout(Window(2.0, 1.0)), NaNValues(Window(2.0, 1.0))
    assert [drop.drops(t) for t in (1.9, 2.0, 2.9, 3.0)] == [False, True, True, False]
    assert nan.apply(1.0, (1.0, 2.0)) == (1.0, 2.0)
    out = nan.apply(2.5, (1.0, 2.0, 3.0))
    assert len(out) == 3 and all(math.isnan(v) for v in out)


def test_stuck_encoder_latches_the_onset_angle_and_reads_zero_speed_then_recovers() -> None:
    enc = StuckEncoder(Window(1.0, 1.0))
    assert enc.apply(0.5, 0.3, 2.0) == (0.3, 2.0)
    assert enc.apply(1.0, 0.4, 2.0) == (0.4, 0.0)
    assert enc.apply(1.5, 0.9, 2.0) == (0.4, 0.0)
    assert enc.apply(2.0, 1.2, 2.0) == (1.2, 2.0)
    # a second window latches afresh
    enc2 = StuckEncoder(Window(0.0, 10.0))
    assert enc2.apply(0.0, 5.0, 1.0) == (5.0, 0.0)


def test_delay_line_holds_items_for_the_delay_and_keeps_fifo_order() -> None:
    line: DelayLine[int] = DelayLine(0.05, window=Window(0.0, 0.1))
    out: list[tuple[float, int]] = []
    for k in range(40):
        t = k * 0.005
        line.push(t, k)
        out += [(t, item) for item in line.pop(t)]
    items = [item for _, item in out]
    assert items == sorted(items) == list(range(40))  # nothing lost, nothing reordered
    for t, item in out:
        produced = item * 0.005
        if produced < 0.1:
            assert t == pytest.approx(produced + 0.05, abs=1e-9)
    # after the window items pass at once, but never overtake the delayed ones
    assert out[-1] == (pytest.approx(39 * 0.005), 39)


def test_delay_line_without_window_is_a_passthrough() -> None:
    line: DelayLine[str] = DelayLine(1.0)
    assert line.passthrough(0.0)
    line.push(0.0, 'a')
    assert line.pop(0.0) == ['a']


def test_reordering_swaps_neighbours_reproducibly_and_loses_nothing() -> None:
    def run(seed: int) -> list[int]:
        line: DelayLine[int] = DelayLine(0.0, 0.3, seed=seed, window=Window(0.0, 1e9))
        got: list[int] = []
        for k in range(200):
            line.push(k * 0.01, k)
            got += line.pop(k * 0.01)
        line.push(2.0, 200)  # releases a held last item
        got += line.pop(2.0)
        return got

    a, b, c = run(1), run(1), run(2)
    assert a == b
    assert a != c
    assert sorted(a) == list(range(201))
    swaps = sum(1 for x, y in itertools.pairwise(a) if x > y)
    assert 20 < swaps < 100  # about 0.3 of 200, the draws being seeded
    # each out-of-order item is late by exactly one place
    assert all(abs(i - item) <= 1 for i, item in enumerate(a))


def test_reorder_probability_zero_never_reorders() -> None:
    line: DelayLine[int] = DelayLine(0.01, 0.0, window=Window(0.0, 1e9))
    got: list[int] = []
    for k in range(100):
        line.push(k * 0.005, k)
        got += line.pop(k * 0.005)
    assert got == sorted(got)


@pytest.mark.parametrize(('delay', 'p'), [(-0.1, 0.0), (math.inf, 0.0), (0.0, 1.5), (0.0, -0.1), (math.nan, 0.0)])
def test_delay_line_refuses_bad_parameters(delay: float, p: float) -> None:
    with pytest.raises(ParameterError):
        DelayLine(delay, p)


def test_stream_faults_apply_dropout_nan_and_delay_in_order() -> None:
    faults: StreamFaults[float] = StreamFaults(Dropout(Window(1.0, 1.0)), NaNValues(Window(3.0, 1.0)),
                                               DelayLine(0.5, window=Window(5.0, 1.0)))

    def nanify(_: float) -> float:
        return math.nan

    assert faults.emit(0.0, 1.0, nanify) == [1.0]
    assert faults.active(1.5) == ['dropout']
    assert faults.emit(1.5, 2.0, nanify) == []
    out = faults.emit(3.5, 3.0, nanify)
    assert len(out) == 1 and math.isnan(out[0])
    assert faults.emit(5.0, 4.0, nanify) == []
    assert faults.emit(5.5, 5.0, nanify) == [4.0]
    assert faults.active(5.2) == ['delay']
    assert StreamFaults().active(0.0) == []
