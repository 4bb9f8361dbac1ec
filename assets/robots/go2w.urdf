<?xml version="1.0"?>
<!--
  Unitree Go2-W (wheel-legged Go2), written for uprise from the numbers in
  shared/reference/robots.md (Unitree's public go2w description and MuJoCo model, BSD).
  Not a copy of either file: kinematics, inertials and collision primitives only.

  Frames: x forward, y left, z up. Floating base link "base" (no world link: the
  loader adds the free joint). Legs in file order FL, FR, RL, RR; per leg
  hip (axis x), thigh (axis y), calf (axis y) revolute, foot = wheel (continuous, axis y).

  Choices between conflicting source values:
    * calf mass 0.154 kg (not 0.241), wheel mass 0.52 kg (not 0.98):
      total mass = 6.921 + 4 * 3.150 = 19.521 kg (claimed figure 19.5 kg).
    * calf effort 35.55 N m (not 45.43); wheel effort 23.7 N m (not 15 or the RL
      configs' 23.5); hip/thigh effort 23.7 N m; velocities 30.1 / 30.1 / 20.07 / 30.1 rad/s.
    * thigh limits: front -1.5708 .. 3.4907, rear -0.5236 .. 4.5379 rad.
    * wheel collision cylinder length 0.045 m (the collision figure; "about 0.05" is the
      nominal tyre width), radius 0.086 m, centred 0.048 m outboard of the wheel joint.
  Mirroring: right legs negate y of every origin / CoM and the sign of Ixy and Iyz.
  Rear legs sit at x = -0.1934; only the hip link's CoM is mirrored in x for the rear
  legs (CoM x negated, Ixy and Ixz negated), as the real robot does; thigh, calf,
  housing and wheel inertials are the same front and rear.
  The wheel motor housing is its own link fixed to the calf ({L}_wheel_housing;
  MuJoCo's fusestatic merges it into the calf). Head collision shapes are on "base".
  No <dynamics> (armature / friction live in the settings file), no visual meshes.
  Calf collision pitch (-0.2 rad on the upper cylinder) is our choice for "slightly pitched".
-->
<robot name="go2w">
  <link name="base">
    <inertial>
      <origin xyz="0.021112 0 -0.005366" rpy="0 0 0"/>
      <mass value="6.921"/>
      <inertia ixx="0.02448" ixy="0.00012166" ixz="0.0014849" iyy="0.098077" iyz="-3.12e-05" izz="0.107"/>
    </inertial>
    <!-- trunk -->
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3762 0.0935 0.114"/></geometry>
    </collision>
    <!-- head, upper (axis y) -->
    <collision>
      <origin xyz="0.285 0 0.01" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.05" length="0.09"/></geometry>
    </collision>
    <!-- head, lower -->
    <collision>
      <origin xyz="0.293 0 -0.06" rpy="0 0 0"/>
      <geometry><sphere radius="0.047"/></geometry>
    </collision>
  </link>

  <!-- ============================ FL leg ============================ -->
  <joint name="FL_hip_joint" type="revolute">
    <origin xyz="0.1934 0.0465 0" rpy="0 0 0"/>
    <parent link="base"/>
    <child link="FL_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FL_hip">
    <inertial>
      <origin xyz="-0.0054 0.00194 -0.000105" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="-3.01e-06" ixz="1.11e-06" iyy="0.000884" iyz="-1.42e-06" izz="0.000596"/>
    </inertial>
    <collision>
      <origin xyz="0 0.08 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="FL_thigh_joint" type="revolute">
    <origin xyz="0 0.0955 0" rpy="0 0 0"/>
    <parent link="FL_hip"/>
    <child link="FL_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="3.4907" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FL_thigh">
    <inertial>
      <origin xyz="-0.00374 -0.0223 -0.0327" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.00584" ixy="8.72e-05" ixz="-0.000289" iyy="0.0058" iyz="0.000808" izz="0.00103"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1065" rpy="0 1.5707963267948966 0"/>
      <geometry><box size="0.213 0.0245 0.034"/></geometry>
    </collision>
  </link>
  <joint name="FL_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="FL_thigh"/>
    <child link="FL_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="35.55" velocity="20.07"/>
  </joint>
  <link name="FL_calf">
    <inertial>
      <origin xyz="0.00548 -0.000975 -0.115" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.00108" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3.29e-05"/>
    </inertial>
    <collision>
      <origin xyz="0.008 0 -0.06" rpy="0 -0.2 0"/>
      <geometry><cylinder radius="0.013" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.02 0 -0.148" rpy="0 0 0"/>
      <geometry><cylinder radius="0.011" length="0.065"/></geometry>
    </collision>
  </link>
  <joint name="FL_wheel_housing_joint" type="fixed">
    <origin xyz="0 0.01 -0.2264" rpy="0 0 0"/>
    <parent link="FL_calf"/>
    <child link="FL_wheel_housing"/>
  </joint>
  <link name="FL_wheel_housing">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.646"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0016" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="FL_foot_joint" type="continuous">
    <origin xyz="0 0 -0.2264" rpy="0 0 0"/>
    <parent link="FL_calf"/>
    <child link="FL_foot"/>
    <axis xyz="0 1 0"/>
    <limit effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FL_foot">
    <inertial>
      <origin xyz="0 0.06 0" rpy="0 0 0"/>
      <mass value="0.52"/>
      <inertia ixx="0.0007" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0007"/>
    </inertial>
    <!-- wheel tyre, axis y -->
    <collision>
      <origin xyz="0 0.048 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.086" length="0.045"/></geometry>
    </collision>
  </link>

  <!-- ============================ FR leg ============================ -->
  <joint name="FR_hip_joint" type="revolute">
    <origin xyz="0.1934 -0.0465 0" rpy="0 0 0"/>
    <parent link="base"/>
    <child link="FR_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FR_hip">
    <inertial>
      <origin xyz="-0.0054 -0.00194 -0.000105" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="3.01e-06" ixz="1.11e-06" iyy="0.000884" iyz="1.42e-06" izz="0.000596"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.08 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="FR_thigh_joint" type="revolute">
    <origin xyz="0 -0.0955 0" rpy="0 0 0"/>
    <parent link="FR_hip"/>
    <child link="FR_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="3.4907" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FR_thigh">
    <inertial>
      <origin xyz="-0.00374 0.0223 -0.0327" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.00584" ixy="-8.72e-05" ixz="-0.000289" iyy="0.0058" iyz="-0.000808" izz="0.00103"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1065" rpy="0 1.5707963267948966 0"/>
      <geometry><box size="0.213 0.0245 0.034"/></geometry>
    </collision>
  </link>
  <joint name="FR_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="FR_thigh"/>
    <child link="FR_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="35.55" velocity="20.07"/>
  </joint>
  <link name="FR_calf">
    <inertial>
      <origin xyz="0.00548 0.000975 -0.115" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.00108" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3.29e-05"/>
    </inertial>
    <collision>
      <origin xyz="0.008 0 -0.06" rpy="0 -0.2 0"/>
      <geometry><cylinder radius="0.013" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.02 0 -0.148" rpy="0 0 0"/>
      <geometry><cylinder radius="0.011" length="0.065"/></geometry>
    </collision>
  </link>
  <joint name="FR_wheel_housing_joint" type="fixed">
    <origin xyz="0 -0.01 -0.2264" rpy="0 0 0"/>
    <parent link="FR_calf"/>
    <child link="FR_wheel_housing"/>
  </joint>
  <link name="FR_wheel_housing">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.646"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0016" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="FR_foot_joint" type="continuous">
    <origin xyz="0 0 -0.2264" rpy="0 0 0"/>
    <parent link="FR_calf"/>
    <child link="FR_foot"/>
    <axis xyz="0 1 0"/>
    <limit effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FR_foot">
    <inertial>
      <origin xyz="0 -0.06 0" rpy="0 0 0"/>
      <mass value="0.52"/>
      <inertia ixx="0.0007" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0007"/>
    </inertial>
    <!-- wheel tyre, axis y -->
    <collision>
      <origin xyz="0 -0.048 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.086" length="0.045"/></geometry>
    </collision>
  </link>

  <!-- ============================ RL leg ============================ -->
  <joint name="RL_hip_joint" type="revolute">
    <origin xyz="-0.1934 0.0465 0" rpy="0 0 0"/>
    <parent link="base"/>
    <child link="RL_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RL_hip">
    <inertial>
      <origin xyz="0.0054 0.00194 -0.000105" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="3.01e-06" ixz="-1.11e-06" iyy="0.000884" iyz="-1.42e-06" izz="0.000596"/>
    </inertial>
    <collision>
      <origin xyz="0 0.08 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="RL_thigh_joint" type="revolute">
    <origin xyz="0 0.0955 0" rpy="0 0 0"/>
    <parent link="RL_hip"/>
    <child link="RL_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.5236" upper="4.5379" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RL_thigh">
    <inertial>
      <origin xyz="-0.00374 -0.0223 -0.0327" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.00584" ixy="8.72e-05" ixz="-0.000289" iyy="0.0058" iyz="0.000808" izz="0.00103"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1065" rpy="0 1.5707963267948966 0"/>
      <geometry><box size="0.213 0.0245 0.034"/></geometry>
    </collision>
  </link>
  <joint name="RL_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="RL_thigh"/>
    <child link="RL_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="35.55" velocity="20.07"/>
  </joint>
  <link name="RL_calf">
    <inertial>
      <origin xyz="0.00548 -0.000975 -0.115" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.00108" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3.29e-05"/>
    </inertial>
    <collision>
      <origin xyz="0.008 0 -0.06" rpy="0 -0.2 0"/>
      <geometry><cylinder radius="0.013" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.02 0 -0.148" rpy="0 0 0"/>
      <geometry><cylinder radius="0.011" length="0.065"/></geometry>
    </collision>
  </link>
  <joint name="RL_wheel_housing_joint" type="fixed">
    <origin xyz="0 0.01 -0.2264" rpy="0 0 0"/>
    <parent link="RL_calf"/>
    <child link="RL_wheel_housing"/>
  </joint>
  <link name="RL_wheel_housing">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.646"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0016" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="RL_foot_joint" type="continuous">
    <origin xyz="0 0 -0.2264" rpy="0 0 0"/>
    <parent link="RL_calf"/>
    <child link="RL_foot"/>
    <axis xyz="0 1 0"/>
    <limit effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RL_foot">
    <inertial>
      <origin xyz="0 0.06 0" rpy="0 0 0"/>
      <mass value="0.52"/>
      <inertia ixx="0.0007" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0007"/>
    </inertial>
    <!-- wheel tyre, axis y -->
    <collision>
      <origin xyz="0 0.048 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.086" length="0.045"/></geometry>
    </collision>
  </link>

  <!-- ============================ RR leg ============================ -->
  <joint name="RR_hip_joint" type="revolute">
    <origin xyz="-0.1934 -0.0465 0" rpy="0 0 0"/>
    <parent link="base"/>
    <child link="RR_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RR_hip">
    <inertial>
      <origin xyz="0.0054 -0.00194 -0.000105" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="-3.01e-06" ixz="-1.11e-06" iyy="0.000884" iyz="1.42e-06" izz="0.000596"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.08 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="RR_thigh_joint" type="revolute">
    <origin xyz="0 -0.0955 0" rpy="0 0 0"/>
    <parent link="RR_hip"/>
    <child link="RR_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.5236" upper="4.5379" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RR_thigh">
    <inertial>
      <origin xyz="-0.00374 0.0223 -0.0327" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.00584" ixy="-8.72e-05" ixz="-0.000289" iyy="0.0058" iyz="-0.000808" izz="0.00103"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1065" rpy="0 1.5707963267948966 0"/>
      <geometry><box size="0.213 0.0245 0.034"/></geometry>
    </collision>
  </link>
  <joint name="RR_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="RR_thigh"/>
    <child link="RR_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="35.55" velocity="20.07"/>
  </joint>
  <link name="RR_calf">
    <inertial>
      <origin xyz="0.00548 0.000975 -0.115" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.00108" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3.29e-05"/>
    </inertial>
    <collision>
      <origin xyz="0.008 0 -0.06" rpy="0 -0.2 0"/>
      <geometry><cylinder radius="0.013" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.02 0 -0.148" rpy="0 0 0"/>
      <geometry><cylinder radius="0.011" length="0.065"/></geometry>
    </collision>
  </link>
  <joint name="RR_wheel_housing_joint" type="fixed">
    <origin xyz="0 -0.01 -0.2264" rpy="0 0 0"/>
    <parent link="RR_calf"/>
    <child link="RR_wheel_housing"/>
  </joint>
  <link name="RR_wheel_housing">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.646"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0016" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="RR_foot_joint" type="continuous">
    <origin xyz="0 0 -0.2264" rpy="0 0 0"/>
    <parent link="RR_calf"/>
    <child link="RR_foot"/>
    <axis xyz="0 1 0"/>
    <limit effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RR_foot">
    <inertial>
      <origin xyz="0 -0.06 0" rpy="0 0 0"/>
      <mass value="0.52"/>
      <inertia ixx="0.0007" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0007"/>
    </inertial>
    <!-- wheel tyre, axis y -->
    <collision>
      <origin xyz="0 -0.048 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.086" length="0.045"/></geometry>
    </collision>
  </link>
</robot>
