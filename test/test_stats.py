"""Tests of walkassist_ros.stats: one definition of p50 and p99 for every figure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from walkassist_ros.stats import summary


def test_summary_is_numpys_percentiles_scaled() -> None:
    """count, mean, p50, p99 and max of 1..100 [ns] in ms: numpy's linear percentiles, scaled."""
    s = summary(range(1, 101), 1e-6)
    assert s['count'] == 100
    assert s['mean'] == pytest.approx(50.5e-6)
    assert s['p50'] == pytest.approx(float(np.percentile(np.arange(1, 101), 50)) * 1e-6)
    assert s['p99'] == pytest.approx(99.01e-6)
    assert s['max'] == pytest.approx(100e-6)


def test_no_samples_is_count_zero_and_nan() -> None:
    """No values: count 0, every figure NaN (not an exception)."""
    s = summary([])
    assert s['count'] == 0 and all(math.isnan(s[k]) for k in ('mean', 'p50', 'p99', 'max'))
