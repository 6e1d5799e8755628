<?xml version="1.0"?>
<robot name="table">
  <link name="table">
    <inertial><origin xyz="0.000000 0.000000 0.000000" rpy="0 0 0"/><mass value="0.000000"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><origin xyz="0.000000 0.000000 -0.025000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="1.400000 1.400000 0.050000"/></geometry><material name="table_mat"><color rgba="0.62 0.5 0.38 1"/></material></visual>
    <collision><origin xyz="0.000000 0.000000 -0.025000" rpy="0.000000 0.000000 0.000000"/><geometry><box size="1.400000 1.400000 0.050000"/></geometry></collision>
    <contact><lateral_friction value="0.6"/><rolling_friction value="0.0001"/><spinning_friction value="0.001"/></contact>
  </link>
</robot>
