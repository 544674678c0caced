"""Topic names, message types, frames and QoS of the walker's node graph (the one place they are defined).

Names are relative, so a namespace (``--ros-args -r __ns:=/walker1``) moves the
whole graph; /diagnostics and /clock are absolute as ROS expects.

| topic | type | units / content | publisher | subscribers |
|---|---|---|---|---|
| wheel_states | sensor_msgs/JointState | names wheel_right, wheel_left; position rad, velocity rad/s, effort N m (applied) | wheel_drives or mock_hardware | mpc_controller, recorder |
| wheel_torque_cmd | sensor_msgs/JointState | names as above; effort N m (commanded); position non-empty (the wheel angles, rad) = holding brake engaged, empty = released; header.stamp = stamp of the wheel_states it answers | mpc_controller | wheel_drives or mock_hardware |
| user_force | geometry_msgs/WrenchStamped | force.x N, the push along the heading (frame base_link) | force_sensor or mock_hardware | mpc_controller |
| imu | sensor_msgs/Imu | linear_acceleration m/s^2 (specific force, body axes), angular_velocity rad/s; orientation unknown (covariance[0] = -1) | slope_sensor or mock_hardware | mpc_controller |
| goal_pose | geometry_msgs/PoseStamped | goal x, y m and yaw, frame odom (reliable, volatile: ros2 topic pub, RViz) | user / tests | planner |
| waypoints | nav_msgs/Path | the static path's waypoints, frame odom (transient local) | planner | mpc_controller |
| odom | nav_msgs/Odometry | pose on the slope (z from the map), twist v, omega; odom -> base_link | mpc_controller | planner, recorder |
| plan | nav_msgs/Path | predicted trajectory to the current waypoint, frame odom | mpc_controller | (viewers) |
| guidance_status | diagnostic_msgs/DiagnosticStatus | key-values: action, K_r, K_l, p, a, n, planner, waypoint, goal_reached, mode, t_f, mass, mass_estimate | mpc_controller | recorder |
| load | geometry_msgs/InertiaStamped | inertia.m kg: the walker's effective mass the controller announces (applied from its next guidance step; control/load.py), each step | mpc_controller | wheel_drives or mock_hardware (the governor), recorder |
| ground_truth | nav_msgs/Odometry | the true pose on the slope and twist v, omega of the simulated walker, frame odom, child base_link, every 5th tick (parameter ground_truth) | mock_hardware | tests, benchmarks |
| /tf | tf2_msgs/TFMessage | odom -> base_link from the odometry (REP 105), with each odom message | mpc_controller (odom.publish_tf) | RViz, robot_state_publisher users |
| /diagnostics | diagnostic_msgs/DiagnosticArray | faults with level and reason, on change and at 1 Hz | every node | (monitors, diagnostic_aggregator) |
| /clock | rosgraph_msgs/Clock | simulated time | mock_hardware (sim time) | every node with use_sim_time |
"""

from __future__ import annotations

import re

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    'CONTROL_QOS', 'FRAME_BASE', 'FRAME_ODOM', 'GOAL_QOS', 'LATCHED_QOS', 'TF_QOS', 'WHEEL_NAMES',
    'CLOCK', 'DIAGNOSTICS', 'GOAL_POSE', 'TF', 'check_frame_prefix', 'prefixed', 'GROUND_TRUTH', 'GUIDANCE_STATUS', 'IMU',
    'LOAD', 'ODOM', 'PLAN', 'USER_FORCE',
    'WAYPOINTS', 'WHEEL_STATES', 'WHEEL_TORQUE_CMD',
]

WHEEL_STATES = 'wheel_states'
WHEEL_TORQUE_CMD = 'wheel_torque_cmd'
USER_FORCE = 'user_force'
IMU = 'imu'
GOAL_POSE = 'goal_pose'
WAYPOINTS = 'waypoints'
ODOM = 'odom'
PLAN = 'plan'
GUIDANCE_STATUS = 'guidance_status'
#: The announced load estimate (geometry_msgs/InertiaStamped, inertia.m in kg).
LOAD = 'load'
DIAGNOSTICS = '/diagnostics'
GROUND_TRUTH = 'ground_truth'
CLOCK = '/clock'
#: Transforms (absolute, as tf2_ros: two walkers in one graph tell their frames apart by ``frame_prefix``).
TF = '/tf'
#: The pose the walker stands at, as RViz's "2D Pose Estimate" sends it (geometry_msgs/PoseWithCovarianceStamped).
INITIAL_POSE = 'initialpose'

#: Joint names of the two wheels, in the order of every JointState.
WHEEL_NAMES = ('wheel_right', 'wheel_left')
FRAME_ODOM = 'odom'
FRAME_BASE = 'base_link'


def check_frame_prefix(prefix: str) -> str | None:
    """Why ``prefix`` is no frame prefix (None if it is one): '' or names like ``walker1/``, no leading '/'."""
    if prefix and not re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*/?', prefix):
        return (f'frame_prefix {prefix!r}: letters, digits, _ and / only, starting with a letter, no leading '
                f"'/' (e.g. 'walker1/')")
    return None


def prefixed(prefix: str, frame: str) -> str:
    """The frame id ``frame`` with ``prefix`` put in front, as robot_state_publisher's ``frame_prefix`` does."""
    return f'{prefix}{frame}'


#: Sensor and command streams: reliable (a lost torque command is not recovered by the next
#: one in a lock-step simulation), keep the last 10, volatile.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: Goals: reliable and volatile, so that both volatile publishers (``ros2 topic pub``, RViz's "2D Goal Pose")
#: and transient-local ones match (a transient-local subscription would match only the latter).
GOAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: /tf as tf2_ros's TransformBroadcaster offers it: reliable, keep the last 100, volatile.
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
#: Waypoints: a late joiner gets the current route.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
