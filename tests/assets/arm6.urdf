<?xml version="1.0"?>
<!-- A UR5-class 6-DoF arm for the kinematics tests (our numbers); the same arm as arm6.xml. -->
<robot name="arm6">
  <link name="base_link"/>
  <link name="shoulder_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="shoulder_pan" type="revolute"><parent link="base_link"/><child link="shoulder_link"/><origin xyz="0.0 0.0 0.089159" rpy="0.0 0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-3.0" upper="3.0" effort="100" velocity="3"/></joint>
  <link name="upper_arm_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="shoulder_lift" type="revolute"><parent link="shoulder_link"/><child link="upper_arm_link"/><origin xyz="0.0 0.13585 0.0" rpy="0.0 1.5707963267948966 0.0"/><axis xyz="0.0 1.0 0.0"/><limit lower="-3.0" upper="3.0" effort="100" velocity="3"/></joint>
  <link name="forearm_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="elbow" type="revolute"><parent link="upper_arm_link"/><child link="forearm_link"/><origin xyz="0.0 -0.1197 0.425" rpy="0.0 0.0 0.0"/><axis xyz="0.0 1.0 0.0"/><limit lower="-3.0" upper="3.0" effort="100" velocity="3"/></joint>
  <link name="wrist_1_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="wrist_1" type="revolute"><parent link="forearm_link"/><child link="wrist_1_link"/><origin xyz="0.0 0.0 0.39225" rpy="0.0 1.5707963267948966 0.0"/><axis xyz="0.0 1.0 0.0"/><limit lower="-3.0" upper="3.0" effort="100" velocity="3"/></joint>
  <link name="wrist_2_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="wrist_2" type="revolute"><parent link="wrist_1_link"/><child link="wrist_2_link"/><origin xyz="0.0 0.093 0.0" rpy="0.0 0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-3.0" upper="3.0" effort="100" velocity="3"/></joint>
  <link name="wrist_3_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="wrist_3" type="revolute"><parent link="wrist_2_link"/><child link="wrist_3_link"/><origin xyz="0.0 0.0 0.09465" rpy="0.3 -0.2 0.1"/><axis xyz="0.0 1.0 0.0"/><limit lower="-3.0" upper="3.0" effort="100" velocity="3"/></joint>
  <link name="tool0">
  </link>
  <joint name="tool0_fixed" type="fixed"><parent link="wrist_3_link"/><child link="tool0"/><origin xyz="0.0 0.0823 0.0" rpy="-1.5707963267948966 0.0 0.0"/></joint>
  <link name="tool_tip">
  </link>
  <joint name="tool_tip_fixed" type="fixed"><parent link="tool0"/><child link="tool_tip"/><origin xyz="0.01 0.0 0.05" rpy="0.0 0.0 0.5"/></joint>
</robot>
