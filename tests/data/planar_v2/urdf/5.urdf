<?xml version="1.0"?>
<robot name="reacher4_5">
  <link name="base"/>
  <link name="body_0">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.15944831696449163 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.31889663392898326"/></geometry>
    </collision>
  </link>
  <link name="body_1">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.07634834309038385 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.1526966861807677"/></geometry>
    </collision>
  </link>
  <link name="body_2">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.17947683835248301 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.35895367670496603"/></geometry>
    </collision>
  </link>
  <link name="body_3">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.13121918303736377 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.26243836607472754"/></geometry>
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
    <origin xyz="0.31889663392898326 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_0"/>
    <child link="body_1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <origin xyz="0.1526966861807677 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_1"/>
    <child link="body_2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <origin xyz="0.35895367670496603 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_2"/>
    <child link="body_3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="ee_4" type="fixed">
    <origin xyz="0.26243836607472754 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_3"/>
    <child link="ee_link_4"/>
  </joint>
</robot>
