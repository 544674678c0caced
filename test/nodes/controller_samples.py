"""The force, imu and wheel states of one instant as mpc_controller takes them, for the controller tests."""

from __future__ import annotations

from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.control.params import Config
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import to_time_msg

CFG = Config()


def sample(t: float, speed: float = 0.0, t0: float = 1.0) -> tuple[WrenchStamped, Imu, JointState]:
    """A pushed walker (10 N) on level ground moving straight at ``speed`` [m/s] since t0 [s], stamped t [s]."""
    stamp = to_time_msg(t)
    force = WrenchStamped()
    force.header.stamp = stamp
    force.wrench.force.x = 10.0
    imu = Imu()
    imu.header.stamp = stamp
    imu.linear_acceleration.z = CFG.robot.gravity
    imu.angular_velocity_covariance[0] = -1.0  # no gyro
    wheels = JointState()
    wheels.header.stamp = stamp
    wheels.name = list(topics.WHEEL_NAMES)
    w = speed / CFG.robot.wheel_radius
    wheels.velocity = [w, w]
    wheels.position = [w * (t - t0), w * (t - t0)]
    return force, imu, wheels
