# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
schema_version: 1
task: handover_h2r
description: >
  Human-to-robot handover: the robot extends its open gripper towards a person holding an object (lifting
  its torso and turning its head, so the camera moves), closes it on the object, the person lets go and
  the robot retracts its arm holding the object.
source: >
  Thesis chapter 5, the Handover Failure Detection (HFD) dataset: robot actions, human actions and
  outcome ids of Table A.5, failure modes of Table 5.1 (H2R: no approach, no release, drop), anomalous
  frames as in section 4.4.2. Simulated by `taskmon simulate --task handover_h2r`.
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
actions:
  - id: 0
    name: idle
    description: The robot waits with its gripper open, arm tucked in.
    duration: {max: 2.0}
    relevant: false
    motions:
      camera: static
    expectations:
      - name: gripper_ready
        signal: gripper
        below: -0.25
        description: The gripper is open, ready to receive.
  - id: 1
    name: approach
    description: The open gripper moves to the handover pose while the person brings the object.
    duration: {min: 0.8, max: 2.5}
    rois:
      - {name: handover, objects: [end_effector, hand], axis: xy, margin: 40}
    motions:
      camera: moving
      scene:
        - {roi: handover, expected: some}
    expectations:
      - name: gripper_open_approach
        signal: gripper
        below: -0.25
        description: The gripper stays open until the object is between the fingers.
      - name: nothing_held_yet
        signal: wrench.fz
        below: 1.8
        description: No load on the wrist yet.
      - name: object_in_hand
        object: object
        predicate: near
        to: hand
        within_px: 10
        description: The person brings the object in their hand (its box touches the hand's); a frame without
          either box is no opinion.
  - id: 2
    name: interact
    description: The person puts the object between the fingers, the gripper closes on it, the person lets go.
    duration: {min: 0.3, max: 2.5}
    rois:
      - {name: handover, objects: [end_effector, object, hand], axis: xy, margin: 40}
    motions:
      camera: static
      scene:
        - {roi: handover, expected: some}
    expectations:
      - name: object_grasped
        signal: gripper
        above: -0.25
        below: 0.25
        when: at_end
        description: The gripper has closed on the object (partially closed, not empty, not open).
      - name: object_in_hand
        object: object
        predicate: near
        to: hand
        within_px: 10
        description: The person's hand stays on the object until the gripper has closed on it (they let go as the
          arm retracts).
  - id: 3
    name: retract
    description: The arm returns to its tucked pose holding the object; the person steps back.
    duration: {min: 0.8, max: 2.0}
    rois:
      - {name: handover, objects: [end_effector, object], axis: xy, margin: 40}
    motions:
      camera: moving
    expectations:
      - name: no_tug
        signal: force
        below: 10.0
        description: Nobody pulls on the object while the arm retracts.
      - name: object_received
        signal: wrench.fz
        above: 1.8
        when: at_end
        description: The object's weight hangs on the wrist at the end of the retract.
      - name: holding_received
        signal: gripper
        above: -0.25
        below: 0.25
        when: at_end
        description: The gripper still holds the object at the end of the retract.
  - id: 4
    name: post_idle
    description: The robot waits with the object, arm tucked in.
    relevant: false
    motions:
      camera: static
action_graph:
  start: [idle]
  end: [post_idle]
failure_modes:
  # Listed drop first: when only a grasp check fails, drop and no_approach match equally and the
  # monitor picks the first; a no_approach also overstays the interact (duration_too_long).
  - name: drop
    class_id: 3
    actions: [approach, interact]
    description: The object fell before the robot could grasp it; the gripper closed on nothing.
    recovery: Pick the object up from the floor, or ask the person to pick it up and hand it over again.
    signatures: [object_in_hand, object_grasped, object_received, holding_received, flow_prediction, video_classifier,
      unexpected_motion:handover]
    persists: true
  - name: no_approach
    class_id: 1
    actions: [interact, retract]
    description: The person never came to hand the object over; the robot waited, timed out and closed its
      gripper on nothing.
    recovery: Call the person or move towards them, then open the gripper and wait again.
    signatures: [duration_too_long, object_grasped, object_received, holding_received, motion_expectation, missing_motion:handover, missing_motion:image]
    persists: true
  - name: no_release
    class_id: 2
    actions: [retract]
    description: The person did not let go of the object and pulled against the retracting arm.
    recovery: Stop retracting, keep the gripper compliant and ask the person to let go.
    signatures: [no_tug, object_received, holding_received]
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
