"""Tests of walkassist_ros.nodes.recorder: raw subscriptions into a bag, node clock stamps, clean signals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from bag_samples import make_message

from walkassist_ros.bag import Reader, cdr_length, info


def _spin_until(executor: object, predicate: object, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():  # type: ignore[operator]
        executor.spin_once(timeout_sec=0.02)  # type: ignore[attr-defined]


def test_records_every_message_unchanged_on_sim_time(tmp_path: Path) -> None:
    """Every message is in the bag, exact and equal: log time the node's (simulated) clock, publish time DDS's."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosbags.highlevel import AnyReader
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from walkassist_ros.nodes.recorder import Recorder
    from walkassist_ros.nodes.topics import CONTROL_QOS

    context = rclpy.context.Context()
    rclpy.init(context=context)
    try:
        recorder = Recorder(context=context, parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'rec')), Parameter('use_sim_time', value=True),
            Parameter('topics', value=['wheel_states', '/clock'])])
        source = rclpy.create_node('source', context=context)
        clock_pub = source.create_publisher(Clock, '/clock', 10)
        pub = source.create_publisher(JointState, 'wheel_states', CONTROL_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder)
        executor.add_node(source)
        _spin_until(executor, lambda: pub.get_subscription_count() > 0 and clock_pub.get_subscription_count() > 0)
        clock_pub.publish(Clock(clock=make_message('rosgraph_msgs/msg/Clock', 100).clock))
        _spin_until(executor, lambda: recorder.received.get('/clock', 0) == 1)
        sent = []
        before = time.time_ns()
        for i in range(500):
            msg = make_message('sensor_msgs/msg/JointState', i)
            sent.append(msg)
            pub.publish(msg)
            if i % 50 == 0:
                executor.spin_once(timeout_sec=0.0)
        after = time.time_ns()
        _spin_until(executor, lambda: recorder.received.get('/wheel_states', 0) >= 500)
        assert recorder.received['/wheel_states'] == 500
        executor.remove_node(recorder)
        recorder.destroy_node()
        source.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    with Reader(tmp_path / 'rec') as reader:
        stored = list(reader.messages(topics=['/wheel_states']))
        assert [reader.deserialize(m) for m in stored] == sent
    assert all(m.log_time_ns // 1_000_000_000 == 100 for m in stored)  # sim time of /clock
    # publish time: the DDS source timestamp (the publisher's system clock), as rosbag2 records it
    assert all(before <= m.publish_time_ns <= after for m in stored)
    assert [m.publish_time_ns for m in stored] == sorted(m.publish_time_ns for m in stored)
    assert all(len(m.data) == cdr_length(m.data, 'sensor_msgs/msg/JointState') for m in stored)
    with AnyReader([tmp_path / 'rec']) as reader:
        assert sum(1 for _ in reader.messages()) == 501


_RUN = """
import sys
from walkassist_ros.nodes.recorder import main
sys.exit(main(sys.argv[1:]))
"""


def _recorded(msg: object) -> int | None:
    """The recorder's message count in a /diagnostics array (None if it has no recording status)."""
    for status in msg.status:  # type: ignore[attr-defined]
        if status.name == 'recorder: recording':
            values = {kv.key: kv.value for kv in status.values}
            return int(values['messages']) if 'messages' in values else None
    return None


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_closes_the_bag(tmp_path: Path, sig: signal.Signals) -> None:
    """SIGINT and SIGTERM leave a complete bag (summary and metadata.yaml)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    bag = tmp_path / 'sig'
    proc = subprocess.Popen([sys.executable, '-c', _RUN, '--ros-args', '-p', f'output:={bag}',
                             '-p', 'topics:=[/clock]'], env=dict(os.environ), stderr=subprocess.PIPE, text=True)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    counts: list[int] = []
    try:
        node = rclpy.create_node('clock_source', context=context)
        # reliable with a history deeper than the burst: a reader that matches this writer late
        # (after the writer saw it) still gets every sample repaired, no discovery sleep needed
        pub = node.create_publisher(Clock, '/clock', QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: counts.append(c) if (c := _recorded(m)) is not None else None, 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        _spin_until(executor, lambda: pub.get_subscription_count() > 0 or proc.poll() is not None)
        assert pub.get_subscription_count() > 0, 'the recorder never subscribed to /clock'
        for i in range(50):
            pub.publish(make_message('rosgraph_msgs/msg/Clock', i))
        # the recorder's own report (1 Hz on /diagnostics) says when all 50 are written
        _spin_until(executor, lambda: bool(counts) and counts[-1] >= 50 or proc.poll() is not None, timeout=30.0)
        assert counts and counts[-1] == 50, f'the recorder reported {counts[-1:] or "nothing"}'
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert (bag / 'metadata.yaml').is_file()
    assert info(bag).message_count == 50
