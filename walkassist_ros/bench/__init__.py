"""The benchmarks of ``walkassist bench``: one module per part (graph, CAN, bags, replay); no test times anything."""

from __future__ import annotations

from .run import SECTIONS, run_bench

__all__ = ['SECTIONS', 'run_bench']
