# Topics of a native trial (the bundled simulator's trials): what `taskmon replay` publishes and
# `taskmon live` reads. Standard ROS 2 types only, every message stamped in its header:
#   taskmon replay TRIAL --topics taskmon_trial
#   taskmon live --task bookshelf_place --models MODELS --topics taskmon_trial --out OUT
# Object boxes (object_boxes.json) travel as one vision_msgs/Detection2DArray per frame (each detection's
# results[0].hypothesis.class_id names its object; objects unseen on a frame are left out), the camera pose
# (camera_matrix.npy) as a geometry_msgs/PoseStamped per frame.
# The action id travels as a std_msgs/Header whose frame_id is the id ("3") and whose stamp is its time.
schema_version: 1
description: Native taskmon trial (video, joints, wrench, gripper state, action id, object boxes, camera pose) on
  standard ROS 2 topics.
clock: images
images:
  topic: /camera/image_raw
  type: sensor_msgs/msg/Image        # or sensor_msgs/msg/CompressedImage (replay writes png, lossless)
joints:
  topic: /joint_states
  type: sensor_msgs/msg/JointState
wrench:
  topic: /wrench
  field: wrench
  type: geometry_msgs/msg/WrenchStamped
gripper:
  topic: /gripper/joint_states
  joint: gripper                     # the native state itself: -0.5 open, 0 partial, +0.5 closed
  type: sensor_msgs/msg/JointState
action:
  topic: /taskmon/action
  field: frame_id
  stamp: stamp
  type: std_msgs/msg/Header
objects:
  topic: /taskmon/objects
  type: vision_msgs/msg/Detection2DArray
  label: class_id                    # or id (the detection's id)
camera_pose:
  topic: /camera/pose
  field: pose
  type: geometry_msgs/msg/PoseStamped
