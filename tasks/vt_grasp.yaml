# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
#
# Table-top grasp of the Visual-Tactile (VT) dataset (thesis sec. 3.3 and 5.3): an arm with a
# Shoal hand (16 tactile sensors, 8 finger motors) approaches, grasps, lifts and puts back an
# object. Tactile and finger joints are recorded at 16.67 Hz, the front video at 18 Hz.
# Tactile readings are forces in milli-Newton; the bounds below are starting points to be
# calibrated on nominal trials (the dataset itself is not among the fixtures).
schema_version: 1
task: vt_grasp
description: >
  Pick an object from the table with a three-finger tactile hand, lift it, hold it above the
  table and place it back. Strategies: grasp from the back, the right or the top.
source: >
  Visual-Tactile dataset (ref. [8] of the thesis), with the action boundaries and failure segments
  annotated in thesis sec. 5.3.1.1. Failures (sec. 3.3): the robot fails to pick up the object, or
  the object slips from the hand above the table. The dataset's outcome label is binary
  (1 = failure); class 2 separates slips where a failure segment starts during the lift.
robot:
  name: vt_arm_shoal_hand
  # Stand-in model: the dataset's arm and hand URDF are not public. This task's detectors do not
  # use kinematics (no expected camera or body motion), so only the camera block matters.
  urdf: example-robot-data:ur5
  camera:
    frame: front_camera_optical
    width: 640
    height: 480
    intrinsics: {fx: 570.0, fy: 570.0, cx: 320.0, cy: 240.0}  # nominal values for a 640x480 RGB-D camera
    fps: 18.0
modalities: [video, tactile, joints]

actions:
  - id: 0
    name: pre_grasp
    description: The arm moves the open hand to the object.
    duration: {min: 1.0, max: 15.0}
    motions: {camera: static, body_visible: true}
    expectations:
      - name: pre_grasp_no_contact
        signal: tactile.max
        below: 300.0
        after_s: 0.5
        description: the hand touches nothing before the grasp starts

  - id: 1
    name: grasp
    description: The fingers close on the object.
    duration: {min: 0.5, max: 8.0}
    motions: {camera: static, body_visible: true}
    expectations:
      - name: grasp_contact
        signal: tactile.sum
        above: 200.0
        when: eventually
        within_s: 5.0
        description: the tactile sensors feel the object once the fingers close (no contact means a missed grasp)

  - id: 2
    name: lift
    description: The arm lifts the object and holds it above the table.
    duration: {min: 1.0, max: 12.0}
    motions: {camera: static, body_visible: true}
    expectations:
      - name: lift_holding
        signal: tactile.sum
        above: 100.0
        after_s: 0.5
        description: contact persists while the object is in the air; losing it means the object slipped

  - id: 3
    name: release
    description: The arm puts the object back on the table and opens the hand.
    duration: {min: 0.5, max: 12.0}
    relevant: false
    motions: {camera: static, body_visible: true}
    expectations:
      - name: release_open
        signal: tactile.sum
        below: 200.0
        when: at_end
        description: the hand no longer holds the object at the end

action_graph:
  start: [pre_grasp]
  edges:
    - [pre_grasp, grasp]
    - [grasp, lift]
    - [lift, release]
  end: [release]

failure_modes:
  - name: grasp_failed
    class_id: 1
    actions: [grasp, lift]
    description: The hand did not get hold of the object; it stays on the table when the arm lifts.
    recovery: Re-estimate the object pose and retry, possibly with another grasp strategy (back, right, top).
    signatures: [grasp_contact, lift_holding]
  - name: object_slipped
    class_id: 2
    actions: [lift]
    description: The object slipped out of the hand while it was held above the table.
    recovery: Pick the object up again with a firmer grasp or a different strategy.
    signatures: [lift_holding]

detectors:
  - type: expectations
fusion:
  strategy: max
