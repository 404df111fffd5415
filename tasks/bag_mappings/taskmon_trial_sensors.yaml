# Topics of a native trial without video (e.g. a BIRL bag read with `--bag-mapping birl_baxter`):
# the action signal is the frame clock, as in the bag.
#   taskmon replay BAG --bag-mapping birl_baxter --topics taskmon_trial_sensors
#   taskmon live --task birl_pick_place --models MODELS --topics taskmon_trial_sensors --out OUT
schema_version: 1
description: Native taskmon trial without video (joints, wrench, gripper state, action id) on ROS 2 topics.
clock: action
joints:
  topic: /joint_states
  type: sensor_msgs/msg/JointState
wrench:
  topic: /wrench
  field: wrench
  type: geometry_msgs/msg/WrenchStamped
gripper:
  topic: /gripper/joint_states
  joint: gripper
  type: sensor_msgs/msg/JointState
action:
  topic: /taskmon/action
  field: frame_id
  stamp: stamp
  type: std_msgs/msg/Header
