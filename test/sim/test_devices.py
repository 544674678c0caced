"""The device streams of the simulated walker: named as the nodes' topics, served in process by slots."""

from __future__ import annotations

import threading

from walkassist_ros.nodes import topics
from walkassist_ros.sim.devices import STREAMS, WHEELS, ForceSample, Slot, SlotDrive


def test_streams_and_wheels_are_the_topic_and_joint_names() -> None:
    """user_force, imu, wheel_states and the wheel joints: one set of names for sim and nodes."""
    assert STREAMS == (topics.USER_FORCE, topics.IMU, topics.WHEEL_STATES)
    assert WHEELS == topics.WHEEL_NAMES


def test_a_slot_gives_the_newest_sample_once() -> None:
    """A reader gets the newest sample put since its last read, then None until the next one."""
    slot = Slot(threading.Lock())
    assert slot.read() is None
    slot.put(ForceSample(1.0, 2.0))
    slot.put(ForceSample(1.005, 3.0))
    assert slot.read() == ForceSample(1.005, 3.0)
    assert slot.read() is None
    applied: list[tuple[float, float, bool]] = []
    drive = SlotDrive(slot, lambda tau_r, tau_l, hold: applied.append((tau_r, tau_l, hold)))
    drive.command(1.5, -0.5, False)
    assert applied == [(1.5, -0.5, False)] and drive.read() is None
