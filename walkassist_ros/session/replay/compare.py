"""The replayed commands beside the recorded ones: keys per output topic, and the comparison.

Per compared topic (``wheel_torque_cmd``: efforts [N m], ``odom``: position [m],
``guidance_status``: gains [N m s/rad]) the samples are matched by stamp (and by their order
among equal stamps); :class:`Comparison` holds the matched, missing and extra counts, the
largest and mean difference and the first divergence beyond the tolerance.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from walkassist_ros.bag.decode import message_decoder
from walkassist_ros.session.series import stamp_ns


@dataclass
class Comparison:
    """Recorded against replayed values of one output topic, matched sample by sample."""

    topic: str
    #: What is compared and its unit, e.g. 'effort' and 'N m'.
    quantity: str
    unit: str
    recorded: int
    replayed: int
    matched: int
    #: Largest and mean absolute difference over the matched samples (in ``unit``).
    max_diff: float
    mean_diff: float
    #: Samples whose difference exceeds the tolerance (or whose holding-brake request differs).
    diverged: int
    #: Walk time [s] (since the first wheel_states stamp) of the first diverging sample, or None.
    first_divergence: float | None
    #: Samples whose holding-brake request differs (wheel_torque_cmd only).
    hold_mismatch: int = 0

    def row(self) -> str:
        """One line of the comparison table."""
        first = '-' if self.first_divergence is None else f'{self.first_divergence:.3f} s'
        extra = f', hold differs {self.hold_mismatch}x' if self.hold_mismatch else ''
        return (f'{self.topic:<18} {self.quantity + " [" + self.unit + "]":<18} '
                f'{self.matched:>6}/{self.recorded:<6} {self.max_diff:>11.4g} {self.mean_diff:>11.4g} '
                f'{self.diverged:>8} {first:>12}{extra}')


def effort_key(msg: Any) -> tuple[int, tuple[float, ...], bool]:
    """(stamp [ns], efforts [N m], holding brake asked for) of a JointState torque command."""
    return stamp_ns(msg.header.stamp), tuple(msg.effort), len(msg.position) > 0


def odom_key(msg: Any) -> tuple[int, tuple[float, ...], bool]:
    """(stamp [ns], position (x, y) [m], False) of an Odometry."""
    p = msg.pose.pose.position
    return stamp_ns(msg.header.stamp), (p.x, p.y), False


def status_key(msg: Any) -> tuple[str, tuple[float, ...], bool]:
    """(the status's 't', gains (K_r, K_l) [N m s/rad], hold) of a guidance DiagnosticStatus."""
    kv = {k.key: k.value for k in msg.values}
    try:
        return kv.get('t', ''), (float(kv['K_r']), float(kv['K_l'])), kv.get('hold') == 'True'
    except (KeyError, ValueError):
        return kv.get('t', ''), (), False


def row_extractors() -> dict[str, Callable[[bytes], tuple[Any, tuple[float, ...], bool]]]:
    """Per compared output topic: serialized CDR -> its comparison key (the generated decoders, bag/decode.py)."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    joint, odom, status = message_decoder(JointState), message_decoder(Odometry), message_decoder(DiagnosticStatus)
    return {'wheel_torque_cmd': lambda d: effort_key(joint(d)), 'odom': lambda d: odom_key(odom(d)),
            'guidance_status': lambda d: status_key(status(d))}


#: What is compared per output topic: (key function, quantity, unit, distance of two value tuples).
COMPARED: dict[str, tuple[Callable[[Any], tuple[Any, tuple[float, ...], bool]], str, str]] = {
    'wheel_torque_cmd': (effort_key, 'effort', 'N m'),
    'odom': (odom_key, 'position', 'm'),
    'guidance_status': (status_key, 'K', 'N m s/rad'),
}


def distance(topic: str, a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Distance of two value tuples: planar [m] for odom, the largest difference otherwise."""
    if len(a) != len(b):
        return math.inf
    if not a:
        return 0.0
    if topic == 'odom':
        return math.hypot(a[0] - b[0], a[1] - b[1])
    return max(abs(x - y) if not (math.isnan(x) and math.isnan(y)) else 0.0 for x, y in zip(a, b))


def compare(topic: str, recorded: list[tuple[Any, tuple[float, ...], bool]],
            replayed: list[tuple[Any, tuple[float, ...], bool]], tolerance: float,
            when: Callable[[Any], float | None]) -> Comparison:
    """Match samples by key (stamp; status: its 't'), k-th occurrence with k-th; compare the values."""
    def index(rows: list[tuple[Any, tuple[float, ...], bool]]) -> dict[tuple[Any, int], tuple[tuple[float, ...], bool]]:
        seen: dict[Any, int] = {}
        out = {}
        for key, values, hold in rows:
            k = seen.get(key, 0)
            seen[key] = k + 1
            out[(key, k)] = (values, hold)
        return out

    rec, rep = index(recorded), index(replayed)
    diffs: list[float] = []
    diverged = holds = 0
    first: float | None = None
    keys = [k for k in rec if k in rep]
    for k in keys:
        (a, ha), (b, hb) = rec[k], rep[k]
        d = distance(topic, a, b)
        hold_diff = topic == 'wheel_torque_cmd' and ha != hb
        holds += hold_diff
        if math.isfinite(d):
            diffs.append(d)
        if d > tolerance or hold_diff:
            diverged += 1
            t = when(k[0])
            if t is not None and (first is None or t < first):
                first = t
    _, quantity, unit = COMPARED[topic]
    return Comparison(topic=topic, quantity=quantity, unit=unit, recorded=len(rec), replayed=len(rep),
                      matched=len(keys), max_diff=max(diffs) if diffs else 0.0,
                      mean_diff=statistics.fmean(diffs) if diffs else 0.0, diverged=diverged,
                      first_divergence=first, hold_mismatch=holds)


def walk_time(t0_ns: int) -> Callable[[Any], float | None]:
    """Key (a stamp [ns]) -> walk time [s] after ``t0_ns`` (None for other keys)."""
    def when(key: Any) -> float | None:
        return (key - t0_ns) * 1e-9 if isinstance(key, int) else None
    return when


def status_time(t0_ns: int) -> Callable[[Any], float | None]:
    """Key (a status's 't' [s]) -> walk time [s] after ``t0_ns`` (None if not a number)."""
    def when(key: Any) -> float | None:
        try:
            return float(key) - t0_ns * 1e-9
        except (TypeError, ValueError):
            return None
    return when
