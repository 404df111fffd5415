# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
schema_version: 1
task: handover_r2h
description: >
  Robot-to-human handover: the robot holds an object, extends its arm towards a person (lifting its torso
  and turning its head, so the camera moves), the person takes the object, the robot opens its gripper
  and retracts its arm.
source: >
  Thesis chapter 5, the Handover Failure Detection (HFD) dataset: robot actions, human actions and
  outcome ids of Table A.5, failure modes of Table 5.1 (R2H: no approach, no grasp, drop), anomalous frames
  as in section 4.4.2. Simulated by `taskmon simulate --task handover_r2h`.
robot:
  name: mobile_manipulator
  urdf: bundled:mobile_manipulator
  base_frame: base_link
  end_effector_frame: end_effector
  gripper_thresholds: [0.006, 0.035]
  camera:
    frame: head_camera_optical
    width: 320
    height: 240
    intrinsics: {fx: 240.0, fy: 240.0, cx: 159.5, cy: 119.5}
    fps: 30
modalities: [video, joints, wrench, gripper, human_actions]
objects: [object, hand, person, end_effector]
actions:
  - id: 0
    name: idle
    description: The robot waits with the object in its gripper, arm tucked in.
    duration: {max: 2.0}
    relevant: false
    motions:
      camera: static
    expectations:
      - name: holding_object
        signal: gripper
        above: -0.25
        below: 0.25
        description: The gripper is partially closed on the object.
  - id: 1
    name: approach
    description: The arm extends to the handover pose while the person comes closer.
    duration: {min: 0.8, max: 2.5}
    rois:
      - {name: handover, objects: [end_effector, object], axis: xy, margin: 40}
    motions:
      camera: moving
      scene:
        - {roi: handover, expected: some}
    expectations:
      - name: carrying_object
        signal: wrench.fz
        above: 1.8
        description: The object's weight hangs on the wrist.
      - name: carrying_gripper
        signal: gripper
        above: -0.25
        below: 0.25
        description: The gripper stays partially closed on the object.
      - name: object_in_gripper
        object: object
        predicate: near
        to: end_effector
        within_px: 10
        description: The object moves with the gripper on the way to the person.
  - id: 2
    name: interact
    description: The person grasps the object and pulls; the robot feels the pull and opens its gripper.
    duration: {min: 0.3, max: 2.5}
    rois:
      - {name: handover, objects: [end_effector, object], axis: xy, margin: 40}
    motions:
      camera: static
      scene:
        - {roi: handover, expected: some}
    expectations:
      - name: handover_released
        signal: gripper
        below: -0.25
        when: eventually
        within_s: 2.5
        description: The gripper opens, handing the object over, within 2.5 s.
      - name: hand_reaches_object
        object: hand
        predicate: near
        to: object
        within_px: 2
        when: eventually
        within_s: 2.5
        description: The person's hand reaches the object (the boxes touch, 2 px for box jitter) within 2.5 s.
  - id: 3
    name: retract
    description: The arm returns to its tucked pose; the person steps back with the object.
    duration: {min: 0.8, max: 2.0}
    rois:
      - {name: handover, objects: [end_effector, object], axis: xy, margin: 40}
    motions:
      camera: moving
    expectations:
      - name: object_given
        signal: wrench.fz
        below: 1.8
        when: at_end
        description: Nothing hangs on the wrist any more.
      - name: gripper_empty_open
        signal: gripper
        below: -0.25
        when: at_end
        description: The gripper is open at the end of the retract.
  - id: 4
    name: post_idle
    description: The robot waits with its arm tucked in.
    relevant: false
    motions:
      camera: static
action_graph:
  start: [idle]
  end: [post_idle]
failure_modes:
  - name: no_approach
    class_id: 1
    actions: [interact, retract]
    description: The person never came to take the object; the robot waited, timed out and kept it.
    recovery: Call the person or move towards them, then offer the object again.
    signatures: [hand_reaches_object, handover_released, object_given, gripper_empty_open, duration_too_long, motion_expectation, missing_motion:handover, missing_motion:image]
    persists: true
  - name: no_grasp
    class_id: 2
    actions: [interact, retract]
    description: The person came close but did not take the object; the robot timed out and kept it.
    recovery: Tell the person the object is ready and offer it again, closer to their hand.
    signatures: [handover_released, object_given, gripper_empty_open, duration_too_long, video_classifier]
    persists: true
  - name: drop
    class_id: 3
    actions: [interact, retract]
    description: The object fell from the person's hand right after the robot released it.
    recovery: Pick the object up from the floor and hand it over again; release only after a firm pull.
    signatures: [flow_prediction, video_classifier, motion_expectation, unexpected_motion:handover]
    persists: true
human_actions:
  - {id: 0, name: idle}
  - {id: 1, name: approach}
  - {id: 2, name: interact}
  - {id: 3, name: retract}
  - {id: 4, name: post_idle}
  - {id: 5, name: not_released}
  - {id: 6, name: dropped}
detectors:
  - type: expectations
  # what should move where in each action (the rois and motions above), learned from nominal video;
  # wants 12 or more nominal training trials (docs/motion.md)
  - type: motion_expectation
  # the thesis' motion residuals (camera_residual, body_residual, flow_prediction) are selectable
  # here too; not on by default: their trial-level false-alarm rate is high (docs/motion.md)
fusion: {strategy: max}
