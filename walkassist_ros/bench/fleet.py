"""Benchmark of fleet replay: 8 session bags x 2 parameter files on a process pool of 1 worker, then of 2.

The bags: a full S-shaped and a full turn-around session, recorded once each and copied
to 4 bags apiece (a copy replays exactly as much as the original; recording 8 sessions
would only make the benchmark slower). The parameter files: a slower reference speed
(guidance.v_bar 0.1 m/s) and a faster one (0.4 m/s). Each pool is started inside the timed
call (what ``walkassist replay`` costs), and the load average of the machine is reported
before and after, since a second busy core halves the speed-up.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from walkassist_ros.session.fleet import run_fleet
from walkassist_ros.session.record import record_session

#: The bench's parameter files: name -> guidance.v_bar [m/s].
PARAMS = {'slow': 0.1, 'fast': 0.4}


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def bench_fleet(copies: int = 4, worker_counts: tuple[int, ...] = (1, 2),
                domains: range | None = None) -> dict[str, Any]:
    """Wall time [s] of the fleet replay of ``2 * copies`` bags x 2 parameter files per worker count, and the ratio.

    ``domains``: the ROS_DOMAIN_IDs the workers claim (default: the fleet's default range).
    Returns the bags, pairs, per worker count the wall time, the sums of the pairs' own wall
    and CPU times, the cores they kept busy on average (CPU over wall; below the worker count:
    the pairs waited for a core another process held) and the load average before and after,
    and ``speedup`` (first count's wall time over the last's).
    """
    tmp = Path(tempfile.mkdtemp(prefix='walkassist_bench_fleet_'))
    try:
        t = time.perf_counter()
        originals = [record_session(tmp / name, name) for name in ('s_shape', 'turn_around')]
        record_wall = time.perf_counter() - t
        bags = []
        for k in range(copies):
            for src in originals:
                dst = tmp / f'{src.name}_{k}'
                shutil.copytree(src, dst)
                bags.append(dst)
        params = []
        for name, v_bar in PARAMS.items():
            p = tmp / f'{name}.yaml'
            p.write_text(f'/**:\n  ros__parameters:\n    guidance:\n      v_bar: {v_bar}\n', encoding='utf-8')
            params.append(p)
        runs: dict[str, Any] = {}
        outcomes = []
        extra = {} if domains is None else {'domains': domains}
        for n in worker_counts:
            load_before = _load()
            t = time.perf_counter()
            result = run_fleet(bags, params, workers=n, **extra)
            wall = time.perf_counter() - t
            if result.failed:
                msg = f'fleet bench: {len(result.failed)} pairs failed, first: {result.failed[0].error}'
                raise RuntimeError(msg)
            outcomes.append([r.outcome() for r in result.rows])
            cpu = sum(r.cpu_s for r in result.rows)
            runs[f'workers_{n}'] = {'wall_s': wall, 'pairs_wall_s_sum': sum(r.wall_s for r in result.rows),
                                    'pairs_cpu_s_sum': cpu, 'cores_used': cpu / wall,
                                    'load_before': load_before, 'load_after': _load()}
        first, last = runs[f'workers_{worker_counts[0]}'], runs[f'workers_{worker_counts[-1]}']
        return {
            'bags': len(bags), 'distinct_sessions': len(originals), 'parameter_files': len(params),
            'pairs': len(bags) * len(params), 'session_s': sorted({r[-1] for r in outcomes[0]}),
            'record_wall_s': record_wall, 'cpus': os.cpu_count(), **runs,
            'speedup': first['wall_s'] / last['wall_s'],
            'same_results': all(o == outcomes[0] for o in outcomes),
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
