"""Live replay: publish a bag's topics at their recorded pace (times a rate factor), with /clock, to running nodes.

:func:`play` publishes each message's recorded bytes unchanged (rclpy publishes
serialized data, so nothing is deserialized), under its recorded topic name with the QoS
its publishers offered (depth at least 10), at wall time ``start + (log_time - first) /
rate``. With ``clock`` it also publishes /clock (rosgraph_msgs/Clock) = the log time of
the messages as they go out (once per new log time), at least every 1/``clock_rate`` s of bag time, as
``ros2 bag play --clock`` does, and leaves out a /clock recorded in the bag. Nodes with
``use_sim_time: true`` then run on the bag's time.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from walkassist_ros.bag.errors import BagError
from walkassist_ros.bag.reader import Reader, message_class

__all__ = ['PlayResult', 'play']

ProgressFn = Callable[[int, int], None]
_POLICIES = {
    'reliability': {'reliable': 'RELIABLE', 'best_effort': 'BEST_EFFORT'},
    'durability': {'transient_local': 'TRANSIENT_LOCAL', 'volatile': 'VOLATILE'},
}


@dataclass
class PlayResult:
    """What :func:`play` published: messages per topic, the bag span [s] and the wall time [s]."""

    path: Path
    published: dict[str, int] = field(default_factory=dict)
    clock_messages: int = 0
    bag_duration: float = 0.0
    wall_time: float = 0.0
    rate: float = 1.0

    @property
    def messages(self) -> int:
        """Messages published (without the generated /clock)."""
        return sum(self.published.values())

    def format(self) -> str:
        """One line: what went out, at what pace."""
        clock = f' and {self.clock_messages} /clock' if self.clock_messages else ''
        return (f'played {self.messages} messages on {len(self.published)} topics{clock} from {self.path}: '
                f'{self.bag_duration:.2f} s of bag in {self.wall_time:.2f} s (rate {self.rate:g})')


def _qos(profiles: Iterable[Mapping[str, Any]]) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    first = next(iter(profiles), None) or {}
    rel = _POLICIES['reliability'].get(str(first.get('reliability', 'reliable')).lower(), 'RELIABLE')
    dur = _POLICIES['durability'].get(str(first.get('durability', 'volatile')).lower(), 'VOLATILE')
    depth = max(int(first.get('depth', 10) or 10), 10)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=getattr(ReliabilityPolicy, rel),
                      durability=getattr(DurabilityPolicy, dur))


def play(bag: str | os.PathLike[str], *, rate: float = 1.0, topics: Iterable[str] | None = None,
         clock: bool = False, clock_rate: float = 100.0, start_delay: float = 0.5,
         progress: ProgressFn | None = None, context: Any = None, should_stop: Callable[[], bool] | None = None
         ) -> PlayResult:
    """Publish the bag at ``rate`` x its recorded pace; return what went out.

    ``topics``: only these (bag names, e.g. /wheel_states). ``clock``: publish /clock
    (at least ``clock_rate`` Hz of bag time). ``start_delay`` [s, wall]: time for
    subscribers to match before the first message. ``context``: an initialised rclpy
    Context to publish in (default: a private one on $ROS_DOMAIN_ID).
    ``should_stop()`` ends the playback early when it returns True.
    """
    import rclpy
    from rclpy.node import Node

    if not rate > 0:
        msg = f'rate must be > 0, got {rate}'
        raise BagError(msg)
    own = context is None
    result = PlayResult(path=Path(bag), rate=rate)
    with Reader(bag) as reader:
        result.path = reader.path
        names = list(reader.topics) if topics is None else list(topics)
        unknown = [t for t in names if t not in reader.topics]
        if unknown:
            msg = f'{reader.path}: no topic {unknown[0]} in the bag (topics: {", ".join(sorted(reader.topics))})'
            raise BagError(msg)
        if clock:
            names = [t for t in names if t != '/clock']
        if own:
            context = rclpy.Context()
            rclpy.init(args=[], context=context, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
        node = None
        try:
            node = Node('walkassist_player', context=context, start_parameter_services=False,
                        use_global_arguments=False)
            pubs, clock_pub = _publishers(node, reader, names, clock)
            if start_delay > 0:
                time.sleep(start_delay)
            _play_messages(reader, names, pubs, clock_pub, rate, clock_rate, progress, should_stop, result)
        finally:
            if node is not None:
                node.destroy_node()
            if own:
                rclpy.try_shutdown(context=context)
    return result


def _publishers(node: Any, reader: Reader, names: list[str], clock: bool) -> tuple[dict[str, Any], Any]:
    """A publisher per topic with the recorded QoS, and /clock's if asked for (None otherwise)."""
    pubs = {}
    for name in names:
        info = reader.topics[name]
        pubs[name] = node.create_publisher(message_class(info.type), name, _qos(info.offered_qos_profiles))
    clock_pub = None
    if clock:
        from rclpy.qos import QoSProfile
        from rosgraph_msgs.msg import Clock
        clock_pub = node.create_publisher(Clock, '/clock', QoSProfile(depth=10))
    return pubs, clock_pub


def _play_messages(reader: Reader, names: list[str], pubs: dict[str, Any], clock_pub: Any, rate: float,
                   clock_rate: float, progress: ProgressFn | None, should_stop: Callable[[], bool] | None,
                   result: PlayResult) -> None:
    """Publish the messages at ``rate`` x their pace, /clock at least every 1 / clock_rate s of bag time."""
    from rosgraph_msgs.msg import Clock

    total = sum(reader.topics[n].message_count for n in names)
    wall0 = time.perf_counter()
    first: int | None = None
    last = 0
    last_clock = -1
    next_clock = 0
    period_ns = int(1e9 / clock_rate) if clock_rate > 0 else 0
    done = 0
    step = max(1, total // 100)
    for m in reader.messages(names):
        if first is None:
            first = next_clock = m.log_time_ns
        if clock_pub is not None and period_ns:
            # /clock at least every period of bag time, up to this message
            while next_clock < m.log_time_ns:
                _wait_until(wall0 + (next_clock - first) * 1e-9 / rate)
                clock_pub.publish(Clock(clock=_time_msg(next_clock)))
                result.clock_messages += 1
                last_clock = next_clock
                next_clock += period_ns
        _wait_until(wall0 + (m.log_time_ns - first) * 1e-9 / rate)
        if clock_pub is not None and m.log_time_ns > last_clock:
            clock_pub.publish(Clock(clock=_time_msg(m.log_time_ns)))
            result.clock_messages += 1
            last_clock = m.log_time_ns
            next_clock = m.log_time_ns + period_ns
        pubs[m.topic].publish(m.data)
        result.published[m.topic] = result.published.get(m.topic, 0) + 1
        last = m.log_time_ns
        done += 1
        if progress is not None and done % step == 0:
            progress(done, total)
        if should_stop is not None and should_stop():
            break
    result.wall_time = time.perf_counter() - wall0
    result.bag_duration = (last - first) * 1e-9 if first is not None else 0.0
    if progress is not None:
        progress(total, total)


def _wait_until(deadline: float) -> None:
    while (d := deadline - time.perf_counter()) > 0:
        time.sleep(min(d, 0.002) if d > 0.002 else 0)


def _time_msg(ns: int) -> Any:
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
