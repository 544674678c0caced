"""Tests of the echo floor (bench/echo.py) and the ratios to it that `walkassist bench` reports."""

from __future__ import annotations

import math
from typing import Any

import pytest

from walkassist_ros.bench.echo import RATIO_FIGURES, echo_ratios
from walkassist_ros.bench.run import SECTIONS, run_bench, with_echo
from walkassist_ros.control.params import load_config


def _sane(fig: dict[str, Any]) -> None:
    for key in ('p50', 'p99', 'max'):
        assert math.isfinite(fig[key]) and fig[key] > 0, (key, fig)
    assert fig['p50'] <= fig['p99'] <= fig['max']


def test_echo_is_a_section_before_latency() -> None:
    """`echo` is a bench section, listed before the sections that report ratios to it."""
    names = list(SECTIONS)
    assert 'echo' in names
    assert all(names.index('echo') < names.index(s) for s in RATIO_FIGURES)


@pytest.mark.parametrize(('asked', 'run'), [
    (['latency'], ['echo', 'latency']),
    (['guidance', 'can_latency', 'latency'], ['guidance', 'echo', 'can_latency', 'latency']),
    (['latency', 'echo'], ['echo', 'latency']),
    (['echo'], ['echo']),
    (['guidance', 'bag'], ['guidance', 'bag']),
])
def test_latency_sections_bring_the_echo_floor(asked: list[str], run: list[str]) -> None:
    """Sections latency and can_latency run `echo` once, before the first of them; other sections are left as asked."""
    assert with_echo(asked) == run


def test_ratios_of_the_can_latency_figures() -> None:
    """can_latency's bus and end-to-end p50/p99 (all, and guidance-step samples) over the echo floor's p99."""
    fig = {'count': 10, 'p50': 1.5, 'p99': 3.0, 'max': 4.0}
    result = {name: dict(fig) for name in RATIO_FIGURES['can_latency']}
    result['bus_with_guidance_step_ms'] = {'count': 0}
    ratios = echo_ratios('can_latency', result, {'all_ms': {'count': 2000, 'p50': 0.25, 'p99': 0.5, 'max': 1.0}})
    assert ratios == {'echo_p99_ms': 0.5, 'bus_ms': {'p50': 3.0, 'p99': 6.0}, 'all_ms': {'p50': 3.0, 'p99': 6.0},
                      'with_guidance_step_ms': {'p50': 3.0, 'p99': 6.0}}
    assert echo_ratios('can_latency', result, {'error': 'RuntimeError: x'}) is None
    assert echo_ratios('can_latency', {'error': 'RuntimeError: x'}, {'all_ms': fig}) is None
    assert echo_ratios('guidance', result, {'all_ms': fig}) is None


def test_latency_with_the_echo_floor_of_the_same_run() -> None:
    """`--only latency` also runs echo: 2,000 samples sent, sane figures, latency p50/p99 over echo's p99."""
    out = run_bench(load_config(), ['latency'])
    echo = out['echo']
    assert 'error' not in echo, echo
    # a loaded machine may drop a few samples (keep-last QoS): the figures are over those answered
    assert echo['sent'] == 2000 and 0 < echo['answered'] == echo['all_ms']['count'] <= 2000
    assert echo['executor'] == out['latency']['executor'] == 'events'
    _sane(echo['all_ms'])
    lat = out['latency']
    assert 'error' not in lat, lat
    ratios = lat['ratio_to_echo_p99']
    assert set(ratios) == {'echo_p99_ms', 'all_ms', 'with_guidance_step_ms'}
    assert ratios['echo_p99_ms'] == echo['all_ms']['p99']
    for name in RATIO_FIGURES['latency']:
        for q in ('p50', 'p99'):
            assert math.isfinite(ratios[name][q]) and ratios[name][q] > 0
            assert ratios[name][q] == pytest.approx(lat[name][q] / echo['all_ms']['p99'])
    # issue 13's latency targets read these ratios
    rows = [r for r in out['targets'] if r['section'] == 'latency']
    assert len(rows) == 2 and all(r['measured'] is not None and r['measured'] > 0 for r in rows)
