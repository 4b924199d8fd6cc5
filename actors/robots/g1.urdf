<?xml version="1.0"?>
<!-- A Unitree-G1-like humanoid for rwm (g1_velocity), written for rwm from public figures of
     the G1 (29 degrees of freedom, about 35 kg, about 1.32 m tall); primitive collision shapes.
     x forward, y left, z up; every joint frame is parallel to the pelvis frame at q = 0.
     Joints (29): per leg hip pitch (y), hip roll (x), hip yaw (z), knee (y), ankle pitch (y),
     ankle roll (x); waist yaw (z), roll (x), pitch (y); per arm shoulder pitch (y), shoulder
     roll (x), shoulder yaw (z), elbow (y), wrist roll (x), wrist pitch (y), wrist yaw (z).
     Masses (kg): pelvis 3.8; per leg 1.35 + 1.52 + 1.70 (thigh) + 1.99 (shank) + 0.07 + 0.61
     (foot); waist 0.21 + 0.09; torso 7.8 (with head); per arm 0.72 + 0.64 + 0.73 (upper arm) +
     0.60 (forearm) + 0.09 + 0.48 + 0.42 (hand): 34.0 kg in all.
     Lengths: hips 0.13 m apart (pitch axes at y +-0.0645, 0.10 m below the pelvis origin),
     thigh 0.33 m (hip pitch to knee), shank 0.30 m, ankle to sole 0.058 m: the pelvis origin is
     0.79 m above the ground with straight legs and about 0.76 m in the default pose (hip pitch
     -0.2, knee 0.42, ankle pitch -0.23 rad); the head top is at about 1.31 m.
     Inertias are those of the primitive shapes, with a floor of 0.01 kg m^2 on the ankle
     links and 0.002 kg m^2 on the wrist links: it stands in for the actuators' reflected
     rotor inertia (Isaac Lab models it as joint armature), and it keeps the explicit PD of
     the small distal links stable at 200 Hz.
     Effort limits (N m) as published: hip pitch / yaw 88, hip roll / knee 139, ankles 50,
     waist yaw 88, waist roll / pitch 50, shoulders / elbow / wrist roll 25, wrist pitch /
     yaw 5. -->
<robot name="g1">
  <link name="pelvis">
    <inertial>
      <origin xyz="0 0 -0.02"/>
      <mass value="3.81"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.02"/>
    </inertial>
    <visual><origin xyz="0 0 -0.02"/><geometry><box size="0.12 0.22 0.12"/></geometry></visual>
    <collision><origin xyz="0 0 -0.02"/><geometry><box size="0.12 0.22 0.12"/></geometry></collision>
  </link>
  <link name="left_hip_pitch_link">
    <inertial>
      <origin xyz="0 0.03 -0.01"/>
      <mass value="1.35"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="left_hip_roll_link">
    <inertial>
      <origin xyz="0 0 -0.06"/>
      <mass value="1.52"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="left_hip_yaw_link">
    <inertial>
      <origin xyz="0 0 -0.09"/>
      <mass value="1.7"/>
      <inertia ixx="0.008" ixy="0" ixz="0" iyy="0.008" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0 0 -0.09"/><geometry><capsule radius="0.05" length="0.10"/></geometry></visual>
    <collision><origin xyz="0 0 -0.09"/><geometry><capsule radius="0.05" length="0.10"/></geometry></collision>
  </link>
  <link name="left_knee_link">
    <inertial>
      <origin xyz="0 0 -0.12"/>
      <mass value="1.99"/>
      <inertia ixx="0.014" ixy="0" ixz="0" iyy="0.014" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0 0 -0.14"/><geometry><capsule radius="0.035" length="0.14"/></geometry></visual>
    <collision><origin xyz="0 0 -0.14"/><geometry><capsule radius="0.035" length="0.14"/></geometry></collision>
  </link>
  <link name="left_ankle_pitch_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.074"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <link name="left_ankle_roll_link">
    <inertial>
      <origin xyz="0.035 0 -0.025"/>
      <mass value="0.608"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
    <visual><origin xyz="0.035 0 -0.025"/><geometry><box size="0.20 0.07 0.03"/></geometry></visual>
    <collision><origin xyz="0.035 0 -0.025"/><geometry><box size="0.20 0.07 0.03"/></geometry></collision>
  </link>
  <joint name="left_hip_pitch_joint" type="revolute">
    <origin xyz="0 0.0645 -0.1027"/>
    <parent link="pelvis"/><child link="left_hip_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-2.53" upper="2.88" effort="88" velocity="32"/>
  </joint>
  <joint name="left_hip_roll_joint" type="revolute">
    <origin xyz="0 0.052 -0.0305"/>
    <parent link="left_hip_pitch_link"/><child link="left_hip_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-0.52" upper="2.97" effort="139" velocity="20"/>
  </joint>
  <joint name="left_hip_yaw_joint" type="revolute">
    <origin xyz="0 0 -0.124"/>
    <parent link="left_hip_roll_link"/><child link="left_hip_yaw_link"/><axis xyz="0 0 1"/>
    <limit lower="-2.75" upper="2.75" effort="88" velocity="32"/>
  </joint>
  <joint name="left_knee_joint" type="revolute">
    <origin xyz="0 0 -0.177"/>
    <parent link="left_hip_yaw_link"/><child link="left_knee_link"/><axis xyz="0 1 0"/>
    <limit lower="-0.087" upper="2.88" effort="139" velocity="20"/>
  </joint>
  <joint name="left_ankle_pitch_joint" type="revolute">
    <origin xyz="0 0 -0.30"/>
    <parent link="left_knee_link"/><child link="left_ankle_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-0.87" upper="0.52" effort="50" velocity="37"/>
  </joint>
  <joint name="left_ankle_roll_joint" type="revolute">
    <origin xyz="0 0 -0.0176"/>
    <parent link="left_ankle_pitch_link"/><child link="left_ankle_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-0.26" upper="0.26" effort="50" velocity="37"/>
  </joint>
  <link name="right_hip_pitch_link">
    <inertial>
      <origin xyz="0 -0.03 -0.01"/>
      <mass value="1.35"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="right_hip_roll_link">
    <inertial>
      <origin xyz="0 0 -0.06"/>
      <mass value="1.52"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="right_hip_yaw_link">
    <inertial>
      <origin xyz="0 0 -0.09"/>
      <mass value="1.7"/>
      <inertia ixx="0.008" ixy="0" ixz="0" iyy="0.008" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0 0 -0.09"/><geometry><capsule radius="0.05" length="0.10"/></geometry></visual>
    <collision><origin xyz="0 0 -0.09"/><geometry><capsule radius="0.05" length="0.10"/></geometry></collision>
  </link>
  <link name="right_knee_link">
    <inertial>
      <origin xyz="0 0 -0.12"/>
      <mass value="1.99"/>
      <inertia ixx="0.014" ixy="0" ixz="0" iyy="0.014" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0 0 -0.14"/><geometry><capsule radius="0.035" length="0.14"/></geometry></visual>
    <collision><origin xyz="0 0 -0.14"/><geometry><capsule radius="0.035" length="0.14"/></geometry></collision>
  </link>
  <link name="right_ankle_pitch_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.074"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <link name="right_ankle_roll_link">
    <inertial>
      <origin xyz="0.035 0 -0.025"/>
      <mass value="0.608"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
    <visual><origin xyz="0.035 0 -0.025"/><geometry><box size="0.20 0.07 0.03"/></geometry></visual>
    <collision><origin xyz="0.035 0 -0.025"/><geometry><box size="0.20 0.07 0.03"/></geometry></collision>
  </link>
  <joint name="right_hip_pitch_joint" type="revolute">
    <origin xyz="0 -0.0645 -0.1027"/>
    <parent link="pelvis"/><child link="right_hip_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-2.53" upper="2.88" effort="88" velocity="32"/>
  </joint>
  <joint name="right_hip_roll_joint" type="revolute">
    <origin xyz="0 -0.052 -0.0305"/>
    <parent link="right_hip_pitch_link"/><child link="right_hip_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-2.97" upper="0.52" effort="139" velocity="20"/>
  </joint>
  <joint name="right_hip_yaw_joint" type="revolute">
    <origin xyz="0 0 -0.124"/>
    <parent link="right_hip_roll_link"/><child link="right_hip_yaw_link"/><axis xyz="0 0 1"/>
    <limit lower="-2.75" upper="2.75" effort="88" velocity="32"/>
  </joint>
  <joint name="right_knee_joint" type="revolute">
    <origin xyz="0 0 -0.177"/>
    <parent link="right_hip_yaw_link"/><child link="right_knee_link"/><axis xyz="0 1 0"/>
    <limit lower="-0.087" upper="2.88" effort="139" velocity="20"/>
  </joint>
  <joint name="right_ankle_pitch_joint" type="revolute">
    <origin xyz="0 0 -0.30"/>
    <parent link="right_knee_link"/><child link="right_ankle_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-0.87" upper="0.52" effort="50" velocity="37"/>
  </joint>
  <joint name="right_ankle_roll_joint" type="revolute">
    <origin xyz="0 0 -0.0176"/>
    <parent link="right_ankle_pitch_link"/><child link="right_ankle_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-0.26" upper="0.26" effort="50" velocity="37"/>
  </joint>
  <link name="waist_yaw_link">
    <inertial>
      <origin xyz="0 0 0.01"/>
      <mass value="0.214"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="waist_roll_link">
    <inertial>
      <origin xyz="0 0 0.01"/>
      <mass value="0.086"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="torso_link">
    <inertial>
      <origin xyz="0 0 0.20"/>
      <mass value="7.82"/>
      <inertia ixx="0.12" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.05"/>
    </inertial>
    <visual><origin xyz="0 0 0.18"/><geometry><box size="0.14 0.22 0.30"/></geometry></visual>
    <collision><origin xyz="0 0 0.18"/><geometry><box size="0.14 0.22 0.30"/></geometry></collision>
    <visual><origin xyz="0 0 0.43"/><geometry><sphere radius="0.07"/></geometry></visual>
    <collision><origin xyz="0 0 0.43"/><geometry><sphere radius="0.07"/></geometry></collision>
  </link>
  <joint name="waist_yaw_joint" type="revolute">
    <origin xyz="0 0 0"/>
    <parent link="pelvis"/><child link="waist_yaw_link"/><axis xyz="0 0 1"/>
    <limit lower="-2.62" upper="2.62" effort="88" velocity="32"/>
  </joint>
  <joint name="waist_roll_joint" type="revolute">
    <origin xyz="-0.004 0 0.035"/>
    <parent link="waist_yaw_link"/><child link="waist_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-0.52" upper="0.52" effort="50" velocity="37"/>
  </joint>
  <joint name="waist_pitch_joint" type="revolute">
    <origin xyz="0 0 0.019"/>
    <parent link="waist_roll_link"/><child link="torso_link"/><axis xyz="0 1 0"/>
    <limit lower="-0.52" upper="0.52" effort="50" velocity="37"/>
  </joint>
  <link name="left_shoulder_pitch_link">
    <inertial>
      <origin xyz="0 0.02 0"/>
      <mass value="0.718"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="left_shoulder_roll_link">
    <inertial>
      <origin xyz="0 0 -0.03"/>
      <mass value="0.643"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="left_shoulder_yaw_link">
    <inertial>
      <origin xyz="0 0 -0.04"/>
      <mass value="0.734"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/>
    </inertial>
    <visual><origin xyz="0 0 -0.04"/><geometry><capsule radius="0.035" length="0.08"/></geometry></visual>
    <collision><origin xyz="0 0 -0.04"/><geometry><capsule radius="0.035" length="0.08"/></geometry></collision>
  </link>
  <link name="left_elbow_link">
    <inertial>
      <origin xyz="0.05 0 0"/>
      <mass value="0.601"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0.05 0 -0.005" rpy="0 1.5708 0"/><geometry><capsule radius="0.03" length="0.06"/></geometry></visual>
    <collision><origin xyz="0.05 0 -0.005" rpy="0 1.5708 0"/><geometry><capsule radius="0.03" length="0.06"/></geometry></collision>
  </link>
  <link name="left_wrist_roll_link">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.085"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="left_wrist_pitch_link">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.484"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="left_wrist_yaw_link">
    <inertial>
      <origin xyz="0.05 0 0"/>
      <mass value="0.424"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0.05 0 0"/><geometry><sphere radius="0.035"/></geometry></visual>
    <collision><origin xyz="0.05 0 0"/><geometry><sphere radius="0.035"/></geometry></collision>
  </link>
  <joint name="left_shoulder_pitch_joint" type="revolute">
    <origin xyz="0.004 0.1 0.238"/>
    <parent link="torso_link"/><child link="left_shoulder_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-3.09" upper="2.67" effort="25" velocity="37"/>
  </joint>
  <joint name="left_shoulder_roll_joint" type="revolute">
    <origin xyz="0 0.038 -0.014"/>
    <parent link="left_shoulder_pitch_link"/><child link="left_shoulder_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-1.59" upper="2.25" effort="25" velocity="37"/>
  </joint>
  <joint name="left_shoulder_yaw_joint" type="revolute">
    <origin xyz="0 0.006 -0.103"/>
    <parent link="left_shoulder_roll_link"/><child link="left_shoulder_yaw_link"/><axis xyz="0 0 1"/>
    <limit lower="-2.62" upper="2.62" effort="25" velocity="37"/>
  </joint>
  <joint name="left_elbow_joint" type="revolute">
    <origin xyz="0.016 0 -0.081"/>
    <parent link="left_shoulder_yaw_link"/><child link="left_elbow_link"/><axis xyz="0 1 0"/>
    <limit lower="-1.05" upper="2.09" effort="25" velocity="37"/>
  </joint>
  <joint name="left_wrist_roll_joint" type="revolute">
    <origin xyz="0.10 0.002 -0.01"/>
    <parent link="left_elbow_link"/><child link="left_wrist_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-1.97" upper="1.97" effort="25" velocity="37"/>
  </joint>
  <joint name="left_wrist_pitch_joint" type="revolute">
    <origin xyz="0.038 0 0"/>
    <parent link="left_wrist_roll_link"/><child link="left_wrist_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-1.61" upper="1.61" effort="5" velocity="22"/>
  </joint>
  <joint name="left_wrist_yaw_joint" type="revolute">
    <origin xyz="0.046 0 0"/>
    <parent link="left_wrist_pitch_link"/><child link="left_wrist_yaw_link"/><axis xyz="0 0 1"/>
    <limit lower="-1.61" upper="1.61" effort="5" velocity="22"/>
  </joint>
  <link name="right_shoulder_pitch_link">
    <inertial>
      <origin xyz="0 -0.02 0"/>
      <mass value="0.718"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="right_shoulder_roll_link">
    <inertial>
      <origin xyz="0 0 -0.03"/>
      <mass value="0.643"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="right_shoulder_yaw_link">
    <inertial>
      <origin xyz="0 0 -0.04"/>
      <mass value="0.734"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/>
    </inertial>
    <visual><origin xyz="0 0 -0.04"/><geometry><capsule radius="0.035" length="0.08"/></geometry></visual>
    <collision><origin xyz="0 0 -0.04"/><geometry><capsule radius="0.035" length="0.08"/></geometry></collision>
  </link>
  <link name="right_elbow_link">
    <inertial>
      <origin xyz="0.05 0 0"/>
      <mass value="0.601"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0.05 0 -0.005" rpy="0 1.5708 0"/><geometry><capsule radius="0.03" length="0.06"/></geometry></visual>
    <collision><origin xyz="0.05 0 -0.005" rpy="0 1.5708 0"/><geometry><capsule radius="0.03" length="0.06"/></geometry></collision>
  </link>
  <link name="right_wrist_roll_link">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.085"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="right_wrist_pitch_link">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.484"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="right_wrist_yaw_link">
    <inertial>
      <origin xyz="0.05 0 0"/>
      <mass value="0.424"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual><origin xyz="0.05 0 0"/><geometry><sphere radius="0.035"/></geometry></visual>
    <collision><origin xyz="0.05 0 0"/><geometry><sphere radius="0.035"/></geometry></collision>
  </link>
  <joint name="right_shoulder_pitch_joint" type="revolute">
    <origin xyz="0.004 -0.1 0.238"/>
    <parent link="torso_link"/><child link="right_shoulder_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-3.09" upper="2.67" effort="25" velocity="37"/>
  </joint>
  <joint name="right_shoulder_roll_joint" type="revolute">
    <origin xyz="0 -0.038 -0.014"/>
    <parent link="right_shoulder_pitch_link"/><child link="right_shoulder_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-2.25" upper="1.59" effort="25" velocity="37"/>
  </joint>
  <joint name="right_shoulder_yaw_joint" type="revolute">
    <origin xyz="0 -0.006 -0.103"/>
    <parent link="right_shoulder_roll_link"/><child link="right_shoulder_yaw_link"/><axis xyz="0 0 1"/>
    <limit lower="-2.62" upper="2.62" effort="25" velocity="37"/>
  </joint>
  <joint name="right_elbow_joint" type="revolute">
    <origin xyz="0.016 0 -0.081"/>
    <parent link="right_shoulder_yaw_link"/><child link="right_elbow_link"/><axis xyz="0 1 0"/>
    <limit lower="-1.05" upper="2.09" effort="25" velocity="37"/>
  </joint>
  <joint name="right_wrist_roll_joint" type="revolute">
    <origin xyz="0.10 -0.002 -0.01"/>
    <parent link="right_elbow_link"/><child link="right_wrist_roll_link"/><axis xyz="1 0 0"/>
    <limit lower="-1.97" upper="1.97" effort="25" velocity="37"/>
  </joint>
  <joint name="right_wrist_pitch_joint" type="revolute">
    <origin xyz="0.038 0 0"/>
    <parent link="right_wrist_roll_link"/><child link="right_wrist_pitch_link"/><axis xyz="0 1 0"/>
    <limit lower="-1.61" upper="1.61" effort="5" velocity="22"/>
  </joint>
  <joint name="right_wrist_yaw_joint" type="revolute">
    <origin xyz="0.046 0 0"/>
    <parent link="right_wrist_pitch_link"/><child link="right_wrist_yaw_link"/><axis xyz="0 0 1"/>
    <limit lower="-1.61" upper="1.61" effort="5" velocity="22"/>
  </joint>
</robot>
