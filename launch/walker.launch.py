"""The whole walker: CAN drivers and sensors (or the mock), planner, mpc_controller, robot_state_publisher.

``ros2 launch walkassist_ros walker.launch.py [namespace:=walker1] [params_file:=my.yaml]
[hardware:=can|mock] [record:=true] [bag:=session1] [frame_prefix:=walker1/] [can_channel:=can0]
[real_time:=true]``

- hardware ``can`` (default): wheel_drives, force_sensor and slope_sensor on the walker's CAN bus
  (socketcan ``can_channel``), on the wall clock.
- hardware ``mock``: mock_hardware (the simulated walker of walkassist_ros.sim, at topic level)
  stands in for them and owns the time: it publishes /clock (at wall-clock pace with
  ``real_time:=true``, else as fast as the graph answers), every other node runs with
  ``use_sim_time``. mock.launch.py is this with ``hardware:=mock``.
- Always: planner (goals on ``goal_pose``), mpc_controller (odom, odom -> base_link on /tf),
  robot_state_publisher with urdf/walker.urdf (the wheel joints from ``wheel_states``), and with
  ``record:=true`` the recorder (a rosbag2 MCAP bag at ``bag``; '' names it by the date).

Every node reads ``params_file`` (default: the package's config/walkassist.yaml) and runs in
``namespace``; ``frame_prefix`` goes in front of every frame id (two walkers in one TF tree).
launch and launch_ros come with ROS 2 (not on PyPI): test/test_launch.py checks this file by
reading it (its executables, files, parameters and arguments exist), a Jazzy robot PC runs it.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction
from launch.conditions import IfCondition, LaunchConfigurationEquals
from launch.substitutions import EqualsSubstitution, FileContent, LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'walkassist_ros'


def generate_launch_description() -> LaunchDescription:
    """The launch description: arguments, then the nodes in the namespace."""
    share = FindPackageShare(PACKAGE)
    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    hardware = LaunchConfiguration('hardware')
    prefix = LaunchConfiguration('frame_prefix')
    sim_time = EqualsSubstitution(hardware, 'mock')
    base_frame = [prefix, 'base_link']

    arguments = [
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node and topic (/diagnostics, /tf stay global)'),
        DeclareLaunchArgument('params_file',
                              default_value=PathJoinSubstitution([share, 'config', 'walkassist.yaml']),
                              description='parameter file given to every node'),
        DeclareLaunchArgument('hardware', default_value='can', choices=['can', 'mock'],
                              description='can: the drives and sensors on the CAN bus; mock: the simulated walker'),
        DeclareLaunchArgument('record', default_value='false', choices=['true', 'false'],
                              description='record the session with the recorder node (rosbag2, MCAP)'),
        DeclareLaunchArgument('bag', default_value='',
                              description="bag directory of the recorder ('': walkassist_<date>-<time>)"),
        DeclareLaunchArgument('frame_prefix', default_value='',
                              description="put in front of every frame id, e.g. 'walker1/'"),
        DeclareLaunchArgument('can_channel', default_value='can0',
                              description='socketcan network interface of the walker (hardware can)'),
        DeclareLaunchArgument('real_time', default_value='true', choices=['true', 'false'],
                              description='hardware mock: walk at wall-clock pace (false: as fast as it goes)'),
    ]

    can_nodes = [
        Node(package=PACKAGE, executable='wheel_drives', name='wheel_drives', output='screen',
             parameters=[params_file, {'bus.channel': LaunchConfiguration('can_channel')}]),
        Node(package=PACKAGE, executable='force_sensor', name='force_sensor', output='screen',
             parameters=[params_file, {'bus.channel': LaunchConfiguration('can_channel'),
                                       'frame_id': base_frame}]),
        Node(package=PACKAGE, executable='slope_sensor', name='slope_sensor', output='screen',
             parameters=[params_file, {'bus.channel': LaunchConfiguration('can_channel'),
                                       'frame_id': base_frame}]),
    ]
    mock_nodes = [
        Node(package=PACKAGE, executable='mock_hardware', name='mock_hardware', output='screen',
             parameters=[params_file, {'interface': 'topics', 'use_sim_clock': True,
                                       'real_time': ParameterValue(LaunchConfiguration('real_time'),
                                                                   value_type=bool)}]),
    ]
    common = [
        Node(package=PACKAGE, executable='planner', name='planner', output='screen',
             parameters=[params_file, {'use_sim_time': sim_time, 'frame_prefix': prefix}]),
        Node(package=PACKAGE, executable='mpc_controller', name='mpc_controller', output='screen',
             parameters=[params_file, {'use_sim_time': sim_time, 'frame_prefix': prefix}]),
        Node(package='robot_state_publisher', executable='robot_state_publisher', name='robot_state_publisher',
             output='screen', remappings=[('joint_states', 'wheel_states')],
             parameters=[{'robot_description': ParameterValue(
                 FileContent(PathJoinSubstitution([share, 'urdf', 'walker.urdf'])), value_type=str),
                 'frame_prefix': prefix, 'use_sim_time': sim_time}]),
        Node(package=PACKAGE, executable='recorder', name='recorder', output='screen',
             condition=IfCondition(LaunchConfiguration('record')),
             parameters=[params_file, {'output': LaunchConfiguration('bag'), 'use_sim_time': sim_time}]),
    ]

    walker = GroupAction([
        PushRosNamespace(namespace),
        GroupAction(can_nodes, condition=LaunchConfigurationEquals('hardware', 'can')),
        GroupAction(mock_nodes, condition=LaunchConfigurationEquals('hardware', 'mock')),
        *common,
    ])
    return LaunchDescription([*arguments, walker])
