"""Benchmark of the bag writer with the walker's message types (what the recorder does per message)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from walkassist_ros.bag.reader import Reader
from walkassist_ros.bag.storage_mcap import McapWriter
from walkassist_ros.bag.writer import Writer
from walkassist_ros.nodes.recorder import Recorder

__all__ = ['bench_mcap_writers', 'bench_reader', 'bench_recorder', 'bench_writer', 'walker_samples']


def walker_samples() -> list[tuple[str, str, bytes]]:
    """(topic, type, serialized CDR) of one typical message of each type the walker records."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState

    js = JointState(name=['wheel_right', 'wheel_left'], position=[1.0, 2.0], velocity=[0.5, 0.5], effort=[1.0, 1.0])
    cmd = JointState(name=['wheel_right', 'wheel_left'], effort=[-1.0, -1.0])
    imu = Imu()
    imu.header.frame_id = 'base_link'
    force = WrenchStamped()
    force.header.frame_id = 'base_link'
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = 'odom', 'base_link'
    plan = PathMsg()
    plan.header.frame_id = 'odom'
    plan.poses = [PoseStamped() for _ in range(20)]
    status = DiagnosticStatus(name='mpc_controller: guidance', message='ok',
                              values=[KeyValue(key=k, value='0.123') for k in ('action', 'K_r', 'K_l', 'p', 'a')])
    diag = DiagnosticArray(status=[status])
    items: list[tuple[str, str, Any]] = [
        ('/wheel_states', 'sensor_msgs/msg/JointState', js), ('/wheel_torque_cmd', 'sensor_msgs/msg/JointState', cmd),
        ('/imu', 'sensor_msgs/msg/Imu', imu), ('/user_force', 'geometry_msgs/msg/WrenchStamped', force),
        ('/odom', 'nav_msgs/msg/Odometry', odom), ('/plan', 'nav_msgs/msg/Path', plan),
        ('/guidance_status', 'diagnostic_msgs/msg/DiagnosticStatus', status),
        ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', diag), ('/clock', 'rosgraph_msgs/msg/Clock', Clock()),
    ]
    return [(topic, msgtype, bytes(serialize_message(msg))) for topic, msgtype, msg in items]


def bench_writer(messages: int = 200_000, compression: str = 'zstd', directory: str | None = None) -> dict[str, Any]:
    """Write ``messages`` messages (round robin over the walker's types) to a temporary bag; messages/s and more.

    Every message goes through :meth:`Writer.write` as the recorder calls it (CDR
    length check and trim, chunking, compression, periodic flush), and the bag is
    closed (summary, metadata.yaml) inside the timed part.
    """
    samples = walker_samples()
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        path = Path(tmp) / 'bench'
        t0 = time.perf_counter()
        with Writer(path, compression=compression) as writer:
            for topic, msgtype, _ in samples:
                writer.add_topic(topic, msgtype)
            n = len(samples)
            t = 1_000_000_000
            for i in range(messages):
                topic, _, data = samples[i % n]
                writer.write(topic, t, data)
                t += 50_000
        wall = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in path.iterdir())
    return {'messages': messages, 'seconds': wall, 'messages_per_s': messages / wall, 'compression': compression,
            'bag_bytes': size, 'bytes_per_message': size / messages, 'topics': len(samples)}


_PUBLISHER = r"""
import sys, time
import rclpy
from rclpy.serialization import deserialize_message
from walkassist_ros.bench.bag import walker_samples
from walkassist_ros.bag.reader import message_class
from walkassist_ros.nodes.topics import CONTROL_QOS
count, rate = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node('bench_publisher')
pubs = [(node.create_publisher(message_class(t), topic, CONTROL_QOS), deserialize_message(d, message_class(t)))
        for topic, t, d in walker_samples() if topic not in ('/clock', '/diagnostics')]
deadline = time.monotonic() + 20
while sum(p.get_subscription_count() for p, _ in pubs) < len(pubs) and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(0.5)
t0 = time.perf_counter()
i = 0
while i < count:
    due = min(int((time.perf_counter() - t0) * rate) + 1, count)
    while i < due:
        pub, msg = pubs[i % len(pubs)]
        pub.publish(msg)
        i += 1
    time.sleep(0.0005)
print(count / (time.perf_counter() - t0), flush=True)
time.sleep(2.0)
"""


def bench_recorder(rate: float = 20_000.0, seconds: float = 3.0, timeout: float = 60.0) -> dict[str, Any]:
    """The recorder node against a publisher process sending the walker's types at ``rate`` msg/s (walker QoS).

    Returns the offered and achieved rates, the messages published, recorded and lost,
    and the rate at which the recorder took them. On a small machine the publisher
    process (rclpy) is the limit, not the recorder: compare published_rate.
    Needs ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_DOMAIN_ID set as for any node.
    """
    import os
    import subprocess
    import sys

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    count = int(rate * seconds)
    with tempfile.TemporaryDirectory() as tmp:
        context = rclpy.context.Context()
        rclpy.init(context=context)
        node = Recorder(context=context, parameter_overrides=[Parameter('output', value=str(Path(tmp) / 'bench'))])
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        names = [node.resolve_topic_name(t) for t, _, _ in walker_samples() if t not in ('/clock', '/diagnostics')]
        proc = subprocess.Popen([sys.executable, '-c', _PUBLISHER, str(count), str(rate)], stdout=subprocess.PIPE,
                                text=True, env=dict(os.environ))
        first = last = 0.0
        deadline = time.monotonic() + timeout
        published_rate = 0.0
        try:
            while time.monotonic() < deadline and proc.poll() is None:
                executor.spin_once(timeout_sec=0.05)
                got = sum(node.received.get(n, 0) for n in names)
                if got and not first:
                    first = time.perf_counter()
                if got:
                    last = time.perf_counter()
                if got >= count:
                    break
            out = (proc.communicate(timeout=timeout)[0] or '').strip()
            published_rate = published_rate or float(out or 0)
        finally:
            if proc.poll() is None:
                proc.kill()
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
        got = sum(node.received.get(n, 0) for n in names)
    return {'offered_rate': rate, 'published_rate': published_rate, 'published': count, 'recorded': got,
            'lost': count - got, 'recorded_rate': got / (last - first) if last > first else 0.0}


def bench_reader(bag: str | Path, repeat: int = 5) -> dict[str, Any]:
    """Read every message of ``bag`` in log-time order with our Reader, the mcap library and rosbags, side by side.

    Each reader opens the bag and yields every message's bytes; medians of ``repeat`` runs [s]
    and the ratios to ours (above 1: ours is faster).
    """
    import statistics

    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    path = Path(bag)
    files = sorted(path.glob('*.mcap')) if path.is_dir() else [path]

    def ours() -> int:
        with Reader(path) as reader:
            return sum(len(m.data) for m in reader.messages())

    def mcap() -> int:
        total = 0
        for file in files:
            with file.open('rb') as fh:
                total += sum(len(m.data) for _, _, m in make_reader(fh).iter_messages(log_time_order=True))
        return total

    def rosbags() -> int:
        with AnyReader([path]) as reader:
            return sum(len(raw) for _, _, raw in reader.messages())

    times: dict[str, list[float]] = {'ours': [], 'mcap': [], 'rosbags': []}
    sizes: dict[str, int] = {}
    for _ in range(repeat):
        for name, fn in (('ours', ours), ('mcap', mcap), ('rosbags', rosbags)):
            t = time.perf_counter()
            sizes[name] = fn()
            times[name].append(time.perf_counter() - t)
    if len(set(sizes.values())) != 1:
        msg = f'the readers disagree on the bytes read: {sizes}'
        raise AssertionError(msg)
    with Reader(path) as reader:
        count = reader.message_count
    med = {name: statistics.median(v) for name, v in times.items()}
    return {
        'messages': count, 'bytes': sizes['ours'], 'repeat': repeat,
        'ours_s_median': med['ours'], 'mcap_s_median': med['mcap'], 'rosbags_s_median': med['rosbags'],
        'mcap_over_ours': med['mcap'] / med['ours'], 'rosbags_over_ours': med['rosbags'] / med['ours'],
    }


def bench_mcap_writers(messages: int = 200_000, repeat: int = 3, flush_interval: float = 0.5) -> dict[str, Any]:
    """Write the same walker records with our MCAP writer and with the mcap library's, side by side.

    Both get the same schemas, channels and ``messages`` messages (round robin over the
    walker's types, 50 us apart in log time), zstd chunks of 1 MiB, and a chunk closed
    every ``flush_interval`` [s] of wall time as the recorder needs for crash safety
    (ours by itself, mcap's by a call of its ``flush()``); the file is finished inside the
    timed part. Medians of ``repeat`` runs [s], messages/s and the ratio (above 1: ours is
    faster). Both files are read back with mcap's reader and must hold the same messages.
    """
    import statistics

    from mcap.reader import make_reader
    from mcap.writer import CompressionType
    from mcap.writer import Writer as LibraryWriter

    samples = walker_samples()
    n = len(samples)

    def ours(fh: Any) -> None:
        writer = McapWriter(fh, library='bench', compression='zstd', flush_interval=flush_interval)
        for topic, msgtype, _ in samples:
            writer.add_channel(topic, 'cdr', writer.add_schema(msgtype, 'ros2msg', b''), {})
        t = 1_000_000_000
        for i in range(messages):
            writer.add_message(i % n + 1, t, samples[i % n][2], t)
            t += 50_000
        writer.finish()

    def library(fh: Any) -> None:
        writer = LibraryWriter(fh, compression=CompressionType.ZSTD)
        writer.start('ros2', 'bench')
        for topic, msgtype, _ in samples:
            writer.register_channel(topic, 'cdr', writer.register_schema(msgtype, 'ros2msg', b''), {})
        t = 1_000_000_000
        opened = time.monotonic()
        for i in range(messages):
            writer.add_message(i % n + 1, t, samples[i % n][2], t)
            t += 50_000
            if time.monotonic() - opened >= flush_interval:
                writer.flush()
                opened = time.monotonic()
        writer.finish()

    times: dict[str, list[float]] = {'ours': [], 'mcap': []}
    content: dict[str, list[tuple[int, int, bytes]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat):
            for name, fn in (('ours', ours), ('mcap', library)):
                path = Path(tmp) / f'{name}.mcap'
                with path.open('wb') as fh:
                    t0 = time.perf_counter()
                    fn(fh)
                    times[name].append(time.perf_counter() - t0)
                if k == 0:
                    with path.open('rb') as fh:
                        content[name] = [(m.channel_id, m.log_time, m.data)
                                         for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]
    if content['ours'] != content['mcap']:
        msg = 'the two writers wrote different messages'
        raise AssertionError(msg)
    med = {name: statistics.median(v) for name, v in times.items()}
    return {
        'messages': messages, 'repeat': repeat, 'flush_interval': flush_interval,
        'ours_messages_per_s': messages / med['ours'], 'mcap_messages_per_s': messages / med['mcap'],
        'mcap_over_ours': med['mcap'] / med['ours'],
    }
