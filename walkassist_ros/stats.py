"""The one statistics helper of the package: count, mean, median, 99th percentile and maximum of samples.

Percentiles are numpy's (linear interpolation between the closest ranks), so every figure
that says p99 in a result, a benchmark or the README means the same thing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ['summary']


def summary(values: Iterable[float], scale: float = 1.0) -> dict[str, float]:
    """``count``, ``mean``, ``p50``, ``p99`` and ``max`` of ``values`` times ``scale`` (in the values' unit x scale).

    With no values the count is 0 and the others are NaN.
    """
    a = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float) * scale
    if not a.size:
        return {'count': 0, 'mean': math.nan, 'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    p50, p99 = np.percentile(a, (50, 99))
    return {'count': int(a.size), 'mean': float(a.mean()), 'p50': float(p50), 'p99': float(p99), 'max': float(a.max())}
