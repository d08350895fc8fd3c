<?xml version="1.0"?>
<!--
  4-DOF SCARA of the reproduced method: a prismatic Z carriage on a lead screw carrying three
  revolute joints about vertical axes, ending in a suction cup.

  Frame conventions (see urdf/README.md):
  - base_link is the robot/world frame of the paper: X forward, Z up, J1 axis at x = d = 100 mm.
  - joint "z" value = height of the tool point (cup face) above z = 0, in metres.
  - the frame of link "cup" is the tool point: origin at the centre of the cup's sealing face.
  The kinematic parameters d, l1, l2, l3 and all joint limits used by hil are read from this file.
-->
<robot name="scara">
  <material name="alu"><color rgba="0.75 0.77 0.80 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.17 1"/></material>
  <material name="orange"><color rgba="0.95 0.45 0.10 1"/></material>
  <material name="rubber"><color rgba="0.10 0.10 0.10 1"/></material>

  <!-- Base plate and column; fixed to the floor. -->
  <link name="base_link">
    <inertial>
      <origin xyz="0.05 0 0.2"/>
      <mass value="12.0"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.1"/>
    </inertial>
    <visual>
      <origin xyz="0.07 0 0.01"/>
      <geometry><box size="0.22 0.18 0.02"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="0.04 0 0.25"/>
      <geometry><box size="0.06 0.08 0.48"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0.04 0 0.25"/>
      <geometry><box size="0.06 0.08 0.48"/></geometry>
    </collision>
  </link>

  <!-- Z carriage: lead-screw nut plate carrying the J1 motor. Stroke 40 mm .. 300 mm of tool height. -->
  <joint name="z" type="prismatic">
    <parent link="base_link"/>
    <child link="carriage"/>
    <origin xyz="0.1 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.04" upper="0.30" effort="400" velocity="0.2"/>
  </joint>
  <link name="carriage">
    <inertial>
      <origin xyz="-0.0112 0 -0.0375"/>
      <mass value="1.6"/>
      <inertia ixx="0.002622" ixy="0" ixz="0" iyy="0.00318" iyz="0" izz="0.002099"/>
    </inertial>
    <visual>
      <origin xyz="-0.03 0 0"/>
      <geometry><box size="0.12 0.10 0.02"/></geometry>
      <material name="alu"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.06"/>
      <geometry><box size="0.057 0.057 0.076"/></geometry>
      <material name="dark"/>
    </visual>
  </link>

  <!-- J1: shoulder. l1 = 260 mm to J2. -->
  <joint name="j1" type="revolute">
    <parent link="carriage"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="20" velocity="6.283185307179586"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.0925 0 0.0402"/>
      <mass value="1.4933"/>
      <inertia ixx="0.0021" ixy="0" ixz="0" iyy="0.01561" iyz="0" izz="0.01426"/>
    </inertial>
    <visual>
      <origin xyz="0.13 0 0"/>
      <geometry><box size="0.31 0.05 0.03"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0.035 0 0.06"/>
      <geometry><box size="0.057 0.057 0.076"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0.13 0 0"/>
      <geometry><box size="0.31 0.05 0.03"/></geometry>
    </collision>
  </link>

  <!-- J2: elbow. l2 = 240 mm to J3. -->
  <joint name="j2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.26 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.9198621771937625" upper="1.9198621771937625" effort="20" velocity="6.283185307179586"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.0869 0 0.0405"/>
      <mass value="1.4809"/>
      <inertia ixx="0.00208" ixy="0" ixz="0" iyy="0.01323" iyz="0" izz="0.01191"/>
    </inertial>
    <visual>
      <origin xyz="0.12 0 -0.035"/>
      <geometry><box size="0.29 0.05 0.03"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0.035 0 0.06"/>
      <geometry><box size="0.057 0.057 0.076"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0.12 0 -0.035"/>
      <geometry><box size="0.29 0.05 0.03"/></geometry>
    </collision>
  </link>

  <!-- J3: wrist (tool yaw). l3 = 60 mm from J3 to the tool axis. -->
  <joint name="j3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.24 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="5" velocity="6.283185307179586"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.0495 0 -0.0487"/>
      <mass value="0.1848"/>
      <inertia ixx="0.000469" ixy="0" ixz="0" iyy="0.000537" iyz="0" izz="0.000081"/>
    </inertial>
    <visual>
      <origin xyz="0.03 0 -0.06"/>
      <geometry><box size="0.08 0.03 0.01"/></geometry>
      <material name="alu"/>
    </visual>
    <visual>
      <origin xyz="0.06 0 -0.1"/>
      <geometry><cylinder radius="0.006" length="0.08"/></geometry>
      <material name="alu"/>
    </visual>
    <collision>
      <origin xyz="0.06 0 -0.1"/>
      <geometry><cylinder radius="0.006" length="0.08"/></geometry>
    </collision>
  </link>

  <!-- Suction cup; its frame is the tool point at the centre of the sealing face. -->
  <joint name="tool" type="fixed">
    <parent link="link3"/>
    <child link="cup"/>
    <origin xyz="0.06 0 -0.15" rpy="0 0 0"/>
  </joint>
  <link name="cup">
    <inertial>
      <origin xyz="0 0 0.01"/>
      <mass value="0.03"/>
      <inertia ixx="0.00000208" ixy="0" ixz="0" iyy="0.00000208" iyz="0" izz="0.00000216"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.01"/>
      <geometry><cylinder radius="0.012" length="0.02"/></geometry>
      <material name="rubber"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.01"/>
      <geometry><cylinder radius="0.012" length="0.02"/></geometry>
    </collision>
  </link>
</robot>
