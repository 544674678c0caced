<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>walkassist_ros</name>
  <version>0.1.0</version>
  <description>Active and passive guidance of a walk-assist robot on a slope (Ko, Young, Huang, Agrawal): differential-flatness brake gains, trajectory planning and MPC, with ROS 2 nodes, a simulated walker, CAN drivers and MCAP session bags.</description>
  <maintainer email="walkassist@example.org">walkassist_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- numba is optional (the compiled guidance kernel, control/kernels.py): not a dependency here, as
       the numpy code runs without it; the README says how to install it -->
  <exec_depend>python3-yaml</exec_depend>
  <!-- python-can 4.3 or newer: the README, "On the robot PC", says which Ubuntu 24.04's python3-can is -->
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip-only packages with rosdep keys: cantools, and mcap with its zstandard and lz4 -->
  <exec_depend>python3-cantools-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- python-can-remote (bus.interface remote only) has no rosdep key: pip install python-can-remote -->
  <!-- canopen 2.4 or newer (drives.protocol cia402: the CiA 402 drive backend), pip-only like cantools -->
  <exec_depend>python3-canopen-pip</exec_depend>
  <!-- distributed 2024.1 or newer (Dask: the fleet replay of walkassist replay on many machines), pip-only -->
  <exec_depend>python3-distributed-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
