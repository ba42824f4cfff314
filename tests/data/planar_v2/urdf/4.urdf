<?xml version="1.0"?>
<robot name="reacher4_4">
  <link name="base"/>
  <link name="body_0">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.17237803311822986 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.3447560662364597"/></geometry>
    </collision>
  </link>
  <link name="body_1">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.050410775025522214 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.10082155005104443"/></geometry>
    </collision>
  </link>
  <link name="body_2">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.17861064148813544 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.35722128297627087"/></geometry>
    </collision>
  </link>
  <link name="body_3">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.05503783629581965 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.1100756725916393"/></geometry>
    </collision>
  </link>
  <link name="ee_link_4">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
  </link>
  <joint name="joint_0" type="continuous">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="base"/>
    <child link="body_0"/>
    <axis xyz="0 0 1"/>
    <limit effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="joint_1" type="revolute">
    <origin xyz="0.3447560662364597 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_0"/>
    <child link="body_1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <origin xyz="0.10082155005104443 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_1"/>
    <child link="body_2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <origin xyz="0.35722128297627087 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_2"/>
    <child link="body_3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="ee_4" type="fixed">
    <origin xyz="0.1100756725916393 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_3"/>
    <child link="ee_link_4"/>
  </joint>
</robot>
