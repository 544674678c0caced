"""The harness of the latency sections: a paced sender thread, answers matched by stamp, the latency figures.

A sender thread calls ``send(k)`` at ``rate`` Hz of wall time (``time.perf_counter``, the
system's monotonic clock) while the main thread spins the executor; each sent message is
remembered by its header stamp [ns] with the perf_counter time it left, and its answer (a
message carrying the same stamp) gives the latency [ms]. ``latency`` (the controller node)
and ``echo`` (the trivial echo node, the floor) use this one harness, so their figures
compare.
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
from walkassist_ros.stats import summary

__all__ = ['StampClock', 'latency_stats', 'run_paced', 'split_latencies', 'wheel_speeds', 'wheel_state']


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

    def __init__(self) -> None:
        """Nothing sent yet."""
        self._sent: dict[int, float] = {}
        self.latencies: list[tuple[float, bool]] = []

    def sent(self, stamp: Any) -> None:
        """The message stamped ``stamp`` leaves now."""
        self._sent[_key(stamp)] = time.perf_counter()

    def answered(self, stamp: Any, stepped: Callable[[], bool] | None = None) -> bool:
        """The answer to the message stamped ``stamp`` is here; False if no such message is waiting.

        ``stepped`` (called only for a waiting message) tells whether the sample started a guidance step.
        """
        t0 = self._sent.pop(_key(stamp), None)
        if t0 is None:
            return False
        step = bool(stepped()) if stepped is not None else False
        self.latencies.append(((time.perf_counter() - t0) * 1e3, step))
        return True

    def figures(self, samples: int) -> dict[str, Any]:
        """p50/p99/max [ms] over all answers and over those that started a guidance step; answered and sent."""
        a, s = split_latencies(self.latencies)
        return {'all_ms': latency_stats(a), 'with_guidance_step_ms': latency_stats(s), 'answered': int(len(a)),
                'sent': samples}


def run_paced(ex: Executor, samples: int, rate: float, send: Callable[[int], None], *, lead: float = 0.2,
              tail: float = 0.3) -> None:
    """Call ``send(k)``, k = 0 .. samples - 1, from a thread at ``rate`` [Hz] of wall time; spin ``ex`` meanwhile.

    The first call comes ``lead`` s after the start; spinning goes on ``tail`` s after the last
    (for the late answers). Returns when the thread is done.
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

    thread = threading.Thread(target=drive, name='bench sender', daemon=True)
    thread.start()
    while not done.is_set():
        ex.spin_once(timeout_sec=0.05)
    thread.join()
