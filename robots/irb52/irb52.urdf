<?xml version="1.0"?>
<!--
  ABB IRB 52 paint robot, 1.45 m reach version, with a 45-degree angled spray gun.
  Kinematics from the public ROS-Industrial description (abb_irb52_support, irb52_7_145):
  joint origins j1 z 0.4865, j2 x 0.150, j3 z 0.700, j4 0, j5 x 0.600, j6 x 0.065 m, all rpy 0.
  Geometry is primitive (boxes, cylinders) and only approximates the real robot's envelope.
  Units: m, rad, kg. Joint limits and velocities here are mirrored in opl/robot/model.py
  (a test checks they agree); acceleration and jerk limits live only there (see robots/README.md).
-->
<robot name="abb_irb52_145_gun">

  <material name="abb_orange"><color rgba="1.0 0.43 0.0 1.0"/></material>
  <material name="abb_grey"><color rgba="0.35 0.35 0.35 1.0"/></material>
  <material name="gun_silver"><color rgba="0.75 0.75 0.78 1.0"/></material>
  <material name="nozzle_black"><color rgba="0.1 0.1 0.1 1.0"/></material>

  <!-- Base: foot plate and pedestal, resting on the floor (z = 0). -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="150.0"/>
      <inertia ixx="5.6" ixy="0" ixz="0" iyy="5.6" iyz="0" izz="8.0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry><box size="0.56 0.56 0.30"/></geometry>
      <material name="abb_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry><box size="0.56 0.56 0.30"/></geometry>
    </collision>
  </link>

  <!-- Link 1: rotating column and shoulder housing (frame at the j1 origin, z 0.4865). -->
  <link name="link_1">
    <inertial>
      <origin xyz="0.05 0 -0.06" rpy="0 0 0"/>
      <mass value="60.0"/>
      <inertia ixx="1.2" ixy="0" ixz="0" iyy="1.3" iyz="0" izz="1.1"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0865" rpy="0 0 0"/>
      <geometry><cylinder radius="0.20" length="0.20"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <visual>
      <origin xyz="0.10 0 0.0" rpy="0 0 0"/>
      <geometry><box size="0.26 0.34 0.22"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.0865" rpy="0 0 0"/>
      <geometry><cylinder radius="0.20" length="0.20"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.10 0 0.0" rpy="0 0 0"/>
      <geometry><box size="0.26 0.34 0.22"/></geometry>
    </collision>
  </link>

  <!-- Link 2: upper arm, 0.700 m from j2 to j3 along +z at zero. -->
  <link name="link_2">
    <inertial>
      <origin xyz="0 0 0.35" rpy="0 0 0"/>
      <mass value="35.0"/>
      <inertia ixx="1.6" ixy="0" ixz="0" iyy="1.6" iyz="0" izz="0.12"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.35" rpy="0 0 0"/>
      <geometry><box size="0.16 0.14 0.66"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.11" length="0.20"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.35" rpy="0 0 0"/>
      <geometry><box size="0.16 0.14 0.66"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.11" length="0.20"/></geometry>
    </collision>
  </link>

  <!-- Link 3: elbow housing with the rear counterweight (frame at j3). -->
  <link name="link_3">
    <inertial>
      <origin xyz="-0.02 0 0" rpy="0 0 0"/>
      <mass value="20.0"/>
      <inertia ixx="0.25" ixy="0" ixz="0" iyy="0.30" iyz="0" izz="0.30"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.10" length="0.20"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <visual>
      <origin xyz="-0.06 0 0" rpy="0 0 0"/>
      <geometry><box size="0.26 0.16 0.16"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.10" length="0.20"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.06 0 0" rpy="0 0 0"/>
      <geometry><box size="0.26 0.16 0.16"/></geometry>
    </collision>
  </link>

  <!-- Link 4: forearm tube, rotating about its own axis (x). -->
  <link name="link_4">
    <inertial>
      <origin xyz="0.32 0 0" rpy="0 0 0"/>
      <mass value="12.0"/>
      <inertia ixx="0.04" ixy="0" ixz="0" iyy="0.22" iyz="0" izz="0.22"/>
    </inertial>
    <visual>
      <origin xyz="0.32 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.07" length="0.44"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <collision>
      <origin xyz="0.32 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.07" length="0.44"/></geometry>
    </collision>
  </link>

  <!-- Link 5: wrist housing (frame at the wrist centre). -->
  <link name="link_5">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.008" ixy="0" ixz="0" iyy="0.008" iyz="0" izz="0.008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
      <material name="abb_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
    </collision>
  </link>

  <!-- Link 6: tool flange; its frame is on the flange face, x out of the flange. -->
  <link name="link_6">
    <inertial>
      <origin xyz="-0.012 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/>
    </inertial>
    <visual>
      <origin xyz="-0.012 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.024"/></geometry>
      <material name="abb_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.012 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.024"/></geometry>
    </collision>
  </link>

  <!-- Spray gun: adapter plate + straight body along the flange axis (0.200 m), then an angled head. -->
  <link name="gun_body">
    <inertial>
      <origin xyz="0.11 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.008" iyz="0" izz="0.008"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.04"/></geometry>
      <material name="gun_silver"/>
    </visual>
    <visual>
      <origin xyz="0.12 0 0" rpy="0 0 0"/>
      <geometry><box size="0.16 0.07 0.09"/></geometry>
      <material name="gun_silver"/>
    </visual>
    <collision>
      <origin xyz="0.02 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.04"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.12 0 0" rpy="0 0 0"/>
      <geometry><box size="0.16 0.07 0.09"/></geometry>
    </collision>
  </link>

  <!-- Gun head: its z axis is the spray axis, tilted 45 deg from the flange axis towards flange +z. -->
  <link name="gun_head">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.025" length="0.06"/></geometry>
      <material name="nozzle_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.025" length="0.06"/></geometry>
    </collision>
  </link>

  <!-- Tool centre point at the nozzle: z = spray direction, x = long axis of the spray footprint. -->
  <link name="tcp">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.4865" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="2000" velocity="3.141592653589793"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.150 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5707963267948966" upper="2.0943951023931953" effort="2000" velocity="3.141592653589793"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.700" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-4.276056667386108" upper="1.1344640137963142" effort="1000" velocity="3.141592653589793"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.490658503988659" upper="3.490658503988659" effort="300" velocity="3.141592653589793"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.600 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.007128639793479" upper="2.007128639793479" effort="300" velocity="3.141592653589793"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0.065 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.981317007977318" upper="6.981317007977318" effort="150" velocity="3.141592653589793"/>
  </joint>
  <joint name="gun_mount" type="fixed">
    <parent link="link_6"/>
    <child link="gun_body"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="gun_head_joint" type="fixed">
    <parent link="gun_body"/>
    <child link="gun_head"/>
    <origin xyz="0.200 0 0" rpy="0 0.7853981633974483 0"/>
  </joint>
  <joint name="tcp_joint" type="fixed">
    <parent link="gun_head"/>
    <child link="tcp"/>
    <origin xyz="0 0 0.060" rpy="0 0 0"/>
  </joint>
</robot>
