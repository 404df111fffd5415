# Topic mapping of the BIRL Baxter pick-and-place bags (birlrobotics/HMM, ROS 1).
# Everything arrives on one topic, /tag_multimodal (birl_baxter_tasks/msg/Tag_MultiModal,
# registered from the definition embedded in each bag), published at about 100 Hz.
# Use: taskmon import-bag BAG --mapping birl_baxter --out TRIAL_DIR
schema_version: 1
description: BIRL Baxter pick and place; right arm, wrist force-torque sensor, no camera.
task: birl_pick_place
robot: baxter
clock: action            # no images: the frame clock is the tag messages' header stamps
action:
  topic: /tag_multimodal
  field: tag             # 0 idle, 1 approach, 2 grasp, 5 lift, 3 carry, 4 place
joints:
  topic: /tag_multimodal
  field: joint_state     # alternates between the 17 arm/head/torso joints and single finger joints
  joints: [right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2,
           left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2,
           head_pan, torso_t0, r_gripper_l_finger_joint, l_gripper_l_finger_joint]
wrench:
  topic: /tag_multimodal
  field: wrench_stamped.wrench   # Robotiq FT sensor on the right wrist; stamped by wrench_stamped.header
gripper:
  topic: /tag_multimodal
  field: joint_state
  joint: r_gripper_l_finger_joint  # ~0.0208 open, ~0.011 closed on the object
  thresholds: [0.015, 0.019]       # closed below 0.015, open above 0.019
