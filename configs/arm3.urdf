<?xml version="1.0"?>
<!-- A small three-joint spatial arm (a project example, not from the paper; all values are
     assumptions): a turret yawing about the vertical z axis, then a shoulder and an elbow
     pitching about the horizontal y axis, as in most articulated arms.

     - base_link is fixed to the world (fixed base); z up, gravity along -z (set in arm3.toml).
     - base_yaw: axis +z at the origin; the turret is a 0.3 m column (2 kg).
     - shoulder_pitch at the top of the column (z = 0.3 m); elbow_pitch 0.4 m along the upper
       arm. Both pitch axes are -y, so that a positive angle RAISES the arm (rotation about -y
       turns +x towards +z).
     - q = 0: both arm links horizontal along +x (the gravity torque at the shoulder is largest).
     - links are uniform bars/cylinders: COM at half length; inertias m l^2 / 12 about the COM
       (out-of-axis moments small placeholders satisfying the triangle inequality).
     - "tool" is a fixed frame at the forearm's end (0.35 m), for drawing and the end-point path.
-->
<robot name="arm3">
  <link name="base_link"/>
  <link name="turret">
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.0163" ixy="0" ixz="0" iyy="0.0163" iyz="0" izz="0.0025"/>
    </inertial>
  </link>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.20 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.020" iyz="0" izz="0.020"/>
    </inertial>
  </link>
  <link name="forearm">
    <inertial>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0102" iyz="0" izz="0.0102"/>
    </inertial>
  </link>
  <link name="tool"/>

  <joint name="base_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="turret"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="100" velocity="10"/>
  </joint>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.30" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.40 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.5" upper="2.5" effort="100" velocity="10"/>
  </joint>
  <joint name="tool_point" type="fixed">
    <parent link="forearm"/>
    <child link="tool"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
  </joint>
</robot>
