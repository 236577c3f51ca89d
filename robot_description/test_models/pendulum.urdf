<?xml version="1.0"?>
<!-- Test model: planar inverted-pendulum limit. Massless wheels, a point-mass axle (no yaw inertia), a uniform box body 0.5 m deep (x) with its COM 0.5 m above the axle. Hand-derived constants in tests/test_model.py. -->
<robot name="pendulum_limit">
  <link name="axle_link">
    <inertial><origin xyz="0 0 0.1"/><mass value="2.0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="body_link">
    <inertial><origin xyz="0 0 0.5"/><mass value="20.0"/><inertia ixx="1.21666666667" ixy="0" ixz="0" iyy="1.48333333333" iyz="0" izz="0.566666666667"/></inertial>
    <collision><origin xyz="0 0 0.5"/><geometry><box size="0.5 0.3 0.8"/></geometry></collision>
  </link>
  <joint name="lean_joint" type="revolute">
    <parent link="axle_link"/><child link="body_link"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="0" velocity="10"/>
  </joint>
  <link name="w0_link">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.1" length="0.05"/></geometry></collision>
  </link>
  <joint name="w0_joint" type="continuous">
    <parent link="axle_link"/><child link="w0_link"/><origin xyz="0 0.2 0.1"/><axis xyz="0 1 0"/>
    <limit effort="10" velocity="100"/>
  </joint>
  <link name="w1_link">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.1" length="0.05"/></geometry></collision>
  </link>
  <joint name="w1_joint" type="continuous">
    <parent link="axle_link"/><child link="w1_link"/><origin xyz="0 0.1 0.1"/><axis xyz="0 1 0"/>
    <limit effort="10" velocity="100"/>
  </joint>
  <link name="w2_link">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.1" length="0.05"/></geometry></collision>
  </link>
  <joint name="w2_joint" type="continuous">
    <parent link="axle_link"/><child link="w2_link"/><origin xyz="0 -0.1 0.1"/><axis xyz="0 1 0"/>
    <limit effort="10" velocity="100"/>
  </joint>
  <link name="w3_link">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.1" length="0.05"/></geometry></collision>
  </link>
  <joint name="w3_joint" type="continuous">
    <parent link="axle_link"/><child link="w3_link"/><origin xyz="0 -0.2 0.1"/><axis xyz="0 1 0"/>
    <limit effort="10" velocity="100"/>
  </joint>
</robot>
