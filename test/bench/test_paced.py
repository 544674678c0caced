"""Tests of the latency harness (bench/paced.py): warm-up messages answered but not measured, the collector frozen."""

from __future__ import annotations

import gc
from types import SimpleNamespace

import pytest

from walkassist_ros.bench.paced import StampClock
from walkassist_ros.runtime import gc_frozen


def _stamp(k: int) -> SimpleNamespace:
    return SimpleNamespace(sec=k, nanosec=k)


def test_the_warm_up_messages_are_answered_but_not_measured() -> None:
    """The first ``warmup`` sent messages are matched (True, stepped asked) but give no latency."""
    clock = StampClock(warmup=3)
    asked = []
    for k in range(5):
        clock.sent(_stamp(k))
    for k in range(5):
        assert clock.answered(_stamp(k), lambda k=k: asked.append(k) or k == 4)
    assert not clock.answered(_stamp(0))  # answered once only
    assert not clock.answered(_stamp(9))  # never sent
    assert asked == [0, 1, 2, 3, 4]
    assert [step for _, step in clock.latencies] == [False, True]
    figures = clock.figures(2)
    assert figures['answered'] == 2 and figures['all_ms']['count'] == 2 and figures['warmup'] == 3
    assert figures['with_guidance_step_ms']['count'] == 1


def test_gc_frozen_freezes_and_thaws() -> None:
    """Inside gc_frozen the objects alive are frozen (after a collection with collect=True); outside, thawed."""
    if gc.get_freeze_count():
        pytest.skip('something else froze objects in this process')
    alive = [object() for _ in range(10)]
    with gc_frozen(collect=True):
        assert gc.get_freeze_count() > len(alive)
        with gc_frozen():  # nested: leaves the outer freeze alone
            assert gc.get_freeze_count() > 0
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0
