"""The harness of the latency sections: a paced sender thread, answers matched by stamp, the latency figures.

A sender thread calls ``send(k)`` at ``rate`` Hz of wall time (``time.perf_counter``, the
system's monotonic clock) while the main thread spins the executor; each sent message is
remembered by its header stamp [ns] with the perf_counter time it left, and its answer (a
message carrying the same stamp) gives the latency [ms]. ``latency`` (the controller node)
and ``echo`` (the trivial echo node, the floor) use this one harness, so their figures
compare: both measure the steady state, after the same ``WARMUP`` samples (the first ones
of a run pay for one-off work: the first message of each type, the status changes logged
when the inputs arrive), with the start-up objects frozen out of the garbage collector's
passes as ``spin_nodes`` does on the robot.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from rclpy.executors import Executor
from sensor_msgs.msg import JointState

from walkassist_ros.nodes import topics
from walkassist_ros.runtime import gc_frozen
from walkassist_ros.stats import summary

__all__ = ['WARMUP', 'StampClock', 'latency_stats', 'run_paced', 'split_latencies', 'wheel_speeds', 'wheel_state']


#: Samples sent (at the same rate) before the measured ones, answered but not counted (0.5 s at 200 Hz).
WARMUP = 100


def split_latencies(lat: Sequence[tuple[float, bool]]) -> tuple[np.ndarray, np.ndarray]:
    """All latencies [ms], and those of the samples that started a guidance step."""
    return np.asarray([x for x, _ in lat]), np.asarray([x for x, step in lat if step])


def latency_stats(v: np.ndarray) -> dict[str, float]:
    """count, p50, p99, max of latencies [ms]."""
    if not len(v):
        return {'count': 0}
    s = summary(v)
    return {'count': s['count'], 'p50': s['p50'], 'p99': s['p99'], 'max': s['max']}


def wheel_speeds(k: int, w: float) -> tuple[float, float]:
    """The k-th sample's wheel speeds [rad/s]: both wheels at ``w``, the right one rippling by 5 %."""
    return w * (1 + 0.05 * math.sin(k / 40)), w


def wheel_state(stamp: Any, k: int, w: float, positions: tuple[float, float] = (0.0, 0.0)) -> JointState:
    """The k-th wheel state the sender publishes: :func:`wheel_speeds`, wheel angles ``positions`` [rad]."""
    m = JointState()
    m.header.stamp = stamp
    m.name = list(topics.WHEEL_NAMES)
    m.velocity = list(wheel_speeds(k, w))
    m.position = list(positions)
    return m


def _key(stamp: Any) -> int:
    """A builtin_interfaces/Time as integer ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class StampClock:
    """The send times (perf_counter [s]) of messages by their header stamp, and the latencies [ms] of their answers."""

    def __init__(self, warmup: int = 0) -> None:
        """Nothing sent yet; the first ``warmup`` messages sent are answered but not measured."""
        self._sent: dict[int, float | None] = {}  # None: a warm-up message
        self._warmup = warmup
        self._count = 0
        self.latencies: list[tuple[float, bool]] = []

    def sent(self, stamp: Any) -> None:
        """The message stamped ``stamp`` leaves now."""
        self._count += 1
        self._sent[_key(stamp)] = time.perf_counter() if self._count > self._warmup else None

    def answered(self, stamp: Any, stepped: Callable[[], bool] | None = None) -> bool:
        """The answer to the message stamped ``stamp`` is here; False if no such message is waiting.

        ``stepped`` (called only for a waiting message) tells whether the sample started a guidance step.
        """
        t = time.perf_counter()
        key = _key(stamp)
        if key not in self._sent:
            return False
        t0 = self._sent.pop(key)
        step = bool(stepped()) if stepped is not None else False
        if t0 is not None:
            self.latencies.append(((t - t0) * 1e3, step))
        return True

    def figures(self, samples: int) -> dict[str, Any]:
        """p50/p99/max [ms] over all answers and over those that started a guidance step; answered and sent."""
        a, s = split_latencies(self.latencies)
        return {'all_ms': latency_stats(a), 'with_guidance_step_ms': latency_stats(s), 'answered': int(len(a)),
                'sent': samples, 'warmup': self._warmup}


def run_paced(ex: Executor, samples: int, rate: float, send: Callable[[int], None], *, lead: float = 0.2,
              tail: float = 0.3) -> None:
    """Call ``send(k)``, k = 0 .. samples - 1, from a thread at ``rate`` [Hz] of wall time; spin ``ex`` meanwhile.

    The first call comes ``lead`` s after the start; spinning goes on ``tail`` s after the last
    (for the late answers), the start-up objects frozen out of the collector's passes
    (``gc_frozen``, as ``spin_nodes``). Returns when the thread is done.
    """
    period = 1.0 / rate
    done = threading.Event()

    def drive() -> None:
        """The sender's own thread publishes at ``rate`` Hz of wall time, like a drive would."""
        t_next = time.perf_counter() + lead
        try:
            for k in range(samples):
                while (d := t_next - time.perf_counter()) > 0:
                    time.sleep(min(d, 0.001))
                t_next += period
                send(k)
            time.sleep(tail)
        finally:
            done.set()

    with gc_frozen(collect=True):
        thread = threading.Thread(target=drive, name='bench sender', daemon=True)
        thread.start()
        while not done.is_set():
            ex.spin_once(timeout_sec=0.05)
        thread.join()
