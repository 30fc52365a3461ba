<?xml version="1.0"?>
<!-- Two-link planar arm of the paper's case study 4.1 (parameters: ASSUMPTIONS of this project,
     docs/DESIGN.md section 3; the paper borrows them from its ref. [27], not at hand).
     Links along +x at q = 0 (arm horizontal), joint axes along +z; the config sets gravity
     9.81 m/s^2 along -y, so the arm moves in the vertical x-y plane.
     m = 0.5 kg, l = 0.75 m, COM at 0.375 m, I_zz about the COM = 0.0234 kg m^2 (each link).
     effort = "0": no torque limit stated (the paper states none); a stated one bounds the
     drive's torque (docs/DESIGN.md, the URDF front end). -->
<robot name="two_link">
  <link name="base"/>
  <link name="link1">
    <visual>  <!-- for Foxglove's 3D panel only (the dynamics use the inertial) -->
      <origin xyz="0.375 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.02" length="0.75"/></geometry>
    </visual>
    <inertial>
      <origin xyz="0.375 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0234" iyz="0" izz="0.0234"/>
    </inertial>
  </link>
  <link name="link2">
    <visual>  <!-- for Foxglove's 3D panel only (the dynamics use the inertial) -->
      <origin xyz="0.375 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.02" length="0.75"/></geometry>
    </visual>
    <inertial>
      <origin xyz="0.375 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0234" iyz="0" izz="0.0234"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.3" upper="6.3" effort="0" velocity="100"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.75 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.3" upper="6.3" effort="0" velocity="100"/>
  </joint>
</robot>
