<?xml version="1.0"?>
<robot name="diana7_gripper">
  <link name="base">
    <inertial><origin xyz="0.000000 0.000000 0.093000" rpy="0 0 0"/><mass value="5.000000"/><inertia ixx="0.0248803" ixy="0" ixz="0" iyy="0.0248803" iyz="0" izz="0.0209306"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.093000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.091500" length="0.186000"/></geometry><material name="base_mat"><color rgba="0.3 0.3 0.35 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.093000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.091500" length="0.186000"/></geometry></collision>
  </link>
  <link name="link1">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="5.300000"/><inertia ixx="0.0149743" ixy="0" ixz="0" iyy="0.0149743" iyz="0" izz="0.00954"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.076000" length="0.152000"/></geometry><material name="link1_mat"><color rgba="0.92 0.92 0.95 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.076000" length="0.152000"/></geometry></collision>
    <visual><origin xyz="0.000000 0.000000 0.068800" rpy="3.141593 0.000000 1.570796"/><geometry><cylinder radius="0.076000" length="0.061600"/></geometry><material name="link1_mat"><color rgba="0.92 0.92 0.95 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.068800" rpy="3.141593 0.000000 1.570796"/><geometry><cylinder radius="0.076000" length="0.061600"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0.000000000 0.000000000 0.285600000" rpy="3.141592654 -0.000000000 0.000000000"/><axis xyz="0 0 1"/><limit lower="-3.1241" upper="3.1241" effort="235.0" velocity="2.618"/><dynamics damping="0.5" friction="0.0"/></joint>
  <link name="link2">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="3.246000"/><inertia ixx="0.0283494" ixy="0" ixz="0" iyy="0.0283494" iyz="0" izz="0.0058428"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.076000" length="0.152000"/></geometry><material name="link2_mat"><color rgba="0.55 0.6 0.7 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.076000" length="0.152000"/></geometry></collision>
    <visual><origin xyz="0.000000 -0.229300 -0.000000" rpy="1.570796 1.570796 0.000000"/><geometry><cylinder radius="0.060800" length="0.306600"/></geometry><material name="link2_mat"><color rgba="0.55 0.6 0.7 1"/></material></visual>
    <collision><origin xyz="0.000000 -0.229300 -0.000000" rpy="1.570796 1.570796 0.000000"/><geometry><cylinder radius="0.060800" length="0.306600"/></geometry></collision>
  </link>
  <joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.000000000 0.000000000 0.000000000" rpy="1.570796327 -0.000000000 0.000000000"/><axis xyz="0 0 1"/><limit lower="-1.5708" upper="1.5708" effort="235.0" velocity="2.618"/><dynamics damping="0.5" friction="0.0"/></joint>
  <link name="link3">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="5.232000"/><inertia ixx="0.0120772" ixy="0" ixz="0" iyy="0.0120772" iyz="0" izz="0.0094176"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.065000" length="0.130000"/></geometry><material name="link3_mat"><color rgba="0.92 0.92 0.95 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.065000" length="0.130000"/></geometry></collision>
  </link>
  <joint name="joint3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="0.000000000 -0.458600000 -0.000000000" rpy="-1.570796327 -0.000000000 0.000000000"/><axis xyz="0 0 1"/><limit lower="-3.1241" upper="3.1241" effort="111.0" velocity="2.618"/><dynamics damping="0.5" friction="0.0"/></joint>
  <link name="link4">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="1.940000"/><inertia ixx="0.0199324" ixy="0" ixz="0" iyy="0.0199324" iyz="0" izz="0.003492"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.060000" length="0.120000"/></geometry><material name="link4_mat"><color rgba="0.55 0.6 0.7 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.060000" length="0.120000"/></geometry></collision>
    <visual><origin xyz="-0.052800 -0.227700 -0.000000" rpy="1.570796 1.570796 0.000000"/><geometry><cylinder radius="0.048000" length="0.335400"/></geometry><material name="link4_mat"><color rgba="0.55 0.6 0.7 1"/></material></visual>
    <collision><origin xyz="-0.052800 -0.227700 -0.000000" rpy="1.570796 1.570796 0.000000"/><geometry><cylinder radius="0.048000" length="0.335400"/></geometry></collision>
  </link>
  <joint name="joint4" type="revolute"><parent link="link3"/><child link="link4"/><origin xyz="0.065000000 0.000000000 0.000000000" rpy="1.570796327 -0.000000000 0.000000000"/><axis xyz="0 0 1"/><limit lower="0.0" upper="3.0543" effort="111.0" velocity="2.618"/><dynamics damping="0.5" friction="0.0"/></joint>
  <link name="link5">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="2.679000"/><inertia ixx="0.00546717" ixy="0" ixz="0" iyy="0.00546717" iyz="0" izz="0.0048222"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.058500" length="0.117000"/></geometry><material name="link5_mat"><color rgba="0.92 0.92 0.95 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.058500" length="0.117000"/></geometry></collision>
  </link>
  <joint name="joint5" type="revolute"><parent link="link4"/><child link="link5"/><origin xyz="-0.052800000 -0.455400000 -0.000000000" rpy="-1.570796327 -0.000000000 0.000000000"/><axis xyz="0 0 1"/><limit lower="-3.1241" upper="3.1241" effort="54.0" velocity="2.618"/><dynamics damping="0.5" friction="0.0"/></joint>
  <link name="link6">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="2.857000"/><inertia ixx="0.00583042" ixy="0" ixz="0" iyy="0.00583042" iyz="0" izz="0.0051426"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.058500" length="0.117000"/></geometry><material name="link6_mat"><color rgba="0.55 0.6 0.7 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.058500" length="0.117000"/></geometry></collision>
  </link>
  <joint name="joint6" type="revolute"><parent link="link5"/><child link="link6"/><origin xyz="-0.012200000 0.000000000 0.000000000" rpy="1.570796327 0.000000000 3.141592654"/><axis xyz="0 0 1"/><limit lower="-3.1241" upper="3.1241" effort="54.0" velocity="2.618"/><dynamics damping="0.5" friction="0.0"/></joint>
  <link name="link7">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="0.576000"/><inertia ixx="0.0009984" ixy="0" ixz="0" iyy="0.0009984" iyz="0" izz="0.0010368"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.045000" length="0.090000"/></geometry><material name="link7_mat"><color rgba="0.92 0.92 0.95 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.045000" length="0.090000"/></geometry></collision>
    <visual><origin xyz="0.000000 0.000000 0.018000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.045000" length="0.036000"/></geometry><material name="link7_mat"><color rgba="0.92 0.92 0.95 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.018000" rpy="0.000000 0.000000 0.000000"/><geometry><cylinder radius="0.045000" length="0.036000"/></geometry></collision>
  </link>
  <joint name="joint7" type="revolute"><parent link="link6"/><child link="link7"/><origin xyz="0.087000000 -0.116900000 -0.000000000" rpy="-1.570796327 -0.000000000 0.000000000"/><axis xyz="0 0 1"/><limit lower="-3.1241" upper="3.1241" effort="54.0" velocity="3.142"/><dynamics damping="0.5" friction="0.0"/></joint>
  <link name="flange">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="0.001000"/><inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/></inertial>
  </link>
  <joint name="flange_joint" type="fixed"><parent link="link7"/><child link="flange"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <link name="gripper">
    <inertial><origin xyz="0.050000 0.000000 0.000000" rpy="0 0 0"/><mass value="0.900000"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
    <visual><origin xyz="0.015000 0.000000 0.000000" rpy="0.000000 1.570796 0.000000"/><geometry><cylinder radius="0.045000" length="0.030000"/></geometry><material name="gripper_mat"><color rgba="0.2 0.2 0.22 1"/></material></visual>
    <collision><origin xyz="0.015000 0.000000 0.000000" rpy="0.000000 1.570796 0.000000"/><geometry><cylinder radius="0.045000" length="0.030000"/></geometry></collision>
    <visual><origin xyz="0.050000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.040000 0.100000 0.050000"/></geometry><material name="gripper_mat"><color rgba="0.2 0.2 0.22 1"/></material></visual>
    <collision><origin xyz="0.050000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.040000 0.100000 0.050000"/></geometry></collision>
    <visual><origin xyz="0.100000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.020000 0.130000 0.040000"/></geometry><material name="gripper_mat"><color rgba="0.2 0.2 0.22 1"/></material></visual>
    <collision><origin xyz="0.100000 0.000000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.020000 0.130000 0.040000"/></geometry></collision>
  </link>
  <joint name="gripper_mount" type="fixed"><parent link="flange"/><child link="gripper"/><origin xyz="0 0 0" rpy="-0.000000000 1.570796327 0.000000000"/></joint>
  <link name="finger_left">
    <inertial><origin xyz="0.000000 0.005000 0.000000" rpy="0 0 0"/><mass value="0.050000"/><inertia ixx="2e-05" ixy="0" ixz="0" iyy="2e-05" iyz="0" izz="2e-05"/></inertial>
    <visual><origin xyz="0.000000 0.005000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.060000 0.010000 0.020000"/></geometry><material name="finger_left_mat"><color rgba="0.75 0.3 0.2 1"/></material></visual>
    <collision><origin xyz="0.000000 0.005000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.060000 0.010000 0.020000"/></geometry></collision>
    <contact><lateral_friction value="1.00"/><spinning_friction value="0.002"/><rolling_friction value="0.0001"/></contact>
  </link>
  <joint name="finger_left_joint" type="prismatic"><parent link="gripper"/><child link="finger_left"/><origin xyz="0.140000 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="0" upper="0.05" effort="200" velocity="0.2"/><dynamics damping="0.0" friction="0.0"/></joint>
  <link name="finger_right">
    <inertial><origin xyz="0.000000 -0.005000 0.000000" rpy="0 0 0"/><mass value="0.050000"/><inertia ixx="2e-05" ixy="0" ixz="0" iyy="2e-05" iyz="0" izz="2e-05"/></inertial>
    <visual><origin xyz="0.000000 -0.005000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.060000 0.010000 0.020000"/></geometry><material name="finger_right_mat"><color rgba="0.75 0.3 0.2 1"/></material></visual>
    <collision><origin xyz="0.000000 -0.005000 0.000000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.060000 0.010000 0.020000"/></geometry></collision>
    <contact><lateral_friction value="1.00"/><spinning_friction value="0.002"/><rolling_friction value="0.0001"/></contact>
  </link>
  <joint name="finger_right_joint" type="prismatic"><parent link="gripper"/><child link="finger_right"/><origin xyz="0.140000 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.05" effort="200" velocity="0.2"/><dynamics damping="0.0" friction="0.0"/></joint>
  <link name="tcp">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="0.001000"/><inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/></inertial>
  </link>
  <joint name="tcp_joint" type="fixed"><parent link="gripper"/><child link="tcp"/><origin xyz="0.150000 0 0" rpy="0 0 0"/></joint>
</robot>
