"""The speed targets of issue 13 checked against one `walkassist bench` run, beside the echo floor.

Each :class:`Target` names a figure of the bench's JSON (a path of keys into one section),
the bound it must meet and its unit. :func:`check_targets` reads them off one run's output and
says which are met; a section that was not run or failed gives ``None`` for its targets.
:func:`targets_table` prints them as a Markdown table, the echo floor's p99 first.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ['TARGETS', 'Target', 'check_targets', 'targets_table']


@dataclass(frozen=True)
class Target:
    """One speed target: ``path`` (section, then keys) into the bench output, bound and unit.

    ``kind`` is ``'max'`` (the figure must be at most ``bound``) or ``'min'`` (at least).
    ``echo_ratio`` is True when the bound is a multiple of the echo floor's p99 of the same run
    (the figure is then the ratio ``ratio_to_echo_p99`` reports).
    """

    figure: str
    path: tuple[str, ...]
    kind: str
    bound: float
    unit: str
    echo_ratio: bool = False


#: The table of issue 13 (one bench run must meet every row).
TARGETS: tuple[Target, ...] = (
    Target('guidance step, back to back, median', ('guidance', 'guidance_step_back_to_back_ms', 'p50'),
           'max', 0.10, 'ms'),
    Target('guidance step inside the closed loop, median', ('guidance', 'guidance_step_ms', 'p50'), 'max', 0.15, 'ms'),
    Target('closed-loop S-shaped simulation', ('guidance', 'closed_loop', 's_shape', 'real_time_factor'),
           'min', 150.0, 'x real time'),
    Target('wheel state -> torque, p99, all samples', ('latency', 'ratio_to_echo_p99', 'all_ms', 'p99'),
           'max', 2.0, 'x echo p99', echo_ratio=True),
    Target('the same, samples that start a guidance step',
           ('latency', 'ratio_to_echo_p99', 'with_guidance_step_ms', 'p99'), 'max', 2.0, 'x echo p99', echo_ratio=True),
    Target('CAN feedback frame -> torque frame, end to end, step samples, p99',
           ('can_latency', 'with_guidance_step_ms', 'p99'), 'max', 3.0, 'ms'),
    Target('node graph on simulated time, topic mock', ('graph', 'real_time_factor'), 'min', 15.0, 'x real time'),
    Target('node graph on simulated time, CAN', ('graph_can', 'real_time_factor'), 'min', 5.0, 'x real time'),
    Target('replay of the S-shaped session, lock-step loop', ('replay', 'real_time_factor'),
           'min', 100.0, 'x real time'),
)


def _lookup(out: Mapping[str, Any], path: Sequence[str]) -> float | None:
    node: Any = out
    for key in path:
        if not isinstance(node, Mapping) or key not in node or 'error' in node:
            return None
        node = node[key]
    if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node):
        return None
    return float(node)


def check_targets(out: Mapping[str, Any], targets: Sequence[Target] = TARGETS) -> list[dict[str, Any]]:
    """Each target with the figure measured in ``out`` (a run_bench result) and whether it is met.

    ``measured`` and ``met`` are None for a section not in ``out`` or one that failed.
    """
    rows = []
    for t in targets:
        value = _lookup(out, t.path)
        met = None if value is None else (value <= t.bound if t.kind == 'max' else value >= t.bound)
        rows.append({'figure': t.figure, 'section': t.path[0], 'measured': value, 'unit': t.unit,
                     'target': f'{"<=" if t.kind == "max" else ">="} {t.bound:g} {t.unit}', 'met': met})
    return rows


def targets_table(out: Mapping[str, Any], targets: Sequence[Target] = TARGETS) -> str:
    """Markdown: the echo floor's p99 of the run, then one row per target (measured, target, met)."""
    floor = _lookup(out, ('echo', 'all_ms', 'p99'))
    lines = [f'echo floor p99: {floor:.3f} ms' if floor is not None else 'echo floor p99: not measured', '',
             '| figure | measured | target | met | section |', '|---|---|---|---|---|']
    for row in check_targets(out, targets):
        value = '-' if row['measured'] is None else f'{row["measured"]:.3g} {row["unit"]}'
        met = '-' if row['met'] is None else ('yes' if row['met'] else 'no')
        lines.append(f'| {row["figure"]} | {value} | {row["target"]} | {met} | {row["section"]} |')
    return '\n'.join(lines)
