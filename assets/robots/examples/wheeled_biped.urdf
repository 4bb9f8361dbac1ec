<?xml version="1.0"?>
<!--
  wheeled_biped: a made-up two-wheeled biped (9.8 kg), the worked example of bringing your own
  robot to uprise (docs/robots.md). Not a real machine: round numbers, simple shapes.

  - Root link `base` (floating), a box 0.30 x 0.24 x 0.14 m of 6 kg.
  - Legs L and R, each: <leg>_hip_joint (revolute, pitch), <leg>_knee_joint (revolute, pitch),
    <leg>_wheel_joint (continuous); thigh and shank 0.2 m long, wheel radius 0.08 m.
  - Default pose hip 0.6, knee -1.2 rad puts each wheel under its hip: the base stands at
    0.41 m and must balance on its two wheels, as a Diablo or an Ascento does.
-->
<robot name="wheeled_biped">
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="6.0"/>
      <inertia ixx="0.0386" ixy="0" ixz="0" iyy="0.0548" iyz="0" izz="0.0738"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.30 0.24 0.14"/></geometry>
    </collision>
  </link>

  <!-- ===== L leg ===== -->
  <joint name="L_hip_joint" type="revolute">
    <parent link="base"/>
    <child link="L_thigh"/>
    <origin xyz="0 0.15 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.6" upper="1.6" effort="20" velocity="25"/>
  </joint>
  <link name="L_thigh">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00277333" ixy="0" ixz="0" iyy="0.00277333" iyz="0" izz="0.000213333"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.2"/></geometry>
    </collision>
  </link>
  <joint name="L_knee_joint" type="revolute">
    <parent link="L_thigh"/>
    <child link="L_shank"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="0.0" effort="20" velocity="25"/>
  </joint>
  <link name="L_shank">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.00171667" ixy="0" ixz="0" iyy="0.00171667" iyz="0" izz="0.0001"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.2"/></geometry>
    </collision>
  </link>
  <joint name="L_wheel_joint" type="continuous">
    <parent link="L_shank"/>
    <child link="L_wheel"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="5" velocity="30"/>
  </joint>
  <link name="L_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00104" ixy="0" ixz="0" iyy="0.00192" iyz="0" izz="0.00104"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.08" length="0.04"/></geometry>
    </collision>
  </link>

  <!-- ===== R leg ===== -->
  <joint name="R_hip_joint" type="revolute">
    <parent link="base"/>
    <child link="R_thigh"/>
    <origin xyz="0 -0.15 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.6" upper="1.6" effort="20" velocity="25"/>
  </joint>
  <link name="R_thigh">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00277333" ixy="0" ixz="0" iyy="0.00277333" iyz="0" izz="0.000213333"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.2"/></geometry>
    </collision>
  </link>
  <joint name="R_knee_joint" type="revolute">
    <parent link="R_thigh"/>
    <child link="R_shank"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="0.0" effort="20" velocity="25"/>
  </joint>
  <link name="R_shank">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.00171667" ixy="0" ixz="0" iyy="0.00171667" iyz="0" izz="0.0001"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.2"/></geometry>
    </collision>
  </link>
  <joint name="R_wheel_joint" type="continuous">
    <parent link="R_shank"/>
    <child link="R_wheel"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="5" velocity="30"/>
  </joint>
  <link name="R_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00104" ixy="0" ixz="0" iyy="0.00192" iyz="0" izz="0.00104"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.08" length="0.04"/></geometry>
    </collision>
  </link>
</robot>
