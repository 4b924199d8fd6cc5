<?xml version="1.0"?>
<!-- A Franka-Panda-like 7-joint arm on a fixed base for rwm (arm_reach), written for rwm from
     the Panda's public kinematics and masses (no meshes: capsules and spheres).
     x forward, y left, z up; every joint frame is parallel to the base frame at q = 0, where
     the arm points straight up. Axes: 1 z, 2 y, 3 z, 4 -y, 5 z, 6 y, 7 z.
     Offsets (m): joint 1 0.333 above the base; joint 3 0.316 above joint 2; joint 4 0.0825
     ahead of joint 3; joint 5 0.0825 behind and 0.384 above joint 4; joint 7 0.088 ahead of
     joint 6; the tool centre point (link `hand`, fixed) 0.21 along the flange axis.
     Masses (kg): links 1-7 2.74, 2.74, 2.38, 2.43, 3.50, 1.47, 0.45, hand 0.73 (15.4 kg moving).
     Efforts as the Panda's: 87 N m (joints 1-4), 12 N m (5-7); velocities 2.175 / 2.61 rad/s.
     Inertias have a floor of 0.01 kg m^2 (0.005 on links 6, 7 and the hand) standing in for
     the reflected rotor inertia of the joint drives. -->
<robot name="arm7">
  <link name="base">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="4.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/>
    </inertial>
    <visual><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.09" length="0.10"/></geometry></visual>
    <collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.09" length="0.10"/></geometry></collision>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.08"/>
      <mass value="2.74"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.01"/>
    </inertial>
    <visual><origin xyz="0 0 -0.10"/><geometry><capsule radius="0.06" length="0.10"/></geometry></visual>
    <collision><origin xyz="0 0 -0.10"/><geometry><capsule radius="0.06" length="0.10"/></geometry></collision>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.10"/>
      <mass value="2.74"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.01"/>
    </inertial>
    <visual><origin xyz="0 0 0.12"/><geometry><capsule radius="0.06" length="0.12"/></geometry></visual>
    <collision><origin xyz="0 0 0.12"/><geometry><capsule radius="0.06" length="0.12"/></geometry></collision>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0.04 0 -0.03"/>
      <mass value="2.38"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.01"/>
    </inertial>
    <visual><origin xyz="0.0825 0 -0.03"/><geometry><sphere radius="0.06"/></geometry></visual>
    <collision><origin xyz="0.0825 0 -0.03"/><geometry><sphere radius="0.06"/></geometry></collision>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="-0.04 0 0.10"/>
      <mass value="2.43"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.01"/>
    </inertial>
    <visual><origin xyz="-0.04 0 0.16"/><geometry><capsule radius="0.055" length="0.16"/></geometry></visual>
    <collision><origin xyz="-0.04 0 0.16"/><geometry><capsule radius="0.055" length="0.16"/></geometry></collision>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0 0 -0.08"/>
      <mass value="3.5"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.01"/>
    </inertial>
    <visual><origin xyz="0 0 -0.10"/><geometry><capsule radius="0.05" length="0.10"/></geometry></visual>
    <collision><origin xyz="0 0 -0.10"/><geometry><capsule radius="0.05" length="0.10"/></geometry></collision>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0.04 0 0"/>
      <mass value="1.47"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
    <visual><origin xyz="0.06 0 0"/><geometry><sphere radius="0.05"/></geometry></visual>
    <collision><origin xyz="0.06 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <link name="link7">
    <inertial>
      <origin xyz="0 0 0.06"/>
      <mass value="0.45"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
    <visual><origin xyz="0 0 0.06"/><geometry><cylinder radius="0.04" length="0.06"/></geometry></visual>
    <collision><origin xyz="0 0 0.06"/><geometry><cylinder radius="0.04" length="0.06"/></geometry></collision>
  </link>
  <link name="hand">
    <inertial>
      <origin xyz="0 0 -0.05"/>
      <mass value="0.73"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
    <visual><origin xyz="0 0 -0.06"/><geometry><box size="0.06 0.20 0.06"/></geometry></visual>
    <collision><origin xyz="0 0 -0.06"/><geometry><box size="0.06 0.20 0.06"/></geometry></collision>
  </link>
  <joint name="arm_joint1" type="revolute">
    <origin xyz="0 0 0.333"/>
    <parent link="base"/><child link="link1"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="arm_joint2" type="revolute">
    <origin xyz="0 0 0"/>
    <parent link="link1"/><child link="link2"/><axis xyz="0 1 0"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.175"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="arm_joint3" type="revolute">
    <origin xyz="0 0 0.316"/>
    <parent link="link2"/><child link="link3"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="arm_joint4" type="revolute">
    <origin xyz="0.0825 0 0"/>
    <parent link="link3"/><child link="link4"/><axis xyz="0 -1 0"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.175"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="arm_joint5" type="revolute">
    <origin xyz="-0.0825 0 0.384"/>
    <parent link="link4"/><child link="link5"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="arm_joint6" type="revolute">
    <origin xyz="0 0 0"/>
    <parent link="link5"/><child link="link6"/><axis xyz="0 1 0"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.61"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="arm_joint7" type="revolute">
    <origin xyz="0.088 0 0"/>
    <parent link="link6"/><child link="link7"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="hand_joint" type="fixed">
    <origin xyz="0 0 0.21"/>
    <parent link="link7"/><child link="hand"/>
  </joint>
</robot>
