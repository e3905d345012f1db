<?xml version="1.0"?>
<!-- Fixed-base test arm: no base joints, a default axis (1 0 0), a continuous joint
     without <limit>, a joint outside every group. Arbitrary numbers for the tests. -->
<robot name="test_fixed_arm">
  <link name="base_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_1_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_2_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_3_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_tool_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="wrist_roll_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <joint name="arm_left_1_joint" type="revolute">
    <parent link="base_link"/>
    <child link="arm_left_1_link"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="arm_left_2_joint" type="prismatic">
    <parent link="arm_left_1_link"/>
    <child link="arm_left_2_link"/>
    <origin xyz="0.1 0 0.05" rpy="0.4 -0.2 0.1"/>
    <axis xyz="0 1 1"/>
    <limit lower="-0.2" upper="0.3" effort="10" velocity="0.5"/>
  </joint>
  <joint name="arm_left_3_joint" type="continuous">
    <parent link="arm_left_2_link"/>
    <child link="arm_left_3_link"/>
    <origin xyz="0 0.2 0" rpy="1.0 0.5 -0.5"/>
  </joint>
  <joint name="arm_left_tool_joint" type="fixed">
    <parent link="arm_left_3_link"/>
    <child link="arm_left_tool_link"/>
    <origin xyz="0.05 0 0.1" rpy="0 1.5707963267948966 0"/>
  </joint>
  <joint name="wrist_roll" type="continuous">
    <parent link="arm_left_tool_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0 0 0.02" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
</robot>
