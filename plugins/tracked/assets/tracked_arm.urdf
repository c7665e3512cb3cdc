<?xml version="1.0"?>
<robot name="tracked_arm">
  <link name="arm_base"/>
  <link name="shoulder">
    <inertial><origin xyz="0.0 0.0 0.175"/><mass value="52.5"/><inertia ixx="0.7879375" ixy="0" ixz="0" iyy="0.7879375" iyz="0" izz="0.504"/></inertial>
  </link>
  <joint name="shoulder_yaw" type="revolute"><parent link="arm_base"/><child link="shoulder"/><origin xyz="0.0 0.0 0.0" rpy="0 0 0"/><axis xyz="0.0 0.0 1.0"/><limit lower="-2.0" upper="2.0" effort="1500.0" velocity="3"/></joint>
  <link name="biceps">
    <inertial><origin xyz="0.45 0.0 0.0"/><mass value="15.0"/><inertia ixx="0.036" ixy="0" ixz="0" iyy="1.0305" iyz="0" izz="1.0305"/></inertial>
  </link>
  <joint name="shoulder_pitch" type="revolute"><parent link="shoulder"/><child link="biceps"/><origin xyz="0.0 0.0 0.35" rpy="0 0 0"/><axis xyz="0.0 -1.0 0.0"/><limit lower="-1.3" upper="1.4" effort="2500.0" velocity="3"/></joint>
  <link name="elbow">
    <inertial><origin xyz="0.6 0.0 0.0"/><mass value="13.5"/><inertia ixx="0.022500000000000006" ixy="0" ixz="0" iyy="1.6312499999999999" iyz="0" izz="1.6312499999999999"/></inertial>
  </link>
  <joint name="elbow_pitch" type="revolute"><parent link="biceps"/><child link="elbow"/><origin xyz="0.9 0.0 0.0" rpy="0 0 0"/><axis xyz="0.0 -1.0 0.0"/><limit lower="-2.4" upper="0.4" effort="1200.0" velocity="3"/></joint>
  <link name="wrist">
    <inertial><origin xyz="0.1 0.0 0.0"/><mass value="3.0"/><inertia ixx="0.00405" ixy="0" ixz="0" iyy="0.012025000000000001" iyz="0" izz="0.012025000000000001"/></inertial>
  </link>
  <joint name="wrist_pitch" type="revolute"><parent link="elbow"/><child link="wrist"/><origin xyz="1.2 0.0 0.0" rpy="0 0 0"/><axis xyz="0.0 -1.0 0.0"/><limit lower="-1.6" upper="1.6" effort="200.0" velocity="3"/></joint>
  <link name="end_effector">
    <inertial><origin xyz="0.05 0.0 0.0"/><mass value="1.5"/><inertia ixx="0.0029000000000000002" ixy="0" ixz="0" iyy="0.0017000000000000001" iyz="0" izz="0.0037000000000000006"/></inertial>
  </link>
  <joint name="end_effector_fixed" type="fixed"><parent link="wrist"/><child link="end_effector"/><origin xyz="0.2 0.0 0.0" rpy="0 0 0"/></joint>
  <link name="finger_left">
    <inertial><origin xyz="0.06 0.0 0.0"/><mass value="0.3"/><inertia ixx="5.4399999999999994e-05" ixy="0" ixz="0" iyy="0.00039999999999999996" iyz="0" izz="0.0003744"/></inertial>
  </link>
  <joint name="finger_left_fixed" type="fixed"><parent link="end_effector"/><child link="finger_left"/><origin xyz="0.1 0.05 0.0" rpy="0 0 0"/></joint>
  <link name="finger_right">
    <inertial><origin xyz="0.06 0.0 0.0"/><mass value="0.3"/><inertia ixx="5.4399999999999994e-05" ixy="0" ixz="0" iyy="0.00039999999999999996" iyz="0" izz="0.0003744"/></inertial>
  </link>
  <joint name="finger_right_fixed" type="fixed"><parent link="end_effector"/><child link="finger_right"/><origin xyz="0.1 -0.05 0.0" rpy="0 0 0"/></joint>
  <link name="tool"/>
  <joint name="tool_fixed" type="fixed"><parent link="end_effector"/><child link="tool"/><origin xyz="0.18 0.0 0.0" rpy="0 0 0"/></joint>
</robot>
