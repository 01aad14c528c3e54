<?xml version="1.0"?>
<!--
  topto6: generic 6-axis, 3 kg-payload industrial arm (IRB-120 class) built from
  primitive shapes only. Stand-in for the GSK RB03A1 used in the paper.

  Kinematics (spherical wrist, axes 4/5/6 intersect at the wrist centre):
    base_link -> joint1 (z) height d0 = 0.080 m (pedestal)
    shoulder height  d1 = 0.210 m  (joint2 axis above the base_link origin / floor)
    upper arm        a2 = 0.270 m  (joint2 -> joint3, along +z at q = 0)
    elbow offset     a3 = 0.070 m  (forearm axis is a3 above the joint3 axis)
    forearm          d4 = 0.400 m  (joint3 -> wrist centre along the forearm axis;
                                     joint4 (forearm roll) is 0.140 m from joint3, so
                                     joint4 -> joint5 = 0.260 m)
    wrist -> flange  d6 = 0.080 m  (wrist centre -> tool0 along the flange normal;
                                     joint6 at 0.070 m, flange plate 0.010 m thick)
    Why not d1/a2/d4 = 0.29/0.33/0.35: with those, tool-down IK on the benchmark line
    passes through the wrist singularity (q5 = 0, forearm vertical) where the line comes
    closest to the base (0.21 m); the lower shoulder and shorter upper arm / longer
    forearm keep q5 >= 20 deg on both paths.
    max reach of the wrist centre from the shoulder = a2 + sqrt(a3^2 + d4^2) = 0.676 m
  Axes: joint1 z (vertical); joint2, joint3 y (horizontal, parallel); joint4 x (forearm
  roll); joint5 y (wrist pitch); joint6 x (flange roll).

  ZERO POSE (all q = 0): upper arm points straight UP (+z), forearm and flange point
  FORWARD (+x); tool0 +z = world +x. All link frames are parallel to base_link at q = 0.
  Positive joint2/joint3/joint5 tilt the arm forward/down (rotation about +y).
  "Tool pointing down" (R = diag(1,-1,-1)) = q5 + (q2 + q3) = +90 deg with q4 = 0, q6 = -q1.

  Masses [kg] (uniform density per link, inertias = composite of the listed solid
  primitives about the link COM, parallel-axis theorem; motors and gearboxes included):
    link1 5.4  link2 6.0  link3 3.6  link4 2.16  link5 0.84  link6 0.36
    moving total 18.36 kg; fixed base_link 8.4 kg; whole robot 26.8 kg.
  Joint limits: j1 +-170, j2 -110..+110, j3 -110..+85, j4 +-160, j5 +-120 deg, j6 +-2pi rad.
  Velocity [rad/s] 6.5 6.5 6.5 8 8 9.5 (fast small-arm class: 372 deg/s on axes 1-3);
  effort [N m] 104 103 35 8 6.5 6.5 (the paper's torque limits).
  Reflected rotor inertia (armature) is not expressible in URDF: topto's robot spec adds
  [0.7, 1.35, 0.12, 0.03, 0.03, 0.02] kg m^2 to the nominal model (topto/robots/__init__.py).
  With it, the paper's kinematic (step-1) optimum reaches 98-100% of the joint-2 torque
  limit on the nominal model, and exceeds the limits on a plant with the default
  mismatch profile (joint 2 on the line, joint 3 on the cosine).
  base_link is the root (fixed base): load with useFixedBase=True in PyBullet.
  Reach check: benchmarks/check_topto6_reach.py (tool-down line and cosine paths,
  elbow up: q2 in [-25, 48] deg, q3 in [4, 71] deg, q5 in [20, 48] deg along them).
  The <mujoco> element is read only by MuJoCo: fusestatic="false" keeps the tool0
  body, discardvisual="true" avoids duplicate (visual = collision) geoms.
-->
<robot name="topto6">
  <mujoco>
    <compiler discardvisual="true" fusestatic="false" balanceinertia="true"/>
  </mujoco>
  <material name="orange"><color rgba="0.93 0.45 0.10 1"/></material>
  <material name="grey"><color rgba="0.55 0.55 0.58 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>
  <!-- base_link: fixed pedestal (root link, fixed base) -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="8.4"/>
      <inertia ixx="0.02548" ixy="0" ixz="0" iyy="0.02548" iyz="0" izz="0.042"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.08"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.08"/></geometry>
    </collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" effort="104" velocity="6.5"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <!-- link1: turret + shoulder housing -->
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.0984481" rpy="0 0 0"/>
      <mass value="5.4"/>
      <inertia ixx="0.024491" ixy="0" ixz="0" iyy="0.0203924" iyz="0" izz="0.0192946"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.13"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.13" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.07" length="0.18"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.13"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.13" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.07" length="0.18"/></geometry>
    </collision>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.919862" upper="1.919862" effort="103" velocity="6.5"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <!-- link2: upper arm -->
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.135" rpy="0 0 0"/>
      <mass value="6"/>
      <inertia ixx="0.0852942" ixy="0" ixz="0" iyy="0.0832645" iyz="0" izz="0.00957224"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.135" rpy="0 0 0"/>
      <geometry><box size="0.075 0.09 0.27"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.27" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.135" rpy="0 0 0"/>
      <geometry><box size="0.075 0.09 0.27"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.27" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
    </collision>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.27" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.919862" upper="1.483530" effort="35" velocity="6.5"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <!-- link3: elbow housing (carries the joint-4 drive) -->
  <link name="link3">
    <inertial>
      <origin xyz="0.0321397 0 0.0249975" rpy="0 0 0"/>
      <mass value="3.6"/>
      <inertia ixx="0.00987637" ixy="0" ixz="-0.00115732" iyy="0.0165001" iyz="0" izz="0.0133782"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0.045 0 0.035" rpy="0 0 0"/>
      <geometry><box size="0.19 0.1 0.15"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.045 0 0.035" rpy="0 0 0"/>
      <geometry><box size="0.19 0.1 0.15"/></geometry>
    </collision>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.14 0 0.07" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.792527" upper="2.792527" effort="8" velocity="8.0"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <!-- link4: forearm tube -->
  <link name="link4">
    <inertial>
      <origin xyz="0.1075 0 0" rpy="0 0 0"/>
      <mass value="2.16"/>
      <inertia ixx="0.00190512" ixy="0" ixz="0" iyy="0.00927306" iyz="0" izz="0.00927306"/>
    </inertial>
    <visual>
      <origin xyz="0.1075 0 0" rpy="0 1.5707963267949 0"/>
      <geometry><cylinder radius="0.042" length="0.215"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0.1075 0 0" rpy="0 1.5707963267949 0"/>
      <geometry><cylinder radius="0.042" length="0.215"/></geometry>
    </collision>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0.26 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" effort="6.5" velocity="8.0"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <!-- link5: wrist (joint-5 hub + nose) -->
  <link name="link5">
    <inertial>
      <origin xyz="0.012485 0 0" rpy="0 0 0"/>
      <mass value="0.84"/>
      <inertia ixx="0.000763912" ixy="0" ixz="0" iyy="0.000900848" iyz="0" izz="0.00105975"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.04 0 0" rpy="0 1.5707963267949 0"/>
      <geometry><cylinder radius="0.033" length="0.06"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.04 0 0" rpy="0 1.5707963267949 0"/>
      <geometry><cylinder radius="0.033" length="0.06"/></geometry>
    </collision>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.07 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.283185" upper="6.283185" effort="6.5" velocity="9.5"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <!-- link6: flange plate -->
  <link name="link6">
    <inertial>
      <origin xyz="0.005 0 0" rpy="0 0 0"/>
      <mass value="0.36"/>
      <inertia ixx="0.0002205" ixy="0" ixz="0" iyy="0.00011325" iyz="0" izz="0.00011325"/>
    </inertial>
    <visual>
      <origin xyz="0.005 0 0" rpy="0 1.5707963267949 0"/>
      <geometry><cylinder radius="0.035" length="0.01"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0.005 0 0" rpy="0 1.5707963267949 0"/>
      <geometry><cylinder radius="0.035" length="0.01"/></geometry>
    </collision>
  </link>
  <!-- tool0: flange frame, +z = approach direction (out of the flange, = link6 +x).
       tool0 x = link6 z, tool0 y = -link6 y, so that at q = (0, 0, 0, 0, +90deg, 0) the
       tool points straight down with R(tool0) = diag(1, -1, -1). -->
  <link name="tool0">
    <!-- explicit zero inertia: without it PyBullet silently gives the link 1 kg -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="link6"/>
    <child link="tool0"/>
    <origin xyz="0.01 0 0" rpy="3.14159265358979 -1.5707963267949 0"/>
  </joint>
</robot>
