<?xml version="1.0"?>
<!-- Test robot for control/tests: every supported joint type, non-trivial rpy and
     un-normalised axes, file order different from chain order. Generated for the tests; numbers
     are arbitrary (loosely TIAGo++-like), not a real robot. -->
<robot name="test_mobile_dual_arm">
  <link name="world"></link>
  <link name="base_x_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="base_y_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="base_footprint"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="base_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="torso_fixed_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="torso_lift_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="torso_yaw_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_1_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_2_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_3_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_4_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_5_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_6_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_tool_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_tcp_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_mount_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_shoulder_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_elbow_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_left_wrist_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="gripper_left_left_finger_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="gripper_left_right_finger_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_1_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_2_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_3_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_4_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_5_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_6_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_tool_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_tcp_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_mount_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_shoulder_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_elbow_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="arm_right_wrist_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="gripper_right_left_finger_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="gripper_right_right_finger_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="head_1_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="head_2_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="xtion_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="xtion_optical_frame"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="conveyor_link"><inertial><origin xyz="0.01 -0.02 0.03" rpy="0.1 0.2 0.3"/><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <joint name="base_x" type="prismatic">
    <parent link="world"/>
    <child link="base_x_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1000" upper="1000" effort="1000" velocity="1"/>
  </joint>
  <joint name="base_y" type="prismatic">
    <parent link="base_x_link"/>
    <child link="base_y_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1000" upper="1000" effort="1000" velocity="1"/>
  </joint>
  <joint name="base_yaw" type="continuous">
    <parent link="base_y_link"/>
    <child link="base_footprint"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="base_footprint_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0.1 0 0.2" rpy="0 0 0"/>
  </joint>
  <joint name="torso_fixed_joint" type="fixed">
    <parent link="base_link"/>
    <child link="torso_fixed_link"/>
    <origin xyz="-0.06 0 0.19" rpy="0 0 0.1"/>
  </joint>
  <joint name="torso_yaw_joint" type="revolute">
    <parent link="torso_lift_link"/>
    <child link="torso_yaw_link"/>
    <origin xyz="0.02 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.57" upper="1.57" effort="100" velocity="0.5"/>
  </joint>
  <joint name="torso_lift_joint" type="prismatic">
    <parent link="torso_fixed_link"/>
    <child link="torso_lift_link"/>
    <origin xyz="0 0 0.6" rpy="0.05 -0.03 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.35" effort="2000" velocity="0.07"/>
  </joint>
  <joint name="arm_left_1_joint" type="revolute">
    <parent link="torso_yaw_link"/>
    <child link="arm_left_1_link"/>
    <origin xyz="0.025 0.19 -0.17" rpy="3.141592654 0 1.570796327"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_left_2_joint" type="revolute">
    <parent link="arm_left_1_link"/>
    <child link="arm_left_2_link"/>
    <origin xyz="0.125 -0.0195 -0.031" rpy="0.3 -0.7 1.2"/>
    <axis xyz="1 1 0"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_left_3_joint" type="continuous">
    <parent link="arm_left_2_link"/>
    <child link="arm_left_3_link"/>
    <origin xyz="0.09 0 -0.0015" rpy="-1.570796327 1.570796327 1.570796327"/>
    <axis xyz="0 1 0"/>
    <limit effort="20" velocity="2.3"/>
  </joint>
  <joint name="arm_left_4_joint" type="prismatic">
    <parent link="arm_left_3_link"/>
    <child link="arm_left_4_link"/>
    <origin xyz="-0.02 -0.027 -0.222" rpy="0.2 0.1 -0.4"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.05" upper="0.05" effort="40" velocity="0.2"/>
  </joint>
  <joint name="arm_left_5_joint" type="revolute">
    <parent link="arm_left_4_link"/>
    <child link="arm_left_5_link"/>
    <origin xyz="-0.16 0.02 0.027" rpy="1.570796327 -1.570796327 -1.570796327"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_left_6_joint" type="revolute">
    <parent link="arm_left_5_link"/>
    <child link="arm_left_6_link"/>
    <origin xyz="0 0 0.15" rpy="0 -1.570796327 -1.570796327"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_left_tool_joint" type="fixed">
    <parent link="arm_left_6_link"/>
    <child link="arm_left_tool_link"/>
    <origin xyz="0 0 0.046" rpy="1.570796327 -1.570796327 3.141592654"/>
  </joint>
  <joint name="arm_left_tcp_joint" type="fixed">
    <parent link="arm_left_tool_link"/>
    <child link="arm_left_tcp_link"/>
    <origin xyz="0.01 0 0.15" rpy="0 0 0.3"/>
  </joint>
  <joint name="arm_left_mount_joint" type="fixed">
    <parent link="torso_yaw_link"/>
    <child link="arm_left_mount_link"/>
    <origin xyz="0.025 0.19 -0.17" rpy="0 0 0"/>
  </joint>
  <joint name="arm_left_shoulder_joint" type="fixed">
    <parent link="arm_left_2_link"/>
    <child link="arm_left_shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="arm_left_elbow_joint" type="fixed">
    <parent link="arm_left_3_link"/>
    <child link="arm_left_elbow_link"/>
    <origin xyz="-0.02 -0.027 -0.222" rpy="0 0 0"/>
  </joint>
  <joint name="arm_left_wrist_joint" type="fixed">
    <parent link="arm_left_5_link"/>
    <child link="arm_left_wrist_link"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
  </joint>
  <joint name="gripper_left_left_finger_joint" type="prismatic">
    <parent link="arm_left_tool_link"/>
    <child link="gripper_left_left_finger_link"/>
    <origin xyz="0 0.01 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="0.05"/>
  </joint>
  <joint name="gripper_left_right_finger_joint" type="prismatic">
    <parent link="arm_left_tool_link"/>
    <child link="gripper_left_right_finger_link"/>
    <origin xyz="0 -0.01 0.1" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="0.05"/>
  </joint>
  <joint name="arm_right_2_joint" type="revolute">
    <parent link="arm_right_1_link"/>
    <child link="arm_right_2_link"/>
    <origin xyz="0.125 -0.0195 0.031" rpy="0.3 -0.7 1.2"/>
    <axis xyz="1 1 0"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_right_1_joint" type="revolute">
    <parent link="torso_yaw_link"/>
    <child link="arm_right_1_link"/>
    <origin xyz="0.025 -0.19 -0.17" rpy="0 0 -1.570796327"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_right_3_joint" type="continuous">
    <parent link="arm_right_2_link"/>
    <child link="arm_right_3_link"/>
    <origin xyz="0.09 0 -0.0015" rpy="-1.570796327 1.570796327 1.570796327"/>
    <axis xyz="0 1 0"/>
    <limit effort="20" velocity="2.3"/>
  </joint>
  <joint name="arm_right_4_joint" type="prismatic">
    <parent link="arm_right_3_link"/>
    <child link="arm_right_4_link"/>
    <origin xyz="-0.02 -0.027 0.222" rpy="0.2 0.1 -0.4"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.05" upper="0.05" effort="40" velocity="0.2"/>
  </joint>
  <joint name="arm_right_5_joint" type="revolute">
    <parent link="arm_right_4_link"/>
    <child link="arm_right_5_link"/>
    <origin xyz="0.16 0.02 0.027" rpy="1.570796327 -1.570796327 -1.570796327"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_right_6_joint" type="revolute">
    <parent link="arm_right_5_link"/>
    <child link="arm_right_6_link"/>
    <origin xyz="0 0 -0.15" rpy="0 -1.570796327 -1.570796327"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="40" velocity="1.9"/>
  </joint>
  <joint name="arm_right_tool_joint" type="fixed">
    <parent link="arm_right_6_link"/>
    <child link="arm_right_tool_link"/>
    <origin xyz="0 0 -0.046" rpy="1.570796327 1.570796327 3.141592654"/>
  </joint>
  <joint name="arm_right_tcp_joint" type="fixed">
    <parent link="arm_right_tool_link"/>
    <child link="arm_right_tcp_link"/>
    <origin xyz="0.01 0 0.15" rpy="0 0 0.3"/>
  </joint>
  <joint name="arm_right_mount_joint" type="fixed">
    <parent link="torso_yaw_link"/>
    <child link="arm_right_mount_link"/>
    <origin xyz="0.025 -0.19 -0.17" rpy="0 0 0"/>
  </joint>
  <joint name="arm_right_shoulder_joint" type="fixed">
    <parent link="arm_right_2_link"/>
    <child link="arm_right_shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="arm_right_elbow_joint" type="fixed">
    <parent link="arm_right_3_link"/>
    <child link="arm_right_elbow_link"/>
    <origin xyz="-0.02 -0.027 0.222" rpy="0 0 0"/>
  </joint>
  <joint name="arm_right_wrist_joint" type="fixed">
    <parent link="arm_right_5_link"/>
    <child link="arm_right_wrist_link"/>
    <origin xyz="0 0 -0.15" rpy="0 0 0"/>
  </joint>
  <joint name="gripper_right_left_finger_joint" type="prismatic">
    <parent link="arm_right_tool_link"/>
    <child link="gripper_right_left_finger_link"/>
    <origin xyz="0 0.01 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="0.05"/>
  </joint>
  <joint name="gripper_right_right_finger_joint" type="prismatic">
    <parent link="arm_right_tool_link"/>
    <child link="gripper_right_right_finger_link"/>
    <origin xyz="0 -0.01 0.1" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="0.05"/>
  </joint>
  <joint name="head_2_joint" type="revolute">
    <parent link="head_1_link"/>
    <child link="head_2_link"/>
    <origin xyz="0.005 0 0.098" rpy="1.570796327 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.0" upper="0.78" effort="2.7" velocity="3"/>
  </joint>
  <joint name="head_1_joint" type="revolute">
    <parent link="torso_yaw_link"/>
    <child link="head_1_link"/>
    <origin xyz="0.182 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.3" upper="1.3" effort="5" velocity="3"/>
  </joint>
  <joint name="xtion_joint" type="fixed">
    <parent link="head_2_link"/>
    <child link="xtion_link"/>
    <origin xyz="0.0908 0.08 0" rpy="-1.570796327 0 0"/>
  </joint>
  <joint name="xtion_optical_joint" type="fixed">
    <parent link="xtion_link"/>
    <child link="xtion_optical_frame"/>
    <origin xyz="0 0.022 0" rpy="-1.570796327 0 -1.570796327"/>
  </joint>
  <joint name="conveyor_joint" type="continuous">
    <parent link="base_link"/>
    <child link="conveyor_link"/>
    <origin xyz="0.3 -0.1 0.05" rpy="0.2 0.1 0"/>
    <axis xyz="0 0.6 0.8"/>
  </joint>
</robot>
