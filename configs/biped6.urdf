<?xml version="1.0"?>
<!-- Six-link planar biped in single support: the paper's case study 4.2 (Al-Shuka & Song).

     ASSUMPTIONS (docs/DESIGN.md section 3; the paper borrows the parameters from its ref. [58], which
     is not at hand): the link table of docs/DESIGN.md section 3, masses / lengths / COM / inertia.

     Frame and sign conventions
     - The stance foot is the fixed base ("stance_foot", massless: it does not move). The stance
       ankle is at the base origin, on the ground plane z = 0 (the foot's height is neglected).
     - The chain is serial: stance shank - stance thigh - torso - swing thigh - swing shank -
       swing foot. The hip is the torso's frame origin: the stance hip joins the stance thigh to
       the torso, the swing hip joins the torso to the swing thigh at the same point.
     - Planar in the x-z plane (x forward, z up, y to the left); every joint axis is +y (all axes
       parallel), so the absolute pitch of link k is q_1 + ... + q_k, and a positive angle turns
       +z towards +x: it tilts an upward link (stance shank, stance thigh, torso) forwards and
       swings a downward link (swing thigh, swing shank) backwards.
     - q = 0 is the upright posture: stance leg and torso straight up (+z), swing leg straight
       down (-z) from the hip, swing foot horizontal pointing forwards (+x).
     - Gravity: the config sets 9.81 m/s^2 along -z.
     - Links are uniform bars: COM at half length from the proximal joint, I_yy about the COM
       = m l^2 / 12 (the table's "I_zz" is the inertia about the axis normal to the plane of
       motion, here y). The out-of-plane moments are placeholders (they do not enter planar
       motion) chosen to satisfy the triangle inequality.
     - Feet: a 0.15 m bar through the ankle, heel 0.025 m behind and toe 0.125 m in front of
       the ankle (so the COM is 0.05 m in front of the ankle, as in the table). The swing foot
       weighs 1 kg; the stance foot is the base.
     - Fixed joints (no degrees of freedom; Pinocchio frames) mark points for drawing only:
       the head (top of the torso), the toes and heels.
     - effort = "0": no torque limit stated (the paper states none); a stated one bounds the
       drive's torque (docs/DESIGN.md, the URDF front end). -->
<robot name="biped6">
  <link name="stance_foot"/>
  <link name="stance_shank">
    <inertial>
      <origin xyz="0 0 0.20" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.040" ixy="0" ixz="0" iyy="0.040" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="stance_thigh">
    <inertial>
      <origin xyz="0 0 0.20" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.067" ixy="0" ixz="0" iyy="0.067" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="torso">
    <inertial>
      <origin xyz="0 0 0.25" rpy="0 0 0"/>
      <mass value="20.0"/>
      <inertia ixx="0.417" ixy="0" ixz="0" iyy="0.417" iyz="0" izz="0.05"/>
    </inertial>
  </link>
  <link name="swing_thigh">
    <inertial>
      <origin xyz="0 0 -0.20" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.067" ixy="0" ixz="0" iyy="0.067" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="swing_shank">
    <inertial>
      <origin xyz="0 0 -0.20" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.040" ixy="0" ixz="0" iyy="0.040" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="swing_foot">
    <inertial>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>

  <joint name="stance_ankle" type="revolute">
    <parent link="stance_foot"/>
    <child link="stance_shank"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.57" upper="1.57" effort="0" velocity="20"/>
  </joint>
  <joint name="stance_knee" type="revolute">
    <parent link="stance_shank"/>
    <child link="stance_thigh"/>
    <origin xyz="0 0 0.40" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="0.1" effort="0" velocity="20"/>
  </joint>
  <joint name="stance_hip" type="revolute">
    <parent link="stance_thigh"/>
    <child link="torso"/>
    <origin xyz="0 0 0.40" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.57" upper="2.5" effort="0" velocity="20"/>
  </joint>
  <joint name="swing_hip" type="revolute">
    <parent link="torso"/>
    <child link="swing_thigh"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="1.57" effort="0" velocity="20"/>
  </joint>
  <joint name="swing_knee" type="revolute">
    <parent link="swing_thigh"/>
    <child link="swing_shank"/>
    <origin xyz="0 0 -0.40" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.1" upper="2.5" effort="0" velocity="20"/>
  </joint>
  <joint name="swing_ankle" type="revolute">
    <parent link="swing_shank"/>
    <child link="swing_foot"/>
    <origin xyz="0 0 -0.40" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.0" effort="0" velocity="20"/>
  </joint>

  <!-- drawing points (fixed joints become Pinocchio frames, no degrees of freedom) -->
  <link name="stance_heel"/>
  <link name="stance_toe"/>
  <link name="head"/>
  <link name="swing_heel"/>
  <link name="swing_toe"/>
  <joint name="stance_heel_point" type="fixed">
    <parent link="stance_foot"/>
    <child link="stance_heel"/>
    <origin xyz="-0.025 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="stance_toe_point" type="fixed">
    <parent link="stance_foot"/>
    <child link="stance_toe"/>
    <origin xyz="0.125 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="head_point" type="fixed">
    <parent link="torso"/>
    <child link="head"/>
    <origin xyz="0 0 0.50" rpy="0 0 0"/>
  </joint>
  <joint name="swing_heel_point" type="fixed">
    <parent link="swing_foot"/>
    <child link="swing_heel"/>
    <origin xyz="-0.025 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="swing_toe_point" type="fixed">
    <parent link="swing_foot"/>
    <child link="swing_toe"/>
    <origin xyz="0.125 0 0" rpy="0 0 0"/>
  </joint>
</robot>
