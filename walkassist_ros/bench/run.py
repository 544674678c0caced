"""`walkassist bench`: every speed goal of the project measured in one run, as JSON.

Sections (``--only`` picks some): ``guidance`` (the MPC step per call over
both scenarios, and whole closed-loop simulations), ``echo`` (the floor: a trivial
rclpy node echoing JointState, same executor, harness and clock as ``latency``), ``latency``
(wheel state to torque command through the controller node, in one process), ``graph``
(the node graph's S-shaped run on simulated time, topic-level mock),
``can`` (bus load, frame costs, feedback-to-torque latency of the CAN layer on
a virtual bus), ``cia402`` (the bus load with CiA 402 drives at the default rates, bring-up,
SYNC period and SYNC-to-TPDO time of the CANopen master against the emulated drives),
``can_latency`` (feedback frame to torque frame through the CAN and ROS nodes), ``graph_can``
(the S-shaped run through the CAN nodes), ``bag``
(the recorder's writer), ``recorder`` (the recorder node against a publisher
process at 20,000 msg/s), ``replay`` (a recorded session through the controller), ``fleet`` (8 session
bags x 2 parameter files replayed on 1 worker and on 2: the speed-up). Medians and
percentiles come from this one run; the machine's load is what it is, so compare ratios measured
together. ``latency`` and ``can_latency`` also report their p50 and p99 as ratios to the echo
floor's p99 of the same run (``ratio_to_echo_p99``); asking for either runs ``echo`` before it.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from walkassist_ros.bench import bag as bag_bench
from walkassist_ros.bench import can as can_bench
from walkassist_ros.bench import echo, graph
from walkassist_ros.bench import fleet as fleet_bench
from walkassist_ros.bench import replay as replay_bench
from walkassist_ros.bench.echo import RATIO_FIGURES, echo_ratios
from walkassist_ros.bench.targets import check_targets
from walkassist_ros.control.guidance import Guidance
from walkassist_ros.control.params import Config
from walkassist_ros.session.graph import run_graph
from walkassist_ros.session.record import record_session
from walkassist_ros.sim.walk import SCENARIOS, run_walk
from walkassist_ros.stats import summary

__all__ = ['SECTIONS', 'run_bench', 'with_echo']

log = logging.getLogger(__name__)


def _stats(values_ms: list[float]) -> dict[str, float]:
    s = summary(values_ms)
    return {'mean': s['mean'], 'p50': s['p50'], 'p99': s['p99'], 'count': s['count']}


def bench_guidance(config: Config, repeat: int = 3) -> dict[str, Any]:
    """The guidance step's time per call [ms] over both scenarios, and the closed loop's real-time factor.

    ``guidance_step_ms`` is timed inside the closed loop (between plant integrations);
    ``guidance_step_back_to_back_ms`` steps a fresh Guidance over the same measurements one
    after the other (warm caches), the figure comparable with the paper's planning time.
    """
    steps: list[float] = []
    back_to_back: list[float] = []
    runs: dict[str, Any] = {}
    for name in SCENARIOS:
        walls = []
        result = None
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = run_walk(name, config)
            walls.append(time.perf_counter() - t0)
            steps.extend(result.step_times_ms)
        assert result is not None
        sc = SCENARIOS[name]
        for _ in range(repeat):
            guidance = Guidance(config)
            guidance.plan_route(sc.start, sc.goal)
            for m in result.measurements:
                t0 = time.perf_counter_ns()
                guidance.step(m)
                back_to_back.append((time.perf_counter_ns() - t0) / 1e6)
        wall = float(np.median(walls))
        runs[name] = {'sim_duration_s': result.duration, 'wall_s_median': wall,
                      'real_time_factor': result.duration / wall, 'goal_reached': bool(result.goal_reached)}
    return {'guidance_step_ms': _stats(steps), 'guidance_step_back_to_back_ms': _stats(back_to_back),
            'closed_loop': runs, 'repeat': repeat}


def bench_echo(config: Config, repeat: int = 3) -> dict[str, Any]:
    """The echo floor: JointState in, JointState out through a trivial node, 2,000 samples at 200 Hz [ms]."""
    return echo.bench_echo(2000, 200.0, executor='events')


def bench_latency(config: Config, repeat: int = 3) -> dict[str, Any]:
    """Wheel state to torque command through the mpc_controller node [ms], also while guidance steps run."""
    return graph.bench_latency(executor='events', config=config)


def bench_graph(config: Config, repeat: int = 3) -> dict[str, Any]:
    """The S-shaped run of the node graph on simulated time: wall time and real-time factor."""
    return graph.bench_graph('s_shape', executor='events', config=config)


def bench_graph_can(config: Config, repeat: int = 3) -> dict[str, Any]:
    """The S-shaped run through the CAN nodes and the mock on a virtual bus: wall time and real-time factor."""
    res = run_graph('s_shape', config, executor='events', hardware='can')
    return {'scenario': 's_shape', 'hardware': 'can', 'sim_duration_s': res.duration, 'wall_s': res.wall_time,
            'real_time_factor': res.real_time_factor, 'goal_reached': res.goal_reached}


def bench_can_latency(config: Config, repeat: int = 3) -> dict[str, Any]:
    """Feedback frame to the torque frame it causes, through the CAN and ROS nodes in one process [ms]."""
    return can_bench.bench_can_latency(2000, executor='events', config=config)


def bench_can(config: Config, repeat: int = 3) -> dict[str, Any]:
    """CAN bus load at the DBC rates, encode/decode cost per frame and feedback-to-torque latency."""
    return can_bench.bench_can()


def bench_cia402(config: Config, repeat: int = 3) -> dict[str, Any]:
    """Measure the CiA 402 drives: bus load at the default rates, bring-up, SYNC timing (emulated drives)."""
    return can_bench.bench_cia402()


def bench_bag(config: Config, repeat: int = 3) -> dict[str, Any]:
    """Messages per second the bag writer takes, for the walker's message types; our MCAP writer beside mcap's."""
    return {**bag_bench.bench_writer(), 'mcap_writers': bag_bench.bench_mcap_writers(repeat=repeat)}


def bench_recorder(config: Config, repeat: int = 3) -> dict[str, Any]:
    """The recorder node against a publisher process sending the walker's types at 20,000 msg/s for 3 s."""
    return bag_bench.bench_recorder(20_000.0, 3.0)


def bench_reader(config: Config, repeat: int = 3) -> dict[str, Any]:
    """Reading a freshly recorded S-shaped session: our Reader beside the mcap library's and rosbags' [s]."""
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix='walkassist_bench_reader_'))
    try:
        return bag_bench.bench_reader(record_session(tmp / 's_shape'), repeat=max(repeat, 5))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_replay(config: Config, repeat: int = 3) -> dict[str, Any]:
    """Replay of a freshly recorded S-shaped session through the real controller: real-time factor."""
    return replay_bench.bench_replay(repeat=repeat)


def bench_fleet(config: Config, repeat: int = 3) -> dict[str, Any]:
    """Fleet replay of 8 session bags x 2 parameter files on 1 worker and on 2: wall times and their ratio."""
    return fleet_bench.bench_fleet()


SECTIONS: dict[str, Callable[[Config, int], dict[str, Any]]] = {
    'guidance': bench_guidance,
    'echo': bench_echo,
    'latency': bench_latency,
    'graph': bench_graph,
    'can': bench_can,
    'cia402': bench_cia402,
    'can_latency': bench_can_latency,
    'graph_can': bench_graph_can,
    'bag': bench_bag,
    'recorder': bench_recorder,
    'reader': bench_reader,
    'replay': bench_replay,
    'fleet': bench_fleet,
}


def with_echo(sections: list[str]) -> list[str]:
    """``sections`` in order, with ``echo`` (once) just before the first section that reports ratios to it."""
    if not any(s in RATIO_FIGURES for s in sections):
        return list(sections)
    rest = [s for s in sections if s != 'echo']
    first = next(i for i, s in enumerate(rest) if s in RATIO_FIGURES)
    return [*rest[:first], 'echo', *rest[first:]]


def run_bench(config: Config, sections: list[str], repeat: int = 3) -> dict[str, Any]:
    """Run the named sections (and ``echo`` for the ratios, :func:`with_echo`); a failing one reports its error.

    ``targets`` lists issue 13's speed targets with the figures of this run (bench/targets.py).
    """
    out: dict[str, Any] = {
        'machine': {'python': sys.version.split()[0], 'numpy': np.__version__, 'cpu': platform.processor() or
                    platform.machine(), 'time': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
                    'load_average_before': os.getloadavg()[0]},
    }
    for name in with_echo(sections):
        t0 = time.perf_counter()
        try:
            out[name] = SECTIONS[name](config, repeat)
        except Exception as err:  # a benchmark must report, not crash the others
            log.exception('bench section %s failed', name)
            out[name] = {'error': f'{type(err).__name__}: {err}'}
        ratios = echo_ratios(name, out[name], out.get('echo', {}))
        if ratios is not None:
            out[name]['ratio_to_echo_p99'] = ratios
        print(f'walkassist bench: {name} took {time.perf_counter() - t0:.1f} s', file=sys.stderr)
    out['machine']['load_average_after'] = os.getloadavg()[0]
    out['targets'] = check_targets(out)
    return out
