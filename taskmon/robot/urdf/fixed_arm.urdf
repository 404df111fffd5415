<?xml version="1.0"?>
<!--
  A fixed-base 7-DOF arm on a work table, watched by a camera on a tripod,
  shipped with taskmon so that nothing has to be downloaded (the second
  simulated robot; the first is bundled:mobile_manipulator).

  The arm has Panda-like proportions: a shoulder 0.333 m above its mounting
  plate, a 0.40 m upper arm, a 0.38 m forearm, seven revolute joints
  (shoulder pan, shoulder lift, upper-arm roll, elbow, forearm roll, wrist
  pitch, wrist roll), a wrist force-torque sensor frame and a two-finger
  parallel gripper with prismatic fingers. All zero: the arm points straight
  forward (x), level. Geometry is boxes and cylinders only; the taskmon
  simulator renders it and taskmon.robot.projection projects it.

  Base frame: base_link, the centre of the mounting plate on the table top,
  x forward over the table, y left, z up (the table top is z = 0, the floor
  z = -0.75). Units: m, rad.

  The camera does not belong to the arm: it stands on a tripod in front of
  the table, to the arm's left, about 1.8 m from the work area, looking down
  at it. Its pose comes from an extrinsic calibration (camera to robot base),
  written here as the fixed joint tripod_camera_joint from base_link, the way
  a calibrated static camera is usually added to a robot's description (a
  static transform base_link -> camera). Nothing moves it, so its pose in the
  base frame is the same in every frame. To use another tripod position,
  copy this file and change that one origin.
-->
<robot name="fixed_arm">
  <material name="plate_grey"><color rgba="0.30 0.31 0.34 1"/></material>
  <material name="arm_white"><color rgba="0.90 0.90 0.88 1"/></material>
  <material name="joint_grey"><color rgba="0.22 0.23 0.26 1"/></material>
  <material name="accent_blue"><color rgba="0.16 0.38 0.72 1"/></material>
  <material name="gripper_dark"><color rgba="0.17 0.17 0.19 1"/></material>
  <material name="finger_orange"><color rgba="0.95 0.55 0.15 1"/></material>

  <!-- mounting plate bolted to the table top -->
  <link name="base_link">
    <visual><origin xyz="0 0 0.02"/><geometry><box size="0.20 0.20 0.04"/></geometry><material name="plate_grey"/></visual>
    <collision><origin xyz="0 0 0.02"/><geometry><box size="0.20 0.20 0.04"/></geometry></collision>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.04"/><axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="87" velocity="2.1"/>
  </joint>
  <link name="shoulder_link">
    <visual><origin xyz="0 0 0.13"/><geometry><cylinder radius="0.065" length="0.26"/></geometry><material name="arm_white"/></visual>
    <collision><origin xyz="0 0 0.13"/><geometry><cylinder radius="0.065" length="0.26"/></geometry></collision>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0 0.293"/><axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.8" effort="87" velocity="2.1"/>
  </joint>
  <link name="upper_arm_link">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.062" length="0.14"/></geometry><material name="joint_grey"/></visual>
  </link>

  <joint name="upper_arm_roll_joint" type="revolute">
    <parent link="upper_arm_link"/><child link="upper_arm_roll_link"/>
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2.8" upper="2.8" effort="87" velocity="2.1"/>
  </joint>
  <link name="upper_arm_roll_link">
    <visual><origin xyz="0.20 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.05" length="0.30"/></geometry><material name="arm_white"/></visual>
    <collision><origin xyz="0.20 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.05" length="0.30"/></geometry></collision>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_roll_link"/><child link="forearm_link"/>
    <origin xyz="0.40 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.9" upper="2.9" effort="87" velocity="2.1"/>
  </joint>
  <link name="forearm_link">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.056" length="0.13"/></geometry><material name="accent_blue"/></visual>
  </link>

  <joint name="forearm_roll_joint" type="revolute">
    <parent link="forearm_link"/><child link="forearm_roll_link"/>
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2.8" upper="2.8" effort="12" velocity="2.6"/>
  </joint>
  <link name="forearm_roll_link">
    <visual><origin xyz="0.19 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.042" length="0.28"/></geometry><material name="arm_white"/></visual>
    <collision><origin xyz="0.19 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.042" length="0.28"/></geometry></collision>
  </link>

  <joint name="wrist_pitch_joint" type="revolute">
    <parent link="forearm_roll_link"/><child link="wrist_pitch_link"/>
    <origin xyz="0.38 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="12" velocity="2.6"/>
  </joint>
  <link name="wrist_pitch_link">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.045" length="0.10"/></geometry><material name="joint_grey"/></visual>
    <visual><origin xyz="0.045 0 0"/><geometry><box size="0.05 0.07 0.07"/></geometry><material name="arm_white"/></visual>
    <collision><origin xyz="0.045 0 0"/><geometry><box size="0.05 0.07 0.07"/></geometry></collision>
  </link>

  <joint name="wrist_roll_joint" type="revolute">
    <parent link="wrist_pitch_link"/><child link="wrist_roll_link"/>
    <origin xyz="0.08 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2.9" upper="2.9" effort="12" velocity="2.6"/>
  </joint>
  <link name="wrist_roll_link">
    <visual><origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.04" length="0.03"/></geometry><material name="accent_blue"/></visual>
  </link>

  <!-- Force-torque sensor frame between flange and gripper: z along the tool (out of the flange; down when the
       gripper points down), so a held object's weight reads as +fz with the gripper pointing down. -->
  <joint name="wrist_ft_joint" type="fixed">
    <parent link="wrist_roll_link"/><child link="wrist_ft_link"/>
    <origin xyz="0.03 0 0" rpy="0 1.5707963267948966 0"/>
  </joint>
  <link name="wrist_ft_link"/>

  <joint name="gripper_joint" type="fixed">
    <parent link="wrist_roll_link"/><child link="gripper_link"/>
    <origin xyz="0.05 0 0"/>
  </joint>
  <link name="gripper_link">
    <visual><origin xyz="-0.01 0 0"/><geometry><box size="0.04 0.13 0.05"/></geometry><material name="gripper_dark"/></visual>
    <collision><origin xyz="-0.01 0 0"/><geometry><box size="0.04 0.13 0.05"/></geometry></collision>
  </link>

  <joint name="gripper_left_finger_joint" type="prismatic">
    <parent link="gripper_link"/><child link="gripper_left_finger_link"/>
    <origin xyz="0.01 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.05" effort="70" velocity="0.1"/>
  </joint>
  <link name="gripper_left_finger_link">
    <visual><origin xyz="0.045 0.007 0"/><geometry><box size="0.09 0.014 0.035"/></geometry><material name="finger_orange"/></visual>
    <collision><origin xyz="0.045 0.007 0"/><geometry><box size="0.09 0.014 0.035"/></geometry></collision>
  </link>

  <joint name="gripper_right_finger_joint" type="prismatic">
    <parent link="gripper_link"/><child link="gripper_right_finger_link"/>
    <origin xyz="0.01 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.05" effort="70" velocity="0.1"/>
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

  <!-- The tripod camera (extrinsic calibration, base_link -> camera): 1.55 m ahead, 0.95 m to the left and
       1.10 m above the table top, looking down at the work area (about 1.8 m away). camera_link follows the ROS
       body convention (x forward, y left, z up); the optical frame is z forward, x right, y down. -->
  <joint name="tripod_camera_joint" type="fixed">
    <parent link="base_link"/><child link="tripod_camera_link"/>
    <origin xyz="1.55 0.95 1.10" rpy="0 0.5009896728232361 -2.461992663116139"/>
  </joint>
  <link name="tripod_camera_link"/>
  <joint name="tripod_camera_optical_joint" type="fixed">
    <parent link="tripod_camera_link"/><child link="tripod_camera_optical"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
  <link name="tripod_camera_optical"/>
</robot>
