<?xml version="1.0"?>
<!-- An ANYmal-D-like quadruped for rwm (anymal_velocity), written for rwm from public facts:
     12 joints (HAA, HFE, KFE per leg LF, RF, LH, RH), 50 kg in total, base about 0.6 m above
     the ground when the legs are straight under the default pose (HAA 0, HFE +-0.4, KFE -+0.8).
     x forward, y left, z up. Masses: base 30 kg, per leg hip 2.0 + thigh 2.5 + shank 0.5 kg.
     Lengths: hips (HAA) at x +-0.30, y +-0.10; HFE 0.06 ahead/behind and 0.08 outside the HAA;
     thigh 0.30 m (HFE to KFE); shank 0.33 m (KFE to foot centre); foot sphere radius 0.03 m.
     Collision shapes: a box for the base, a capsule per thigh (covering the knee), a sphere
     per foot (on the shank link). Actuators: effort 80 N m, velocity 7.5 rad/s. -->
<robot name="anymal">
  <link name="base">
    <inertial>
      <mass value="30.0"/>
      <inertia ixx="0.2373" ixy="0" ixz="0" iyy="0.8373" iyz="0" izz="0.9125"/>
    </inertial>
    <visual><geometry><box size="0.55 0.25 0.18"/></geometry></visual>
    <collision><geometry><box size="0.55 0.25 0.18"/></geometry></collision>
  </link>
  <link name="LF_HIP">
    <inertial>
      <origin xyz="0.04 0.04 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/>
    </inertial>
  </link>
  <link name="LF_THIGH">
    <inertial>
      <origin xyz="0 0 -0.10"/>
      <mass value="2.5"/>
      <inertia ixx="0.019" ixy="0" ixz="0" iyy="0.019" iyz="0" izz="0.003"/>
    </inertial>
    <visual><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></visual>
    <collision><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></collision>
  </link>
  <link name="LF_SHANK">
    <inertial>
      <origin xyz="0 0 -0.12"/>
      <mass value="0.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.0005"/>
    </inertial>
    <visual><origin xyz="0 0 -0.165"/><geometry><cylinder radius="0.02" length="0.33"/></geometry></visual>
    <visual><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></visual>
    <collision><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></collision>
  </link>
  <joint name="LF_HAA" type="revolute">
    <origin xyz="0.30 0.10 0"/>
    <parent link="base"/><child link="LF_HIP"/><axis xyz="1 0 0"/>
    <limit lower="-0.72" upper="0.72" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="LF_HFE" type="revolute">
    <origin xyz="0.06 0.08 0"/>
    <parent link="LF_HIP"/><child link="LF_THIGH"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="LF_KFE" type="revolute">
    <origin xyz="0 0 -0.30"/>
    <parent link="LF_THIGH"/><child link="LF_SHANK"/><axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="0.1" effort="80.0" velocity="7.5"/>
  </joint>
  <link name="RF_HIP">
    <inertial>
      <origin xyz="0.04 -0.04 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/>
    </inertial>
  </link>
  <link name="RF_THIGH">
    <inertial>
      <origin xyz="0 0 -0.10"/>
      <mass value="2.5"/>
      <inertia ixx="0.019" ixy="0" ixz="0" iyy="0.019" iyz="0" izz="0.003"/>
    </inertial>
    <visual><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></visual>
    <collision><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></collision>
  </link>
  <link name="RF_SHANK">
    <inertial>
      <origin xyz="0 0 -0.12"/>
      <mass value="0.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.0005"/>
    </inertial>
    <visual><origin xyz="0 0 -0.165"/><geometry><cylinder radius="0.02" length="0.33"/></geometry></visual>
    <visual><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></visual>
    <collision><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></collision>
  </link>
  <joint name="RF_HAA" type="revolute">
    <origin xyz="0.30 -0.10 0"/>
    <parent link="base"/><child link="RF_HIP"/><axis xyz="1 0 0"/>
    <limit lower="-0.72" upper="0.72" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="RF_HFE" type="revolute">
    <origin xyz="0.06 -0.08 0"/>
    <parent link="RF_HIP"/><child link="RF_THIGH"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="RF_KFE" type="revolute">
    <origin xyz="0 0 -0.30"/>
    <parent link="RF_THIGH"/><child link="RF_SHANK"/><axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="0.1" effort="80.0" velocity="7.5"/>
  </joint>
  <link name="LH_HIP">
    <inertial>
      <origin xyz="-0.04 0.04 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/>
    </inertial>
  </link>
  <link name="LH_THIGH">
    <inertial>
      <origin xyz="0 0 -0.10"/>
      <mass value="2.5"/>
      <inertia ixx="0.019" ixy="0" ixz="0" iyy="0.019" iyz="0" izz="0.003"/>
    </inertial>
    <visual><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></visual>
    <collision><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></collision>
  </link>
  <link name="LH_SHANK">
    <inertial>
      <origin xyz="0 0 -0.12"/>
      <mass value="0.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.0005"/>
    </inertial>
    <visual><origin xyz="0 0 -0.165"/><geometry><cylinder radius="0.02" length="0.33"/></geometry></visual>
    <visual><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></visual>
    <collision><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></collision>
  </link>
  <joint name="LH_HAA" type="revolute">
    <origin xyz="-0.30 0.10 0"/>
    <parent link="base"/><child link="LH_HIP"/><axis xyz="1 0 0"/>
    <limit lower="-0.72" upper="0.72" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="LH_HFE" type="revolute">
    <origin xyz="-0.06 0.08 0"/>
    <parent link="LH_HIP"/><child link="LH_THIGH"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="LH_KFE" type="revolute">
    <origin xyz="0 0 -0.30"/>
    <parent link="LH_THIGH"/><child link="LH_SHANK"/><axis xyz="0 1 0"/>
    <limit lower="-0.1" upper="2.6" effort="80.0" velocity="7.5"/>
  </joint>
  <link name="RH_HIP">
    <inertial>
      <origin xyz="-0.04 -0.04 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/>
    </inertial>
  </link>
  <link name="RH_THIGH">
    <inertial>
      <origin xyz="0 0 -0.10"/>
      <mass value="2.5"/>
      <inertia ixx="0.019" ixy="0" ixz="0" iyy="0.019" iyz="0" izz="0.003"/>
    </inertial>
    <visual><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></visual>
    <collision><origin xyz="0 0 -0.15"/><geometry><capsule radius="0.05" length="0.20"/></geometry></collision>
  </link>
  <link name="RH_SHANK">
    <inertial>
      <origin xyz="0 0 -0.12"/>
      <mass value="0.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.0005"/>
    </inertial>
    <visual><origin xyz="0 0 -0.165"/><geometry><cylinder radius="0.02" length="0.33"/></geometry></visual>
    <visual><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></visual>
    <collision><origin xyz="0 0 -0.33"/><geometry><sphere radius="0.03"/></geometry></collision>
  </link>
  <joint name="RH_HAA" type="revolute">
    <origin xyz="-0.30 -0.10 0"/>
    <parent link="base"/><child link="RH_HIP"/><axis xyz="1 0 0"/>
    <limit lower="-0.72" upper="0.72" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="RH_HFE" type="revolute">
    <origin xyz="-0.06 -0.08 0"/>
    <parent link="RH_HIP"/><child link="RH_THIGH"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="80.0" velocity="7.5"/>
  </joint>
  <joint name="RH_KFE" type="revolute">
    <origin xyz="0 0 -0.30"/>
    <parent link="RH_THIGH"/><child link="RH_SHANK"/><axis xyz="0 1 0"/>
    <limit lower="-0.1" upper="2.6" effort="80.0" velocity="7.5"/>
  </joint>
</robot>
