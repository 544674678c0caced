"""The device streams of the simulated walker are named as the nodes' topics."""

from __future__ import annotations

from walkassist_ros.nodes import topics
from walkassist_ros.sim.devices import STREAMS, WHEELS


def test_streams_and_wheels_are_the_topic_and_joint_names() -> None:
    """user_force, imu, wheel_states and the wheel joints: one set of names for sim and nodes."""
    assert STREAMS == (topics.USER_FORCE, topics.IMU, topics.WHEEL_STATES)
    assert WHEELS == topics.WHEEL_NAMES
