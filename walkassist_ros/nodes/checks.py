"""Input checks and time of the nodes: stamps to seconds, freshness, finite and in range, quaternions."""

from __future__ import annotations

import math
from collections.abc import Iterable

from builtin_interfaces.msg import Time as TimeMsg
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time

__all__ = ['FUTURE_TOLERANCE', 'check_finite', 'check_fresh', 'check_range', 'now_sec', 'quaternion_yaw',
           'stamp_age', 'time_parts', 'to_sec', 'to_time_msg', 'yaw_quaternion']


def to_sec(t: TimeMsg | Time | Duration) -> float:
    """Seconds of a builtin_interfaces/Time, an rclpy Time or an rclpy Duration."""
    if type(t) is TimeMsg:
        return float(t.sec) + float(t.nanosec) * 1e-9
    if isinstance(t, Time):
        return t.nanoseconds * 1e-9
    if isinstance(t, Duration):
        return t.nanoseconds * 1e-9
    return float(t.sec) + float(t.nanosec) * 1e-9


def to_time_msg(seconds: float) -> TimeMsg:
    """builtin_interfaces/Time of ``seconds`` (>= 0, finite)."""
    sec, nanosec = time_parts(seconds)
    return TimeMsg(sec=sec, nanosec=nanosec)


def time_parts(seconds: float) -> tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time for ``seconds`` (>= 0, finite), to fill a message in place."""
    if not (math.isfinite(seconds) and seconds >= 0.0):
        msg = f'time must be finite and >= 0 s, got {seconds!r}'
        raise ValueError(msg)
    return divmod(int(round(seconds * 1e9)), 1_000_000_000)


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by theta [rad] about z."""
    return 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] of a quaternion (ZYX convention)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def now_sec(node: Node) -> float:
    """The node's clock (sim time if use_sim_time), s.

    Read from the clock's handle (what ``Clock.now()`` reads) without building an rclpy
    Time: this is called several times per 5 ms sample.
    """
    return node.get_clock().handle.get_now().nanoseconds * 1e-9


def stamp_age(stamp: TimeMsg, now: float | Time) -> float:
    """Age of a header stamp at ``now`` (s, or an rclpy Time), s; negative if the stamp is in the future."""
    now_s = to_sec(now) if isinstance(now, Time) else float(now)
    return now_s - to_sec(stamp)


#: How far [s] a stamp may lie ahead of the receiving node's clock (clock skew, a /clock message
#: a tick late on simulated time) before the message is refused as stamped in the future.
FUTURE_TOLERANCE = 0.02


def check_fresh(what: str, stamp: TimeMsg, now: float | Time, max_age: float,
                max_future: float = FUTURE_TOLERANCE) -> str | None:
    """None if the stamp is set, at most ``max_age`` s old and at most ``max_future`` s ahead, else why.

    The reason is stable (it names the bound, not the age: ``stamp_age`` gives that), so that a
    diagnostic built from it does not change with every message.
    """
    if stamp.sec == 0 and stamp.nanosec == 0:
        return f'{what}: message has no stamp'
    age = stamp_age(stamp, now)
    if age > max_age:
        return f'{what}: stale (older than {max_age:.3f} s)'
    if age < -max_future:
        return f'{what}: stamped in the future (more than {max_future:.3f} s ahead)'
    return None


def check_finite(what: str, values: Iterable[float]) -> str | None:
    """None if every value is a finite number, else why."""
    for i, value in enumerate(values):
        if not math.isfinite(value):
            return f'{what}: value {i} is not finite ({value!r})'
    return None


def check_range(what: str, value: float, low: float, high: float) -> str | None:
    """None if ``low <= value <= high`` (and finite), else why."""
    if not math.isfinite(value):
        return f'{what}: not finite ({value!r})'
    if value < low or value > high:
        return f'{what}: {value:.6g} out of range [{low:.6g}, {high:.6g}]'
    return None
