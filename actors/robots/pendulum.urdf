<?xml version="1.0"?>
<!-- A 1 m, 1 kg pole on a fixed post, hinged 1.5 m above the ground (rwm pendulum_swingup).
     q = 0 is hanging straight down; +q turns about +y. m g l_com = 1 * 9.81 * 0.5 = 4.905 N m,
     and the actuator's effort limit is 2.0 N m (41% of it): it cannot lift the pole directly. -->
<robot name="pendulum">
  <link name="base">
    <inertial>
      <origin xyz="0 0 0.75"/>
      <mass value="5.0"/>
      <inertia ixx="0.94" ixy="0" ixz="0" iyy="0.94" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.75"/>
      <geometry><box size="0.1 0.1 1.5"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.75"/>
      <geometry><box size="0.1 0.1 1.5"/></geometry>
    </collision>
  </link>
  <link name="pole">
    <inertial>
      <origin xyz="0 0 -0.5"/>
      <mass value="1.0"/>
      <inertia ixx="0.0834" ixy="0" ixz="0" iyy="0.0834" iyz="0" izz="0.0002"/>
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
  <joint name="hinge" type="continuous">
    <origin xyz="0 0.1 1.5"/>
    <parent link="base"/>
    <child link="pole"/>
    <axis xyz="0 1 0"/>
    <limit effort="2.0" velocity="30.0"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>
</robot>
