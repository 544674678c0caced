"""Benchmark of replay: the real-time factor of a recorded S-shaped session replayed through the controller."""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from walkassist_ros.session.record import record_session
from walkassist_ros.session.replay import replay


def bench_replay(bag: str | os.PathLike[str] | None = None, repeat: int = 3, transport: str = 'direct'
                 ) -> dict[str, Any]:
    """Real-time factor of :func:`replay` on ``bag`` (default: a freshly recorded S-shaped session).

    Returns the session length [s], the median wall time [s] of the lock-step loop and of the
    whole call (with reading the parameters, the comparison, closing the bag) and their
    real-time factors, over ``repeat`` runs.
    """
    tmp = Path(tempfile.mkdtemp(prefix='walkassist_bench_replay_'))
    try:
        if bag is None:
            t = time.perf_counter()
            bag = record_session(tmp / 's_shape')
            record_wall = time.perf_counter() - t
        else:
            record_wall = None
        loops, totals = [], []
        result = None
        for k in range(repeat):
            t = time.perf_counter()
            result = replay(bag, out=tmp / f'replay_{k}', transport=transport)
            totals.append(time.perf_counter() - t)
            loops.append(result.wall_time)
        assert result is not None
        loop, total = statistics.median(loops), statistics.median(totals)
        return {
            'bag': str(bag), 'transport': transport, 'session_s': result.sim_duration,
            'input_messages': result.inputs, 'outputs': result.outputs,
            'loop_wall_s_median': loop, 'real_time_factor': result.sim_duration / loop,
            'call_wall_s_median': total, 'real_time_factor_call': result.sim_duration / total,
            'identical_to_recording': result.identical, 'repeat': repeat, 'record_wall_s': record_wall,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
