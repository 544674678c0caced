<?xml version="1.0"?>
<!--
  The walk-assist robot (Ko, Young, Huang, Agrawal, Fig. 1): a semi-enclosed support frame that the
  user walks inside, two driven wheels with motors, brakes and encoders, two passive casters in front,
  a force sensor where the handles meet the frame, and a slope sensor (accelerometer) in base_link.

  Frames (REP 103 / 105): base_link on the ground midway between the driven wheels' contact points,
  x forward, y left, z up; mpc_controller publishes odom -> base_link on /tf, robot_state_publisher
  this file's joints (the wheels from wheel_states, remapped onto joint_states by the launch files).

  Held to config/walkassist.yaml by test/test_urdf.py: the wheel radius (robot.wheel_radius = 0.0605 m)
  and the half track (robot.half_track = 0.295 m, the wheel joints at y = -+b). The other measures
  (casters, frame, handles) are the drawing's, for RViz; the dynamics are the library's (robot.*).
  The wheel joints are named as in wheel_states (wheel_right, wheel_left); positive angles roll forward.
-->
<robot name="walkassist_walker">

  <material name="frame_grey"><color rgba="0.70 0.72 0.75 1.0"/></material>
  <material name="tyre_black"><color rgba="0.10 0.10 0.10 1.0"/></material>
  <material name="handle_blue"><color rgba="0.15 0.35 0.75 1.0"/></material>
  <material name="sensor_orange"><color rgba="0.95 0.55 0.10 1.0"/></material>

  <link name="base_link"/>

  <!-- the support frame: a U open at the back (the user walks inside it), on two side rails -->
  <link name="frame_link">
    <visual>
      <origin xyz="0.45 0.0 0.0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.56 0.04"/></geometry>
      <material name="frame_grey"/>
    </visual>
    <visual>
      <origin xyz="0.20 0.26 0.0" rpy="0 0 0"/>
      <geometry><box size="0.54 0.04 0.04"/></geometry>
      <material name="frame_grey"/>
    </visual>
    <visual>
      <origin xyz="0.20 -0.26 0.0" rpy="0 0 0"/>
      <geometry><box size="0.54 0.04 0.04"/></geometry>
      <material name="frame_grey"/>
    </visual>
    <visual>
      <origin xyz="0.0 0.26 0.39" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.78"/></geometry>
      <material name="frame_grey"/>
    </visual>
    <visual>
      <origin xyz="0.0 -0.26 0.39" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.78"/></geometry>
      <material name="frame_grey"/>
    </visual>
    <collision>
      <origin xyz="0.20 0.0 0.39" rpy="0 0 0"/>
      <geometry><box size="0.58 0.56 0.82"/></geometry>
    </collision>
  </link>
  <joint name="frame_joint" type="fixed">
    <parent link="base_link"/>
    <child link="frame_link"/>
    <origin xyz="0.0 0.0 0.12" rpy="0 0 0"/>
  </joint>

  <!-- the driven wheels: radius r = robot.wheel_radius, at y = +-b = +-robot.half_track, axis y -->
  <link name="wheel_right_link">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.0605" length="0.03"/></geometry>
      <material name="tyre_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.0605" length="0.03"/></geometry>
    </collision>
  </link>
  <joint name="wheel_right" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_right_link"/>
    <origin xyz="0.0 -0.295 0.0605" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="wheel_left_link">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.0605" length="0.03"/></geometry>
      <material name="tyre_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.0605" length="0.03"/></geometry>
    </collision>
  </link>
  <joint name="wheel_left" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_left_link"/>
    <origin xyz="0.0 0.295 0.0605" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- the passive casters in front (fixed here: nothing measures their swivel) -->
  <link name="caster_right_link">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.025"/></geometry>
      <material name="tyre_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.025"/></geometry>
    </collision>
  </link>
  <joint name="caster_right_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_right_link"/>
    <origin xyz="0.45 -0.26 0.04" rpy="0 0 0"/>
  </joint>

  <link name="caster_left_link">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.025"/></geometry>
      <material name="tyre_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.025"/></geometry>
    </collision>
  </link>
  <joint name="caster_left_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_left_link"/>
    <origin xyz="0.45 0.26 0.04" rpy="0 0 0"/>
  </joint>

  <!-- the force sensor where the handle bar meets the frame: user_force (force.x along the heading) -->
  <link name="force_sensor_link">
    <visual>
      <geometry><box size="0.05 0.05 0.03"/></geometry>
      <material name="sensor_orange"/>
    </visual>
  </link>
  <joint name="force_sensor_joint" type="fixed">
    <parent link="frame_link"/>
    <child link="force_sensor_link"/>
    <origin xyz="0.0 0.0 0.78" rpy="0 0 0"/>
  </joint>

  <!-- the handles, on the handle bar above the force sensor, where the user holds on -->
  <link name="handle_bar_link">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.015" length="0.56"/></geometry>
      <material name="frame_grey"/>
    </visual>
  </link>
  <joint name="handle_bar_joint" type="fixed">
    <parent link="force_sensor_link"/>
    <child link="handle_bar_link"/>
    <origin xyz="0.0 0.0 0.03" rpy="0 0 0"/>
  </joint>

  <link name="handle_right_link">
    <visual>
      <origin xyz="-0.06 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.018" length="0.12"/></geometry>
      <material name="handle_blue"/>
    </visual>
  </link>
  <joint name="handle_right_joint" type="fixed">
    <parent link="handle_bar_link"/>
    <child link="handle_right_link"/>
    <origin xyz="0.0 -0.26 0.0" rpy="0 0 0"/>
  </joint>

  <link name="handle_left_link">
    <visual>
      <origin xyz="-0.06 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.018" length="0.12"/></geometry>
      <material name="handle_blue"/>
    </visual>
  </link>
  <joint name="handle_left_joint" type="fixed">
    <parent link="handle_bar_link"/>
    <child link="handle_left_link"/>
    <origin xyz="0.0 0.26 0.0" rpy="0 0 0"/>
  </joint>

  <!-- the slope sensor (accelerometer): imu is published in base_link, this marks where it sits -->
  <link name="slope_sensor_link"/>
  <joint name="slope_sensor_joint" type="fixed">
    <parent link="base_link"/>
    <child link="slope_sensor_link"/>
    <origin xyz="0.0 0.0 0.0" rpy="0 0 0"/>
  </joint>

</robot>
