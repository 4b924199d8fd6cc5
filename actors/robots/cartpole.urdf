<?xml version="1.0"?>
<!-- A 1 kg cart on a 4 m rail 1.5 m above the ground, with a passive 1 m, 0.1 kg pole
     (rwm cartpole_swingup). The slider (x, m) is limited to [-2, 2] m and driven with at most
     20 N; the hinge (q = 0 hanging down, +q about +y) has no actuator. -->
<robot name="cartpole">
  <link name="rail">
    <inertial>
      <origin xyz="0 0 1.5"/>
      <mass value="10.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="16.1" iyz="0" izz="16.1"/>
    </inertial>
    <visual>
      <origin xyz="0 0 1.5"/>
      <geometry><box size="4.4 0.04 0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 1.5"/>
      <geometry><box size="4.4 0.04 0.04"/></geometry>
    </collision>
  </link>
  <link name="cart">
    <inertial>
      <mass value="1.0"/>
      <inertia ixx="0.00417" ixy="0" ixz="0" iyy="0.00833" iyz="0" izz="0.0108"/>
    </inertial>
    <visual><geometry><box size="0.3 0.2 0.1"/></geometry></visual>
    <collision><geometry><box size="0.3 0.2 0.1"/></geometry></collision>
  </link>
  <link name="pole">
    <inertial>
      <origin xyz="0 0 -0.5"/>
      <mass value="0.1"/>
      <inertia ixx="0.00834" ixy="0" ixz="0" iyy="0.00834" iyz="0" izz="0.00002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.5"/>
      <geometry><cylinder radius="0.02" length="1.0"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.5"/>
      <geometry><cylinder radius="0.02" length="1.0"/></geometry>
    </collision>
  </link>
  <joint name="slider" type="prismatic">
    <origin xyz="0 0 1.5"/>
    <parent link="rail"/>
    <child link="cart"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.0" upper="2.0" effort="20.0" velocity="10.0"/>
  </joint>
  <joint name="hinge" type="continuous">
    <origin xyz="0 0.15 0"/>
    <parent link="cart"/>
    <child link="pole"/>
    <axis xyz="0 1 0"/>
    <limit effort="0.0" velocity="30.0"/>
    <dynamics damping="0.0"/>
  </joint>
</robot>
