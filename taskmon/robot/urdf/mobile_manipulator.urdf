<?xml version="1.0"?>
<!--
  A small mobile manipulator shipped with taskmon so that nothing has to be
  downloaded: a box base, a prismatic torso lift, a pan/tilt head carrying
  the camera (optical frame head_camera_optical: z forward, x right, y down),
  a 6-DOF arm with a wrist force-torque sensor frame and a two-finger
  gripper with prismatic fingers. Geometry is boxes and cylinders only; the
  taskmon simulator renders it and taskmon.robot.projection projects it.
  Base frame: base_link on the floor, x forward, y left, z up. Units: m, rad.
-->
<robot name="mobile_manipulator">
  <material name="base_grey"><color rgba="0.25 0.27 0.30 1"/></material>
  <material name="torso_white"><color rgba="0.85 0.86 0.88 1"/></material>
  <material name="head_black"><color rgba="0.12 0.12 0.14 1"/></material>
  <material name="arm_white"><color rgba="0.92 0.92 0.90 1"/></material>
  <material name="joint_blue"><color rgba="0.20 0.35 0.70 1"/></material>
  <material name="gripper_dark"><color rgba="0.18 0.18 0.20 1"/></material>
  <material name="finger_orange"><color rgba="0.95 0.55 0.15 1"/></material>

  <link name="base_link">
    <visual><origin xyz="0 0 0.15"/><geometry><box size="0.50 0.50 0.30"/></geometry><material name="base_grey"/></visual>
    <collision><origin xyz="0 0 0.15"/><geometry><box size="0.50 0.50 0.30"/></geometry></collision>
  </link>

  <joint name="torso_lift_joint" type="prismatic">
    <parent link="base_link"/><child link="torso_lift_link"/>
    <origin xyz="-0.10 0 0.30"/><axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.35" effort="500" velocity="0.1"/>
  </joint>
  <link name="torso_lift_link">
    <visual><origin xyz="0 0 0.30"/><geometry><box size="0.18 0.26 0.60"/></geometry><material name="torso_white"/></visual>
    <collision><origin xyz="0 0 0.30"/><geometry><box size="0.18 0.26 0.60"/></geometry></collision>
  </link>

  <joint name="head_pan_joint" type="revolute">
    <parent link="torso_lift_link"/><child link="head_pan_link"/>
    <origin xyz="0 0 0.62"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="10" velocity="1.0"/>
  </joint>
  <link name="head_pan_link">
    <visual><origin xyz="0 0 0.01"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="head_black"/></visual>
  </link>

  <joint name="head_tilt_joint" type="revolute">
    <parent link="head_pan_link"/><child link="head_tilt_link"/>
    <origin xyz="0 0 0.06"/><axis xyz="0 1 0"/>
    <limit lower="-0.6" upper="1.2" effort="10" velocity="1.0"/>
  </joint>
  <link name="head_tilt_link">
    <visual><origin xyz="0.01 0 0.03"/><geometry><box size="0.12 0.22 0.10"/></geometry><material name="head_black"/></visual>
    <collision><origin xyz="0.01 0 0.03"/><geometry><box size="0.12 0.22 0.10"/></geometry></collision>
  </link>

  <joint name="head_camera_joint" type="fixed">
    <parent link="head_tilt_link"/><child link="head_camera_link"/>
    <origin xyz="0.09 0 0.03"/>
  </joint>
  <link name="head_camera_link"/>
  <!-- ROS optical convention: z forward (parent x), x right (parent -y), y down (parent -z). -->
  <joint name="head_camera_optical_joint" type="fixed">
    <parent link="head_camera_link"/><child link="head_camera_optical"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
  <link name="head_camera_optical"/>

  <joint name="arm_shoulder_pan_joint" type="revolute">
    <parent link="torso_lift_link"/><child link="arm_shoulder_pan_link"/>
    <origin xyz="0.12 -0.20 0.40"/><axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="50" velocity="1.0"/>
  </joint>
  <link name="arm_shoulder_pan_link">
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.055" length="0.10"/></geometry><material name="joint_blue"/></visual>
    <collision><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.055" length="0.10"/></geometry></collision>
  </link>

  <joint name="arm_shoulder_lift_joint" type="revolute">
    <parent link="arm_shoulder_pan_link"/><child link="arm_upper_link"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.8" effort="50" velocity="1.0"/>
  </joint>
  <link name="arm_upper_link">
    <visual><origin xyz="0.17 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.042" length="0.34"/></geometry><material name="arm_white"/></visual>
    <collision><origin xyz="0.17 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.042" length="0.34"/></geometry></collision>
  </link>

  <joint name="arm_elbow_joint" type="revolute">
    <parent link="arm_upper_link"/><child link="arm_forearm_link"/>
    <origin xyz="0.34 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="30" velocity="1.2"/>
  </joint>
  <link name="arm_forearm_link">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.045" length="0.10"/></geometry><material name="joint_blue"/></visual>
    <visual><origin xyz="0.13 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.036" length="0.26"/></geometry><material name="arm_white"/></visual>
    <collision><origin xyz="0.13 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.036" length="0.26"/></geometry></collision>
  </link>

  <joint name="arm_forearm_roll_joint" type="revolute">
    <parent link="arm_forearm_link"/><child link="arm_forearm_roll_link"/>
    <origin xyz="0.26 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.0" upper="3.0" effort="10" velocity="1.5"/>
  </joint>
  <link name="arm_forearm_roll_link">
    <visual><origin xyz="0.02 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.038" length="0.04"/></geometry><material name="joint_blue"/></visual>
  </link>

  <joint name="arm_wrist_pitch_joint" type="revolute">
    <parent link="arm_forearm_roll_link"/><child link="arm_wrist_pitch_link"/>
    <origin xyz="0.04 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10" velocity="1.5"/>
  </joint>
  <link name="arm_wrist_pitch_link">
    <visual><origin xyz="0.03 0 0"/><geometry><box size="0.06 0.065 0.065"/></geometry><material name="arm_white"/></visual>
    <collision><origin xyz="0.03 0 0"/><geometry><box size="0.06 0.065 0.065"/></geometry></collision>
  </link>

  <joint name="arm_wrist_roll_joint" type="revolute">
    <parent link="arm_wrist_pitch_link"/><child link="arm_wrist_roll_link"/>
    <origin xyz="0.06 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.0" upper="3.0" effort="10" velocity="2.0"/>
  </joint>
  <link name="arm_wrist_roll_link">
    <visual><origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.035" length="0.03"/></geometry><material name="joint_blue"/></visual>
  </link>

  <!-- Force-torque sensor frame: x along the tool, z pointing down when the gripper is level. -->
  <joint name="wrist_ft_joint" type="fixed">
    <parent link="arm_wrist_roll_link"/><child link="wrist_ft_link"/>
    <origin xyz="0.03 0 0" rpy="3.141592653589793 0 0"/>
  </joint>
  <link name="wrist_ft_link"/>

  <joint name="gripper_joint" type="fixed">
    <parent link="arm_wrist_roll_link"/><child link="gripper_link"/>
    <origin xyz="0.05 0 0"/>
  </joint>
  <link name="gripper_link">
    <visual><origin xyz="-0.01 0 0"/><geometry><box size="0.04 0.12 0.05"/></geometry><material name="gripper_dark"/></visual>
    <collision><origin xyz="-0.01 0 0"/><geometry><box size="0.04 0.12 0.05"/></geometry></collision>
  </link>

  <joint name="gripper_left_finger_joint" type="prismatic">
    <parent link="gripper_link"/><child link="gripper_left_finger_link"/>
    <origin xyz="0.01 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.05" effort="40" velocity="0.1"/>
  </joint>
  <link name="gripper_left_finger_link">
    <visual><origin xyz="0.045 0.007 0"/><geometry><box size="0.09 0.014 0.035"/></geometry><material name="finger_orange"/></visual>
    <collision><origin xyz="0.045 0.007 0"/><geometry><box size="0.09 0.014 0.035"/></geometry></collision>
  </link>

  <joint name="gripper_right_finger_joint" type="prismatic">
    <parent link="gripper_link"/><child link="gripper_right_finger_link"/>
    <origin xyz="0.01 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.05" effort="40" velocity="0.1"/>
  </joint>
  <link name="gripper_right_finger_link">
    <visual><origin xyz="0.045 -0.007 0"/><geometry><box size="0.09 0.014 0.035"/></geometry><material name="finger_orange"/></visual>
    <collision><origin xyz="0.045 -0.007 0"/><geometry><box size="0.09 0.014 0.035"/></geometry></collision>
  </link>

  <!-- Tool frame between the fingertips: where a grasped object's centre sits. -->
  <joint name="end_effector_joint" type="fixed">
    <parent link="gripper_link"/><child link="end_effector"/>
    <origin xyz="0.07 0 0"/>
  </joint>
  <link name="end_effector"/>
</robot>
