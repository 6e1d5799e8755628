<?xml version="1.0"?>
<robot name="drop_bin">
  <link name="bin">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="0.000000"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><origin xyz="0.000000 0.000000 0.005000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.320000 0.320000 0.010000"/></geometry><material name="bin_mat"><color rgba="0.2 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 0.005000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.320000 0.320000 0.010000"/></geometry></collision>
    <visual><origin xyz="0.155000 0.000000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.010000 0.320000 0.120000"/></geometry><material name="bin_mat"><color rgba="0.2 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="0.155000 0.000000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.010000 0.320000 0.120000"/></geometry></collision>
    <visual><origin xyz="-0.155000 0.000000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.010000 0.320000 0.120000"/></geometry><material name="bin_mat"><color rgba="0.2 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="-0.155000 0.000000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.010000 0.320000 0.120000"/></geometry></collision>
    <visual><origin xyz="0.000000 0.155000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.300000 0.010000 0.120000"/></geometry><material name="bin_mat"><color rgba="0.2 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="0.000000 0.155000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.300000 0.010000 0.120000"/></geometry></collision>
    <visual><origin xyz="0.000000 -0.155000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.300000 0.010000 0.120000"/></geometry><material name="bin_mat"><color rgba="0.2 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="0.000000 -0.155000 0.070000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="0.300000 0.010000 0.120000"/></geometry></collision>
  </link>
</robot>
