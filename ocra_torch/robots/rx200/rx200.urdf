<?xml version="1.0" encoding="UTF-8"?>
<!--
  Written for ocra-torch from the published kinematic parameters of the
  ReactorX 200 (Trossen Robotics); primitive geometry only.

  Link and joint names, joint types, origins, axes, limits and the finger
  mimic match the Interbotix rx200 description. The rest is a stand-in:
  boxes and cylinders sized roughly like the real parts, one flat material,
  and inertia tensors of those primitives using the published link masses.
  No meshes, textures or package:// URIs, so the file loads from anywhere.
-->
<robot name="rx200">

  <material name="ocra_rx200_dark_grey">
    <color rgba="0.15 0.15 0.17 1"/>
  </material>

  <!-- ============================== links ============================== -->

  <!-- Base housing: a 0.12 x 0.12 x 0.065 m block standing on the floor plane. -->
  <link name="rx200/base_link">
    <visual>
      <origin xyz="0 0 0.0325" rpy="0 0 0"/>
      <geometry>
        <box size="0.12 0.12 0.065"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0325" rpy="0 0 0"/>
      <geometry>
        <box size="0.12 0.12 0.065"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.0325" rpy="0 0 0"/>
      <mass value="0.766135"/>
      <inertia ixx="1.1891e-03" ixy="0" ixz="0" iyy="1.1891e-03" iyz="0" izz="1.8387e-03"/>
    </inertial>
  </link>

  <!-- Turntable carrying the shoulder servo: vertical cylinder. -->
  <link name="rx200/shoulder_link">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.04" length="0.04"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.04" length="0.04"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="0.257774"/>
      <inertia ixx="1.3748e-04" ixy="0" ixz="0" iyy="1.3748e-04" iyz="0" izz="2.0622e-04"/>
    </inertial>
  </link>

  <!-- Upper arm: a bar from the shoulder axis to the elbow axis (offset 0.05, 0, 0.2),
       tilted about y by atan2(0.05, 0.2). -->
  <link name="rx200/upper_arm_link">
    <visual>
      <origin xyz="0.025 0 0.1" rpy="0 0.24497866312686414 0"/>
      <geometry>
        <box size="0.035 0.04 0.24"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.025 0 0.1" rpy="0 0.24497866312686414 0"/>
      <geometry>
        <box size="0.035 0.04 0.24"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.025 0 0.1" rpy="0 0.24497866312686414 0"/>
      <mass value="0.297782"/>
      <inertia ixx="1.4691e-03" ixy="0" ixz="0" iyy="1.4598e-03" iyz="0" izz="7.0103e-05"/>
    </inertial>
  </link>

  <!-- Forearm: a tube along +x from the elbow to the wrist-angle axis. -->
  <link name="rx200/forearm_link">
    <visual>
      <origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.02" length="0.2"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.02" length="0.2"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
      <mass value="0.258863"/>
      <inertia ixx="8.8876e-04" ixy="0" ixz="0" iyy="8.8876e-04" iyz="0" izz="5.1773e-05"/>
    </inertial>
  </link>

  <!-- Wrist bracket between the wrist-angle and wrist-rotate axes. -->
  <link name="rx200/wrist_link">
    <visual>
      <origin xyz="0.0325 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.065 0.04 0.045"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.0325 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.065 0.04 0.045"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.0325 0 0" rpy="0 0 0"/>
      <mass value="0.084957"/>
      <inertia ixx="2.5664e-05" ixy="0" ixz="0" iyy="4.4248e-05" iyz="0" izz="4.1240e-05"/>
    </inertial>
  </link>

  <!-- Gripper body (housing of the gripper servo). -->
  <link name="rx200/gripper_link">
    <visual>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.05 0.06 0.04"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.05 0.06 0.04"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <mass value="0.072885"/>
      <inertia ixx="3.1584e-05" ixy="0" ixz="0" iyy="2.4902e-05" iyz="0" izz="3.7050e-05"/>
    </inertial>
  </link>

  <!-- Frame at the front face of the gripper body; no geometry. -->
  <link name="rx200/ee_arm_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="4e-08" ixy="0" ixz="0" iyy="4e-08" iyz="0" izz="4e-08"/>
    </inertial>
  </link>

  <!-- Servo horn (propeller) that drives the fingers: thin disc about x. -->
  <link name="rx200/gripper_prop_link">
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.012" length="0.006"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.012" length="0.006"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <mass value="0.00434"/>
      <inertia ixx="1.6926e-07" ixy="0" ixz="0" iyy="1.6926e-07" iyz="0" izz="3.1248e-07"/>
    </inertial>
  </link>

  <!-- Cross bar along y on which the fingers slide. -->
  <link name="rx200/gripper_bar_link">
    <visual>
      <origin xyz="0.008 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.012 0.1 0.02"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.008 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.012 0.1 0.02"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.008 0 0" rpy="0 0 0"/>
      <mass value="0.034199"/>
      <inertia ixx="2.9639e-05" ixy="0" ixz="0" iyy="1.5504e-06" iyz="0" izz="2.8910e-05"/>
    </inertial>
  </link>

  <!-- Reference frame of the finger slides; no geometry. -->
  <link name="rx200/fingers_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="4e-08" ixy="0" ixz="0" iyy="4e-08" iyz="0" izz="4e-08"/>
    </inertial>
  </link>

  <!-- Finger plates: flat boxes pointing forward (+x), offset 5 mm outward. -->
  <link name="rx200/left_finger_link">
    <visual>
      <origin xyz="0.008 0.005 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.04 0.008 0.02"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.008 0.005 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.04 0.008 0.02"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.008 0.005 0" rpy="0 0 0"/>
      <mass value="0.016246"/>
      <inertia ixx="6.2818e-07" ixy="0" ixz="0" iyy="2.7077e-06" iyz="0" izz="2.2528e-06"/>
    </inertial>
  </link>

  <link name="rx200/right_finger_link">
    <visual>
      <origin xyz="0.008 -0.005 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.04 0.008 0.02"/>
      </geometry>
      <material name="ocra_rx200_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.008 -0.005 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.04 0.008 0.02"/>
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.008 -0.005 0" rpy="0 0 0"/>
      <mass value="0.016246"/>
      <inertia ixx="6.2818e-07" ixy="0" ixz="0" iyy="2.7077e-06" iyz="0" izz="2.2528e-06"/>
    </inertial>
  </link>

  <!-- Tool centre point between the finger tips; no geometry. -->
  <link name="rx200/ee_gripper_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="4e-08" ixy="0" ixz="0" iyy="4e-08" iyz="0" izz="4e-08"/>
    </inertial>
  </link>

  <!-- ============================== joints ============================= -->

  <joint name="waist" type="revolute">
    <parent link="rx200/base_link"/>
    <child link="rx200/shoulder_link"/>
    <origin xyz="0 0 0.06566" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141582653589793" upper="3.141582653589793" velocity="3.141592653589793" effort="8"/>
    <dynamics damping="0.1" friction="0.1"/>
  </joint>

  <joint name="shoulder" type="revolute">
    <parent link="rx200/shoulder_link"/>
    <child link="rx200/upper_arm_link"/>
    <origin xyz="0 0 0.03891" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8849555921538759" upper="1.9722220547535925" velocity="1" effort="18"/>
    <dynamics damping="0.1" friction="0.1"/>
  </joint>

  <joint name="elbow" type="revolute">
    <parent link="rx200/upper_arm_link"/>
    <child link="rx200/forearm_link"/>
    <origin xyz="0.05 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8849555921538759" upper="1.6231562043547265" velocity="3.141592653589793" effort="13"/>
    <dynamics damping="0.1" friction="0.1"/>
  </joint>

  <joint name="wrist_angle" type="revolute">
    <parent link="rx200/forearm_link"/>
    <child link="rx200/wrist_link"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.7453292519943295" upper="2.1467549799530254" velocity="3.141592653589793" effort="5"/>
    <dynamics damping="0.1" friction="0.1"/>
  </joint>

  <joint name="wrist_rotate" type="revolute">
    <parent link="rx200/wrist_link"/>
    <child link="rx200/gripper_link"/>
    <origin xyz="0.065 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.141582653589793" upper="3.141582653589793" velocity="3.141592653589793" effort="1"/>
    <dynamics damping="0.1" friction="0.1"/>
  </joint>

  <joint name="ee_arm" type="fixed">
    <parent link="rx200/gripper_link"/>
    <child link="rx200/ee_arm_link"/>
    <origin xyz="0.043 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>

  <!-- Servo horn; continuous, so it carries no position limits. -->
  <joint name="gripper" type="continuous">
    <parent link="rx200/ee_arm_link"/>
    <child link="rx200/gripper_prop_link"/>
    <origin xyz="0.0055 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit velocity="3.141592653589793" effort="1"/>
    <dynamics damping="0.1" friction="0.1"/>
  </joint>

  <joint name="gripper_bar" type="fixed">
    <parent link="rx200/ee_arm_link"/>
    <child link="rx200/gripper_bar_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>

  <joint name="ee_bar" type="fixed">
    <parent link="rx200/gripper_bar_link"/>
    <child link="rx200/fingers_link"/>
    <origin xyz="0.023 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>

  <joint name="left_finger" type="prismatic">
    <parent link="rx200/fingers_link"/>
    <child link="rx200/left_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.015" upper="0.037" velocity="1" effort="5"/>
    <dynamics damping="0.1" friction="0.1"/>
  </joint>

  <!-- Follows left_finger mirrored: q_right = -1 * q_left + 0. -->
  <joint name="right_finger" type="prismatic">
    <parent link="rx200/fingers_link"/>
    <child link="rx200/right_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.037" upper="-0.015" velocity="1" effort="5"/>
    <dynamics damping="0.1" friction="0.1"/>
    <mimic joint="left_finger" multiplier="-1" offset="0"/>
  </joint>

  <joint name="ee_gripper" type="fixed">
    <parent link="rx200/fingers_link"/>
    <child link="rx200/ee_gripper_link"/>
    <origin xyz="0.027575 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>

</robot>
