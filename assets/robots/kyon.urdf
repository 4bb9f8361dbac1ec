<?xml version="1.0"?>
<!--
  IIT KYON, legs only (no arms, no battery box), written for uprise from the numbers in
  shared/reference/robots.md (IIT's public KYON descriptions). Not a copy of them.

  Frames: x forward, y left, z up. Floating base link "pelvis" (no world link: the
  loader adds the free joint). Legs 1..4 = FL, FR, RL, RR. Per leg N:
  hip_roll_N, hip_pitch_N, knee_pitch_N, ankle_yaw_N (revolute), wheel_joint_N (continuous).
  Every joint turns about its own frame's z axis; the leg-1 origins/rpy are the table's.

  Axis signs: with the table's leg-1 rpy, the frame z axes in the base frame at zero pose
  are hip_roll +x, hip_pitch +y, knee +y, wheel -y. The table's "axis in base frame"
  column says hip_roll -x, hip_pitch -y, knee -y, wheel -y, and only those signs give the
  documented 0.60..0.63 m standing height with the default pose (the +z signs give
  about 0.55 m, wheels splayed outward). So roll / pitch / knee use axis "0 0 -1"
  (still the frame's z line; the link frames, and thus the CoM / inertia data, stay
  exactly those of the table), ankle yaw and wheel use "0 0 1".

  Mirroring (exact reflections, link frames re-chosen so every rotation stays proper):
    * right legs (2, 4): base origin y negated; in every link frame the y coordinate of
      origins and CoMs is negated, joint rpy (r, p, y) -> (-r, p, -y);
    * rear legs (3, 4): base origin x negated; in every link frame the x coordinate of
      origins and CoMs is negated, joint rpy (r, p, y) -> (r, -p, -y);
    * the joint axis stays "0 0 -1" / "0 0 1" in link frame, so in the base frame the
      axes are: hip_roll -x front, +x rear; hip_pitch and knee -y left, +y right;
      wheel -y left, +y right; ankle +z (up, along the shank) for all legs. A mirrored
      joint at angle q is the mirror image of leg 1 at -q, which is why the default
      pose flips sign left/right (and the roll also front/rear).
    * link inertias carry no products except the pelvis (Ixz), which is not mirrored.

  Limits: roll +-0.65, pitch +-2.4 ("about +-2.4"), knee +-3.2, ankle +-3.0 rad;
  effort / velocity: legs 185 N m, 7.6 rad/s (not the older 132 N m); ankle 122 N m,
  4.6 rad/s; wheel 100 N m, 30 rad/s (top of the 20..30 range).

  Mass: pelvis 19.963 + 4 * 13.178 (legs) = 72.675 kg, which is the
  documented 72.7 kg (difference 25 g, rounding).

  Collision primitives (placement is our choice; the source gives only sizes):
    pelvis box 0.8 x 0.3 x 0.2 centred on the pelvis origin; hip roll cylinder
    r 0.076 l 0.14 on the roll axis, centred at the link CoM's axial offset;
    thigh cylinder r 0.111 l 0.30 along the thigh, from the hip pitch axis down, in the
    knee's lateral plane (0.246 m outboard; placing it at the CoM's lateral offset
    instead makes it overlap the pelvis box at every pose); knee sphere r 0.066
    (capsule 0.066 / 0.007 is nearly a sphere) at the knee CoM; shank cylinder
    r 0.058 l 0.24 along the ankle axis from the ankle joint down;
    wheel cylinder r 0.107 l 0.05 on the wheel joint axis, centred on it.
  Gaps at the default pose are small (tools/check_robots.py): pelvis-thigh 1 mm (front),
  thigh-shank 1.3 mm, left-right hip roll cylinders 3 mm; with self-collision on, more
  roll or knee flexion than the default pose will touch. The pelvis box is 0.3 m wide
  while the hip pitch joints sit at y = +-0.03, so pelvis-thigh contacts should be
  excluded if self-collision is used.
  Default pose (hip_roll +-0.15, hip_pitch -+0.7, knee +-1.4): all four legs take the
  same shape, knee behind the hip (front knees under the body, rear knees behind it),
  wheels 0.073 m inboard of the zero-pose track with 0.15 rad camber, and the shank
  (ankle yaw axis) leaning 0.7 rad from vertical, so steering there is not pure yaw.
  No <dynamics> (armature / friction live in the settings file), no visual meshes.
-->
<robot name="kyon">
  <link name="pelvis">
    <inertial>
      <origin xyz="0.0565 0.0021 0.0868" rpy="0 0 0"/>
      <mass value="19.963"/>
      <inertia ixx="0.2482" ixy="0" ixz="-0.0609" iyy="1.2564" iyz="0" izz="1.2495"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.8 0.3 0.2"/></geometry>
    </collision>
  </link>

  <!-- ============================ leg 1 (front left) ============================ -->
  <joint name="hip_roll_1" type="revolute">
    <origin xyz="0.391 0.0775 0" rpy="0 1.5707963267949 0"/>
    <parent link="pelvis"/>
    <child link="hip_roll_link_1"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.65" upper="0.65" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_roll_link_1">
    <inertial>
      <origin xyz="-0.0007 0.0065 -0.1156" rpy="0 0 0"/>
      <mass value="2.577"/>
      <inertia ixx="0.0142" ixy="0" ixz="0" iyy="0.01448" iyz="0" izz="0.00455"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1156" rpy="0 0 0"/>
      <geometry><cylinder radius="0.076" length="0.14"/></geometry>
    </collision>
  </link>
  <joint name="hip_pitch_1" type="revolute">
    <origin xyz="0 -0.04746 0" rpy="0 1.5707963267949 1.5707963267949"/>
    <parent link="hip_roll_link_1"/>
    <child link="hip_pitch_link_1"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.4" upper="2.4" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_pitch_link_1">
    <inertial>
      <origin xyz="0.0001 -0.0777 0.1469" rpy="0 0 0"/>
      <mass value="6.437"/>
      <inertia ixx="0.1214" ixy="0" ixz="0" iyy="0.02759" iyz="0" izz="0.1005"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.15 0.24606" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.111" length="0.3"/></geometry>
    </collision>
  </link>
  <joint name="knee_pitch_1" type="revolute">
    <origin xyz="0 -0.346 0.24606" rpy="0 0 0"/>
    <parent link="hip_pitch_link_1"/>
    <child link="knee_link_1"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.2" upper="3.2" effort="185" velocity="7.6"/>
  </joint>
  <link name="knee_link_1">
    <inertial>
      <origin xyz="-0.0002 -0.0209 0.0374" rpy="0 0 0"/>
      <mass value="1.528"/>
      <inertia ixx="0.0042" ixy="0" ixz="0" iyy="0.0033" iyz="0" izz="0.00226"/>
    </inertial>
    <collision>
      <origin xyz="-0.0002 -0.0209 0.0374" rpy="0 0 0"/>
      <geometry><sphere radius="0.066"/></geometry>
    </collision>
  </link>
  <joint name="ankle_yaw_1" type="revolute">
    <origin xyz="0 -0.0735 0.059" rpy="-1.5707963267949 0 0"/>
    <parent link="knee_link_1"/>
    <child link="ankle_yaw_link_1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="122" velocity="4.6"/>
  </joint>
  <link name="ankle_yaw_link_1">
    <inertial>
      <origin xyz="0.0002 -0.0108 -0.1644" rpy="0 0 0"/>
      <mass value="1.474"/>
      <inertia ixx="0.01352" ixy="0" ixz="0" iyy="0.01375" iyz="0" izz="0.00206"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.058" length="0.24"/></geometry>
    </collision>
  </link>
  <joint name="wheel_joint_1" type="continuous">
    <origin xyz="0 0 -0.2205" rpy="-1.5707963267949 0 0"/>
    <parent link="ankle_yaw_link_1"/>
    <child link="wheel_1"/>
    <axis xyz="0 0 1"/>
    <limit effort="100" velocity="30"/>
  </joint>
  <link name="wheel_1">
    <inertial>
      <origin xyz="0 0 0.0016" rpy="0 0 0"/>
      <mass value="1.162"/>
      <inertia ixx="0.00416" ixy="0" ixz="0" iyy="0.00416" iyz="0" izz="0.0079"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.107" length="0.05"/></geometry>
    </collision>
  </link>

  <!-- ============================ leg 2 (front right) ============================ -->
  <joint name="hip_roll_2" type="revolute">
    <origin xyz="0.391 -0.0775 0" rpy="0 1.5707963267949 0"/>
    <parent link="pelvis"/>
    <child link="hip_roll_link_2"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.65" upper="0.65" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_roll_link_2">
    <inertial>
      <origin xyz="-0.0007 -0.0065 -0.1156" rpy="0 0 0"/>
      <mass value="2.577"/>
      <inertia ixx="0.0142" ixy="0" ixz="0" iyy="0.01448" iyz="0" izz="0.00455"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1156" rpy="0 0 0"/>
      <geometry><cylinder radius="0.076" length="0.14"/></geometry>
    </collision>
  </link>
  <joint name="hip_pitch_2" type="revolute">
    <origin xyz="0 0.04746 0" rpy="0 1.5707963267949 -1.5707963267949"/>
    <parent link="hip_roll_link_2"/>
    <child link="hip_pitch_link_2"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.4" upper="2.4" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_pitch_link_2">
    <inertial>
      <origin xyz="0.0001 0.0777 0.1469" rpy="0 0 0"/>
      <mass value="6.437"/>
      <inertia ixx="0.1214" ixy="0" ixz="0" iyy="0.02759" iyz="0" izz="0.1005"/>
    </inertial>
    <collision>
      <origin xyz="0 0.15 0.24606" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.111" length="0.3"/></geometry>
    </collision>
  </link>
  <joint name="knee_pitch_2" type="revolute">
    <origin xyz="0 0.346 0.24606" rpy="0 0 0"/>
    <parent link="hip_pitch_link_2"/>
    <child link="knee_link_2"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.2" upper="3.2" effort="185" velocity="7.6"/>
  </joint>
  <link name="knee_link_2">
    <inertial>
      <origin xyz="-0.0002 0.0209 0.0374" rpy="0 0 0"/>
      <mass value="1.528"/>
      <inertia ixx="0.0042" ixy="0" ixz="0" iyy="0.0033" iyz="0" izz="0.00226"/>
    </inertial>
    <collision>
      <origin xyz="-0.0002 0.0209 0.0374" rpy="0 0 0"/>
      <geometry><sphere radius="0.066"/></geometry>
    </collision>
  </link>
  <joint name="ankle_yaw_2" type="revolute">
    <origin xyz="0 0.0735 0.059" rpy="1.5707963267949 0 0"/>
    <parent link="knee_link_2"/>
    <child link="ankle_yaw_link_2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="122" velocity="4.6"/>
  </joint>
  <link name="ankle_yaw_link_2">
    <inertial>
      <origin xyz="0.0002 0.0108 -0.1644" rpy="0 0 0"/>
      <mass value="1.474"/>
      <inertia ixx="0.01352" ixy="0" ixz="0" iyy="0.01375" iyz="0" izz="0.00206"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.058" length="0.24"/></geometry>
    </collision>
  </link>
  <joint name="wheel_joint_2" type="continuous">
    <origin xyz="0 0 -0.2205" rpy="1.5707963267949 0 0"/>
    <parent link="ankle_yaw_link_2"/>
    <child link="wheel_2"/>
    <axis xyz="0 0 1"/>
    <limit effort="100" velocity="30"/>
  </joint>
  <link name="wheel_2">
    <inertial>
      <origin xyz="0 0 0.0016" rpy="0 0 0"/>
      <mass value="1.162"/>
      <inertia ixx="0.00416" ixy="0" ixz="0" iyy="0.00416" iyz="0" izz="0.0079"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.107" length="0.05"/></geometry>
    </collision>
  </link>

  <!-- ============================ leg 3 (rear left) ============================ -->
  <joint name="hip_roll_3" type="revolute">
    <origin xyz="-0.391 0.0775 0" rpy="0 -1.5707963267949 0"/>
    <parent link="pelvis"/>
    <child link="hip_roll_link_3"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.65" upper="0.65" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_roll_link_3">
    <inertial>
      <origin xyz="0.0007 0.0065 -0.1156" rpy="0 0 0"/>
      <mass value="2.577"/>
      <inertia ixx="0.0142" ixy="0" ixz="0" iyy="0.01448" iyz="0" izz="0.00455"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1156" rpy="0 0 0"/>
      <geometry><cylinder radius="0.076" length="0.14"/></geometry>
    </collision>
  </link>
  <joint name="hip_pitch_3" type="revolute">
    <origin xyz="0 -0.04746 0" rpy="0 -1.5707963267949 -1.5707963267949"/>
    <parent link="hip_roll_link_3"/>
    <child link="hip_pitch_link_3"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.4" upper="2.4" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_pitch_link_3">
    <inertial>
      <origin xyz="-0.0001 -0.0777 0.1469" rpy="0 0 0"/>
      <mass value="6.437"/>
      <inertia ixx="0.1214" ixy="0" ixz="0" iyy="0.02759" iyz="0" izz="0.1005"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.15 0.24606" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.111" length="0.3"/></geometry>
    </collision>
  </link>
  <joint name="knee_pitch_3" type="revolute">
    <origin xyz="0 -0.346 0.24606" rpy="0 0 0"/>
    <parent link="hip_pitch_link_3"/>
    <child link="knee_link_3"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.2" upper="3.2" effort="185" velocity="7.6"/>
  </joint>
  <link name="knee_link_3">
    <inertial>
      <origin xyz="0.0002 -0.0209 0.0374" rpy="0 0 0"/>
      <mass value="1.528"/>
      <inertia ixx="0.0042" ixy="0" ixz="0" iyy="0.0033" iyz="0" izz="0.00226"/>
    </inertial>
    <collision>
      <origin xyz="0.0002 -0.0209 0.0374" rpy="0 0 0"/>
      <geometry><sphere radius="0.066"/></geometry>
    </collision>
  </link>
  <joint name="ankle_yaw_3" type="revolute">
    <origin xyz="0 -0.0735 0.059" rpy="-1.5707963267949 0 0"/>
    <parent link="knee_link_3"/>
    <child link="ankle_yaw_link_3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="122" velocity="4.6"/>
  </joint>
  <link name="ankle_yaw_link_3">
    <inertial>
      <origin xyz="-0.0002 -0.0108 -0.1644" rpy="0 0 0"/>
      <mass value="1.474"/>
      <inertia ixx="0.01352" ixy="0" ixz="0" iyy="0.01375" iyz="0" izz="0.00206"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.058" length="0.24"/></geometry>
    </collision>
  </link>
  <joint name="wheel_joint_3" type="continuous">
    <origin xyz="0 0 -0.2205" rpy="-1.5707963267949 0 0"/>
    <parent link="ankle_yaw_link_3"/>
    <child link="wheel_3"/>
    <axis xyz="0 0 1"/>
    <limit effort="100" velocity="30"/>
  </joint>
  <link name="wheel_3">
    <inertial>
      <origin xyz="0 0 0.0016" rpy="0 0 0"/>
      <mass value="1.162"/>
      <inertia ixx="0.00416" ixy="0" ixz="0" iyy="0.00416" iyz="0" izz="0.0079"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.107" length="0.05"/></geometry>
    </collision>
  </link>

  <!-- ============================ leg 4 (rear right) ============================ -->
  <joint name="hip_roll_4" type="revolute">
    <origin xyz="-0.391 -0.0775 0" rpy="0 -1.5707963267949 0"/>
    <parent link="pelvis"/>
    <child link="hip_roll_link_4"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.65" upper="0.65" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_roll_link_4">
    <inertial>
      <origin xyz="0.0007 -0.0065 -0.1156" rpy="0 0 0"/>
      <mass value="2.577"/>
      <inertia ixx="0.0142" ixy="0" ixz="0" iyy="0.01448" iyz="0" izz="0.00455"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1156" rpy="0 0 0"/>
      <geometry><cylinder radius="0.076" length="0.14"/></geometry>
    </collision>
  </link>
  <joint name="hip_pitch_4" type="revolute">
    <origin xyz="0 0.04746 0" rpy="0 -1.5707963267949 1.5707963267949"/>
    <parent link="hip_roll_link_4"/>
    <child link="hip_pitch_link_4"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.4" upper="2.4" effort="185" velocity="7.6"/>
  </joint>
  <link name="hip_pitch_link_4">
    <inertial>
      <origin xyz="-0.0001 0.0777 0.1469" rpy="0 0 0"/>
      <mass value="6.437"/>
      <inertia ixx="0.1214" ixy="0" ixz="0" iyy="0.02759" iyz="0" izz="0.1005"/>
    </inertial>
    <collision>
      <origin xyz="0 0.15 0.24606" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.111" length="0.3"/></geometry>
    </collision>
  </link>
  <joint name="knee_pitch_4" type="revolute">
    <origin xyz="0 0.346 0.24606" rpy="0 0 0"/>
    <parent link="hip_pitch_link_4"/>
    <child link="knee_link_4"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.2" upper="3.2" effort="185" velocity="7.6"/>
  </joint>
  <link name="knee_link_4">
    <inertial>
      <origin xyz="0.0002 0.0209 0.0374" rpy="0 0 0"/>
      <mass value="1.528"/>
      <inertia ixx="0.0042" ixy="0" ixz="0" iyy="0.0033" iyz="0" izz="0.00226"/>
    </inertial>
    <collision>
      <origin xyz="0.0002 0.0209 0.0374" rpy="0 0 0"/>
      <geometry><sphere radius="0.066"/></geometry>
    </collision>
  </link>
  <joint name="ankle_yaw_4" type="revolute">
    <origin xyz="0 0.0735 0.059" rpy="1.5707963267949 0 0"/>
    <parent link="knee_link_4"/>
    <child link="ankle_yaw_link_4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="122" velocity="4.6"/>
  </joint>
  <link name="ankle_yaw_link_4">
    <inertial>
      <origin xyz="-0.0002 0.0108 -0.1644" rpy="0 0 0"/>
      <mass value="1.474"/>
      <inertia ixx="0.01352" ixy="0" ixz="0" iyy="0.01375" iyz="0" izz="0.00206"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.058" length="0.24"/></geometry>
    </collision>
  </link>
  <joint name="wheel_joint_4" type="continuous">
    <origin xyz="0 0 -0.2205" rpy="1.5707963267949 0 0"/>
    <parent link="ankle_yaw_link_4"/>
    <child link="wheel_4"/>
    <axis xyz="0 0 1"/>
    <limit effort="100" velocity="30"/>
  </joint>
  <link name="wheel_4">
    <inertial>
      <origin xyz="0 0 0.0016" rpy="0 0 0"/>
      <mass value="1.162"/>
      <inertia ixx="0.00416" ixy="0" ixz="0" iyy="0.00416" iyz="0" izz="0.0079"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.107" length="0.05"/></geometry>
    </collision>
  </link>
</robot>
