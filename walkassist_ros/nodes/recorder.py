"""The recorder node: chosen topics into a rosbag2-compatible MCAP bag (``ros2 run walkassist_ros recorder``).

Subscribes with raw subscriptions (the serialized CDR as it arrived, stored
unchanged unless it carries trailing padding) and history KEEP_ALL, so that at the
walker's rates nothing is dropped: a reliable publisher waits rather than lose a
message. Each message's log time is the node clock at reception in integer
nanoseconds (the simulated time of /clock with ``use_sim_time``), its publish time the
DDS source timestamp of the message info (the publisher's system clock when it
published), as ``ros2 bag record`` on Jazzy records them (recv and send timestamps).
SIGINT and SIGTERM close the bag cleanly (summary, 'rosbag2' record, metadata.yaml);
after SIGKILL, ``walkassist bag recover`` completes it (at most the last
``flush_interval`` s lost).

The parameters:

| name | default | meaning |
|---|---|---|
| topics | walker topics, /diagnostics, /clock, /parameter_events | topics to record (relative: node's namespace) |
| output | '' | bag directory; '' gives ``walkassist_YYYY_MM_DD-HH_MM_SS`` in the working directory |
| overwrite | false | replace an existing bag at ``output`` |
| compression | zstd | chunk compression: zstd, lz4 or none |
| flush_interval | 0.5 s | the longest a chunk stays in memory |
| discovery_period | 0.5 s | how often topics of unknown type are looked up in the graph |

A topic of the walker's contract is subscribed at once with its known type; any
other topic when a publisher of it appears (its type taken from the graph). A topic
enters the bag with its first message, with the QoS profiles its publishers offer.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from walkassist_ros.bag import BagError, Writer, message_class
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.diagnostics import OK, WARN, Diagnostics
from walkassist_ros.nodes.params import ParamSpec, declare_parameters
from walkassist_ros.nodes.spin import run_node

__all__ = ['DEFAULT_TOPICS', 'WALKER_TYPES', 'Recorder', 'RecordResult', 'default_output', 'main', 'record']

#: Message types of the walker's topics (topics.py is the contract; these are its types).
WALKER_TYPES: dict[str, str] = {
    topics.WHEEL_STATES: 'sensor_msgs/msg/JointState',
    topics.WHEEL_TORQUE_CMD: 'sensor_msgs/msg/JointState',
    topics.USER_FORCE: 'geometry_msgs/msg/WrenchStamped',
    topics.IMU: 'sensor_msgs/msg/Imu',
    topics.GOAL_POSE: 'geometry_msgs/msg/PoseStamped',
    topics.WAYPOINTS: 'nav_msgs/msg/Path',
    topics.ODOM: 'nav_msgs/msg/Odometry',
    topics.PLAN: 'nav_msgs/msg/Path',
    topics.GUIDANCE_STATUS: 'diagnostic_msgs/msg/DiagnosticStatus',
    topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    topics.CLOCK: 'rosgraph_msgs/msg/Clock',
}
#: Recorded by default: every walker topic, /diagnostics and /clock.
#: Every walker topic, and /parameter_events so that a replay finds the nodes' parameters.
DEFAULT_TOPICS: tuple[str, ...] = (*WALKER_TYPES, '/parameter_events')
_LATCHED = frozenset({topics.WAYPOINTS})
_COMPRESSIONS = ('zstd', 'lz4', 'none')
#: At most this many waiting messages are taken in one callback (then the executor serves the others).
_DRAIN_MAX = 2000


def default_output() -> str:
    """``walkassist_YYYY_MM_DD-HH_MM_SS`` (local time), as rosbag2 names its bags."""
    return time.strftime('walkassist_%Y_%m_%d-%H_%M_%S')


def _specs() -> list[ParamSpec]:
    return [
        ParamSpec('topics', list(DEFAULT_TOPICS), 'topics to record'),
        ParamSpec('output', '', "bag directory ('' : walkassist_<date>-<time> in the working directory)"),
        ParamSpec('overwrite', False, 'replace an existing bag at output', read_only=True),
        ParamSpec('compression', 'zstd', 'chunk compression', choices=_COMPRESSIONS, read_only=True),
        ParamSpec('flush_interval', 0.5, 'longest time a chunk stays in memory', 's', low=0.01, high=1.0,
                  read_only=True),
        ParamSpec('discovery_period', 0.5, 'how often topics of unknown type are looked up', 's', low=0.01,
                  high=60.0),
        ParamSpec('publish_time', 'source', "a message's publish_time in the bag: source = the DDS source "
                  "timestamp (as rosbag2 Jazzy records), receive = the log time (for rclpy's EventsExecutor, "
                  'which cannot hand a callback the message info)', choices=('source', 'receive'), read_only=True),
    ]


def _subscription_qos(node: Node, name: str, latched: bool) -> QoSProfile:
    """KEEP_ALL; reliable unless a publisher is best effort; transient local if all publishers are (or latched)."""
    infos = node.get_publishers_info_by_topic(name)
    reliability = ReliabilityPolicy.RELIABLE
    durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    if infos:
        if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
            reliability = ReliabilityPolicy.BEST_EFFORT
        if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
        else:
            durability = DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000, reliability=reliability, durability=durability)


class Recorder(Node):
    """Records topics into a bag; ``destroy_node`` closes it."""

    def __init__(self, *, node_name: str = 'recorder', **kwargs: Any) -> None:
        """Declare the parameters, open the bag, subscribe to the known topics."""
        super().__init__(node_name, **kwargs)
        values = declare_parameters(self, _specs())
        names = [str(t) for t in values['topics'] if str(t)]
        self._source_times = values['publish_time'] == 'source'
        if not names:
            msg = 'parameter topics: at least one topic is needed'
            raise ParameterError(msg)
        resolved_names = []
        for name in names:  # before the bag is created: a bad name leaves nothing behind
            try:
                resolved_names.append((name, self.resolve_topic_name(name)))
            except Exception as err:  # noqa: BLE001 - rclpy raises RCLError (not exported) for an invalid name
                msg = f'parameter topics: invalid topic name {name!r} ({err})'
                raise ParameterError(msg) from None
        output = str(values['output']) or default_output()
        compression = str(values['compression'])
        self.writer = Writer(output, overwrite=bool(values['overwrite']),
                             compression='' if compression == 'none' else compression,
                             flush_interval=float(values['flush_interval']))
        try:
            self.writer.open()
        except BagError as err:
            msg = f'parameter output: {err}'
            raise ParameterError(msg) from None
        self.path = self.writer.path
        #: Messages received per resolved topic name.
        self.received: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._pending: dict[str, str] = {}  # resolved name -> name as given, type unknown yet
        self._subs: dict[str, Any] = {}
        self._classes: dict[str, Any] = {}
        self._clock = self.get_clock()
        self._diagnostics = Diagnostics(self)
        for name, resolved in resolved_names:
            msgtype = WALKER_TYPES.get(name) or WALKER_TYPES.get(resolved)
            if msgtype is None:
                self._pending[resolved] = name
            else:
                self._subscribe(resolved, msgtype, latched=name in _LATCHED)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery = self.create_timer(float(values['discovery_period']), self._discover, clock=wall)
        self._status_timer = self.create_timer(1.0, self._report, clock=wall)
        self._closed = False
        self.get_logger().info(f'recording {len(names)} topics to {self.path}')

    def _subscribe(self, name: str, msgtype: str, latched: bool = False) -> None:
        try:
            cls = message_class(msgtype)
        except BagError as err:
            self._diagnostics.set('recording', WARN, f'{name}: {err}')
            return
        qos = _subscription_qos(self, name, latched)
        self._types[name] = msgtype
        self.received[name] = 0
        self._classes[name] = cls
        if self._source_times:
            def callback(data: bytes, info: Mapping[str, Any], topic: str = name) -> None:
                self._on_message(topic, data, info)
        else:
            def callback(data: bytes, topic: str = name) -> None:  # type: ignore[misc]
                self._on_message(topic, data, {})
        self._subs[name] = self.create_subscription(cls, name, callback, qos, raw=True)

    def _discover(self) -> None:
        if not self._pending:
            return
        graph = dict(self.get_topic_names_and_types())
        for name in list(self._pending):
            types = graph.get(name)
            if types:
                del self._pending[name]
                self._subscribe(name, types[0])

    def _on_message(self, topic: str, data: bytes, info: Mapping[str, Any]) -> None:
        stamp = self._clock.now().nanoseconds
        writer = self.writer
        if topic not in writer.topics:
            profiles = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
            try:
                writer.add_topic(topic, self._types[topic], profiles)
            except BagError as err:
                self._diagnostics.set('recording', WARN, str(err))
                return
        try:
            writer.write(topic, stamp, data, info.get('source_timestamp') or stamp)
            self.received[topic] += 1
            self._drain(topic)
        except BagError as err:
            self._diagnostics.set('recording', WARN, str(err))

    def _drain(self, topic: str) -> None:
        """Take the messages already waiting on ``topic`` (the executor hands over one per wait, which is slow)."""
        handle = self._subs[topic].handle
        cls = self._classes[topic]
        clock = self._clock.handle
        write = self.writer.write
        n = 0
        with handle, clock:
            while n < _DRAIN_MAX:
                taken = handle.take_message(cls, True)
                if taken is None:
                    break
                now = clock.get_now().nanoseconds
                write(topic, now, taken[0], (taken[1].get('source_timestamp') if self._source_times else None) or now)
                n += 1
        self.received[topic] += n

    def _report(self) -> None:
        waiting = f'; waiting for {", ".join(sorted(self._pending))}' if self._pending else ''
        self._diagnostics.set('recording', OK, f'{self.writer.message_count} messages to {self.path}{waiting}',
                              {'messages': self.writer.message_count, 'topics': len(self.writer.topics),
                               'bag': str(self.path)})

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if not self._closed:
            self._closed = True
            self.writer.close()
            self.get_logger().info(f'bag closed: {self.writer.message_count} messages in {self.path}')

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


@dataclass
class RecordResult:
    """What :func:`record` wrote."""

    path: Path
    messages: int
    topics: dict[str, int]


def record(output: str | Path | None = None, topic_names: Sequence[str] | None = None, *, overwrite: bool = False,
           use_sim_time: bool = False, duration: float | None = None, compression: str = 'zstd',
           ros_args: Sequence[str] | None = None) -> RecordResult:
    """Run a recorder until Ctrl-C, SIGTERM or ``duration`` s of wall time; return what it wrote."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.parameter import Parameter

    overrides = [Parameter('overwrite', value=overwrite), Parameter('compression', value=compression or 'none'),
                 Parameter('use_sim_time', value=use_sim_time)]
    if output:
        overrides.append(Parameter('output', value=str(output)))
    if topic_names:
        overrides.append(Parameter('topics', value=list(topic_names)))
    context = rclpy.context.Context()
    rclpy.init(args=list(ros_args or []), context=context)
    executor = SingleThreadedExecutor(context=context)
    node: Recorder | None = None
    try:
        node = Recorder(context=context, parameter_overrides=overrides)
        executor.add_node(node)
        deadline = None if duration is None else time.monotonic() + duration
        while context.ok() and (deadline is None or time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    if node is None:
        msg = 'the recorder did not start'
        raise BagError(msg)
    counts = {t.name: t.message_count for t in node.writer.topics.values()}
    return RecordResult(node.path, node.writer.message_count, counts)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run walkassist_ros recorder``."""
    return run_node(Recorder, args)


if __name__ == '__main__':
    raise SystemExit(main())
