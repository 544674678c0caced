"""Tests of spin_nodes (nodes/spin.py): the start-up objects frozen out of the collector while the nodes spin."""

from __future__ import annotations

import gc
import os

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

from walkassist_ros.nodes.spin import spin_nodes  # noqa: E402


def test_spin_nodes_freezes_the_start_up_objects_while_spinning() -> None:
    """A timer callback sees frozen objects (no full collection walks them); after spin_nodes none are."""
    if gc.get_freeze_count():
        pytest.skip('something else froze objects in this process')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    node = Node('spin_probe', context=ctx)
    seen: list[int] = []

    def tick() -> None:
        seen.append(gc.get_freeze_count())
        ctx.shutdown()

    node.create_timer(0.01, tick)
    assert spin_nodes([node], SingleThreadedExecutor(context=ctx), ctx) == 0
    assert seen and seen[0] > 1000
    assert gc.get_freeze_count() == 0
