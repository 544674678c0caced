"""The walker's graph on mock_hardware (the simulated walker) with simulated time: walker.launch.py hardware:=mock.

``ros2 launch walkassist_ros mock.launch.py [namespace:=walker1] [params_file:=my.yaml] [record:=true]
[bag:=session1] [frame_prefix:=walker1/] [real_time:=false]``

mock_hardware publishes /clock (at wall-clock pace by default, so that RViz shows the walk as it
happens) and the sensor topics the CAN nodes would; planner, mpc_controller, robot_state_publisher
and the recorder run with ``use_sim_time``. The simulated user pushes from the start; send a goal
(``ros2 topic pub --once goal_pose ...`` or RViz's "2D Goal Pose") and the walker guides them there.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'walkassist_ros'


def generate_launch_description() -> LaunchDescription:
    """walker.launch.py with hardware:=mock, the other arguments passed on."""
    share = FindPackageShare(PACKAGE)
    arguments = [
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node and topic (/diagnostics, /tf, /clock stay global)'),
        DeclareLaunchArgument('params_file',
                              default_value=PathJoinSubstitution([share, 'config', 'walkassist.yaml']),
                              description='parameter file given to every node'),
        DeclareLaunchArgument('record', default_value='false', choices=['true', 'false'],
                              description='record the session with the recorder node (rosbag2, MCAP)'),
        DeclareLaunchArgument('bag', default_value='',
                              description="bag directory of the recorder ('': walkassist_<date>-<time>)"),
        DeclareLaunchArgument('frame_prefix', default_value='',
                              description="put in front of every frame id, e.g. 'walker1/'"),
        DeclareLaunchArgument('real_time', default_value='true', choices=['true', 'false'],
                              description='walk at wall-clock pace (false: as fast as the graph answers)'),
    ]
    walker = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(PathJoinSubstitution([share, 'launch', 'walker.launch.py'])),
        launch_arguments={
            'hardware': 'mock',
            'namespace': LaunchConfiguration('namespace'),
            'params_file': LaunchConfiguration('params_file'),
            'record': LaunchConfiguration('record'),
            'bag': LaunchConfiguration('bag'),
            'frame_prefix': LaunchConfiguration('frame_prefix'),
            'real_time': LaunchConfiguration('real_time'),
        }.items())
    return LaunchDescription([*arguments, walker])
