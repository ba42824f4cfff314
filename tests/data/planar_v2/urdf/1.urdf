<?xml version="1.0"?>
<robot name="reacher2_1">
  <link name="base"/>
  <link name="body_0">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.056146028590429206 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.11229205718085841"/></geometry>
    </collision>
  </link>
  <link name="body_1">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision>
      <origin xyz="0.052479145329279366 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/>
      <geometry><capsule radius="0.01" length="0.10495829065855873"/></geometry>
    </collision>
  </link>
  <link name="ee_link_2">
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
    <origin xyz="0.11229205718085841 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_0"/>
    <child link="body_1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="10.0" velocity="10.0"/>
  </joint>
  <joint name="ee_2" type="fixed">
    <origin xyz="0.10495829065855873 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="body_1"/>
    <child link="ee_link_2"/>
  </joint>
</robot>
