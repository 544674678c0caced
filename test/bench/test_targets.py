"""Tests of issue 13's speed targets read off a bench run (bench/targets.py)."""

from __future__ import annotations

import pytest

from walkassist_ros.bench.run import run_bench
from walkassist_ros.bench.targets import TARGETS, Target, check_targets, targets_table
from walkassist_ros.control.params import load_config

MAX = Target('step', ('guidance', 'step_ms', 'p50'), 'max', 0.1, 'ms')
MIN = Target('replay', ('replay', 'real_time_factor'), 'min', 100.0, 'x real time')


@pytest.mark.parametrize(('out', 'met'), [
    ({'guidance': {'step_ms': {'p50': 0.09}}, 'replay': {'real_time_factor': 120.0}}, [True, True]),
    ({'guidance': {'step_ms': {'p50': 0.11}}, 'replay': {'real_time_factor': 99.0}}, [False, False]),
    ({'guidance': {'step_ms': {'p50': 0.1}}, 'replay': {'real_time_factor': 100.0}}, [True, True]),
    ({'guidance': {'error': 'RuntimeError: x'}}, [None, None]),
    ({'guidance': {'step_ms': {'p50': float('nan')}}, 'replay': {'real_time_factor': True}}, [None, None]),
])
def test_a_target_is_met_missed_or_not_measured(out: dict, met: list) -> None:
    """At most / at least the bound; a missing, failed, non-finite or non-number figure is not measured."""
    rows = check_targets(out, [MAX, MIN])
    assert [r['met'] for r in rows] == met
    assert rows[0]['target'] == '<= 0.1 ms' and rows[1]['target'] == '>= 100 x real time'


def test_the_table_leads_with_the_echo_floor() -> None:
    """The Markdown table names the echo floor's p99 first, then a row per target."""
    text = targets_table({'echo': {'all_ms': {'p99': 0.41}}, 'guidance': {'step_ms': {'p50': 0.2}}}, [MAX, MIN])
    lines = text.splitlines()
    assert lines[0] == 'echo floor p99: 0.410 ms'
    assert '| step | 0.2 ms | <= 0.1 ms | no | guidance |' in lines
    assert '| replay | - | >= 100 x real time | - | replay |' in lines
    assert targets_table({}, [MAX]).splitlines()[0] == 'echo floor p99: not measured'


def test_the_guidance_targets_read_the_figures_the_section_reports() -> None:
    """The guidance section's output holds the three figures its targets name (the paths are real)."""
    out = run_bench(load_config(), ['guidance'], repeat=1)
    rows = [r for r in out['targets'] if r['section'] == 'guidance']
    assert len(rows) == 3 and all(r['measured'] is not None and r['measured'] > 0 for r in rows)
    assert {r['section'] for r in out['targets']} == {t.path[0] for t in TARGETS}
