"""The mock's topic side: user_force, imu and wheel_states from one message each, filled in place.

At 200 Hz the mock publishes four messages a tick; building each anew (a Header, a Time, the
vectors of an Imu) cost more than filling the fields that change. :class:`MockTopics` keeps one
message per publisher and fills it (the Imu with
:func:`~walkassist_ros.nodes.slope_sensor.fill_imu`) as
:func:`~walkassist_ros.nodes.force_sensor.wrench_message`,
:func:`~walkassist_ros.nodes.slope_sensor.imu_message` and
:func:`~walkassist_ros.nodes.wheel_messages.joint_state_message` build theirs (the same fields,
the same values: test/nodes/test_mock_topics.py), then publishes it; rclpy serialises the
message in ``publish``, so that it may be refilled at once.
"""

from __future__ import annotations

from array import array
from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import time_parts
from walkassist_ros.nodes.slope_sensor import fill_imu
from walkassist_ros.sim.devices import ForceSample, ImuSample, Sample

__all__ = ['MockTopics']


class MockTopics:
    """The publishers of the mock's samples, each with its message reused."""

    def __init__(self, node: Node, accel_variance: float, gyro_variance: float) -> None:
        """Create the publishers on ``node``; variances [(m/s^2)^2, (rad/s)^2] of the Imu's diagonals."""
        self.force_pub = node.create_publisher(WrenchStamped, topics.USER_FORCE, topics.CONTROL_QOS)
        self.imu_pub = node.create_publisher(Imu, topics.IMU, topics.CONTROL_QOS)
        self.wheel_pub = node.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS)
        self._force = WrenchStamped()
        self._force.header.frame_id = topics.FRAME_BASE
        imu = self._imu = Imu()
        imu.header.frame_id = topics.FRAME_BASE
        imu.orientation_covariance[0] = -1.0
        for i in (0, 4, 8):
            imu.linear_acceleration_covariance[i] = float(accel_variance)
        self._gyro_variance = float(gyro_variance)
        wheels = self._wheels = JointState()
        wheels.name = list(topics.WHEEL_NAMES)
        wheels.position, wheels.velocity, wheels.effort = array('d', (0.0, 0.0)), array('d', (0.0, 0.0)), \
            array('d', (0.0, 0.0))

    def publish(self, samples: Sequence[tuple[str, Sample]], parts: tuple[int, int]) -> tuple[int, int] | None:
        """Publish the samples (stamped with their own stamp [s], else ``parts``); the last wheel_states stamp."""
        awaited = None
        for _, sample in samples:
            stamp = parts if sample.stamp is None else time_parts(sample.stamp)
            if isinstance(sample, ForceSample):
                msg: Any = self._force
                msg.wrench.force.x = float(sample.force)
                pub = self.force_pub
            elif isinstance(sample, ImuSample):
                msg = fill_imu(self._imu, sample.accel, sample.gyro, self._gyro_variance)
                pub = self.imu_pub
            else:
                msg = self._wheels
                for field, values in ((msg.position, sample.position), (msg.velocity, sample.velocity),
                                      (msg.effort, sample.effort)):
                    field[0], field[1] = values
                pub = self.wheel_pub
                awaited = stamp
            s = msg.header.stamp
            s.sec, s.nanosec = stamp
            pub.publish(msg)
        return awaited
