"""walkassist play: a bag's topics published at the recorded pace times a rate factor, with /clock."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest


def _short_bag(path: Path, n: int = 40, period_ns: int = 10_000_000) -> Path:
    """``n`` wheel_states and ``n`` user_force messages, period_ns apart (0.39 s of bag at the default)."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from walkassist_ros.bag import Writer
    from walkassist_ros.nodes import topics

    t0 = 5_000_000_000
    with Writer(path) as w:
        w.add_topic('/wheel_states', 'sensor_msgs/msg/JointState', [topics.CONTROL_QOS])
        w.add_topic('/user_force', 'geometry_msgs/msg/WrenchStamped', [topics.CONTROL_QOS])
        for k in range(n):
            t = t0 + k * period_ns
            js = JointState(name=list(topics.WHEEL_NAMES), velocity=[float(k), float(k)])
            js.header.stamp.sec, js.header.stamp.nanosec = divmod(t, 1_000_000_000)
            w.write_message('/wheel_states', js, t)
            f = WrenchStamped()
            f.wrench.force.x = float(k)
            w.write_message('/user_force', f, t)
    return path


@pytest.mark.parametrize('rate', [1.0, 4.0])
def test_play_publishes_every_message_at_the_rate(tmp_path: Path, rate: float) -> None:
    """A subscriber in its own Context receives every message, /clock with the bag time, at about the rate."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from walkassist_ros.nodes import topics
    from walkassist_ros.session.play import play

    bag = _short_bag(tmp_path / 'short')
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = rclpy.create_node('play_listener', context=ctx)
    got: list[float] = []
    clocks: list[int] = []
    node.create_subscription(JointState, '/wheel_states', lambda m: got.append(m.velocity[0]), topics.CONTROL_QOS)
    node.create_subscription(Clock, '/clock', lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec), 100)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.01) for _ in iter(stop.is_set, True)])
    spinner.start()
    try:
        result = play(bag, rate=rate, clock=True, start_delay=1.0)
        deadline = time.monotonic() + 5.0
        while len(got) < 40 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        spinner.join()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert got == [float(k) for k in range(40)]
    assert result.published == {'/wheel_states': 40, '/user_force': 40}
    assert result.bag_duration == pytest.approx(0.39)
    assert 0.39 / rate * 0.8 <= result.wall_time <= 0.39 / rate + 2.0  # generous: a shared machine
    assert clocks and min(clocks) >= 5_000_000_000 and max(clocks) == 5_390_000_000
    assert clocks == sorted(clocks)


def test_play_unknown_topic_is_named(tmp_path: Path) -> None:
    """Asking for a topic the bag does not have names it."""
    from walkassist_ros.bag import BagError
    from walkassist_ros.session.play import play

    with pytest.raises(BagError, match='no topic /odom'):
        play(_short_bag(tmp_path / 'short'), topics=['/odom'])


def test_cli_play_refuses_a_bad_rate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``walkassist play --rate 0`` is one clear line and exit code 2."""
    from walkassist_ros.cli import main

    assert main(['play', str(_short_bag(tmp_path / 'short')), '--rate', '0']) == 2
    assert capsys.readouterr().err.count('\n') == 1
