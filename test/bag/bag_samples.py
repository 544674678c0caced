"""Sample messages of every walker type, for the bag tests."""

from __future__ import annotations

from typing import Any

#: (topic, type) of every message type the walker records.
WALKER_TYPES = [
    ('/wheel_states', 'sensor_msgs/msg/JointState'),
    ('/wheel_torque_cmd', 'sensor_msgs/msg/JointState'),
    ('/imu', 'sensor_msgs/msg/Imu'),
    ('/user_force', 'geometry_msgs/msg/WrenchStamped'),
    ('/goal_pose', 'geometry_msgs/msg/PoseStamped'),
    ('/odom', 'nav_msgs/msg/Odometry'),
    ('/waypoints', 'nav_msgs/msg/Path'),
    ('/guidance_status', 'diagnostic_msgs/msg/DiagnosticStatus'),
    ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
    ('/clock', 'rosgraph_msgs/msg/Clock'),
]


def make_message(msgtype: str, i: int) -> Any:
    """A filled-in rclpy message of ``msgtype`` (varied by ``i``, empty arrays when i is even)."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState

    stamp = Time(sec=i, nanosec=(i * 7919) % 1_000_000_000)
    if msgtype == 'sensor_msgs/msg/JointState':
        msg = JointState()
        msg.header.stamp = stamp
        if i % 2:
            msg.name = ['wheel_right', 'wheel_left']
            msg.position = [0.1 * i, -0.1 * i]
            msg.velocity = [1.0, 2.0]
            msg.effort = [0.5, -0.5]
        return msg
    if msgtype == 'sensor_msgs/msg/Imu':
        msg = Imu()
        msg.header.stamp = stamp
        msg.header.frame_id = 'base_link'
        msg.linear_acceleration.x = 0.01 * i
        msg.orientation_covariance[0] = -1.0
        return msg
    if msgtype == 'geometry_msgs/msg/WrenchStamped':
        msg = WrenchStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = 'base_link' if i % 2 else ''
        msg.wrench.force.x = 10.0 + i
        return msg
    if msgtype == 'geometry_msgs/msg/PoseStamped':
        msg = PoseStamped()
        msg.header.frame_id = 'odom'
        msg.pose.position.x = float(i)
        msg.pose.orientation.w = 1.0
        return msg
    if msgtype == 'nav_msgs/msg/Odometry':
        msg = Odometry()
        msg.header.stamp = stamp
        msg.header.frame_id = 'odom'
        msg.child_frame_id = 'base_link'
        msg.twist.twist.linear.x = 0.3
        return msg
    if msgtype == 'nav_msgs/msg/Path':
        msg = PathMsg()
        msg.header.frame_id = 'odom'
        for k in range(i % 4):
            pose = PoseStamped()
            pose.header.frame_id = 'odom' * (k % 2)
            pose.pose.position.y = float(k)
            msg.poses.append(pose)
        return msg
    if msgtype == 'diagnostic_msgs/msg/DiagnosticStatus':
        return DiagnosticStatus(level=DiagnosticStatus.OK, name='mpc_controller: guidance', message='ok' * (i % 3),
                                values=[KeyValue(key='K_r', value=f'{i:.3f}')] * (i % 3))
    if msgtype == 'diagnostic_msgs/msg/DiagnosticArray':
        msg = DiagnosticArray()
        msg.header.stamp = stamp
        msg.status = [make_message('diagnostic_msgs/msg/DiagnosticStatus', i + k) for k in range(i % 3)]
        return msg
    if msgtype == 'rosgraph_msgs/msg/Clock':
        return Clock(clock=stamp)
    msg = f'no sample for {msgtype}'
    raise ValueError(msg)
