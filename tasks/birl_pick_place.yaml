# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
#
# Real Baxter pick and place of the BIRL lab (birlrobotics/HMM): ROS 1 bags with the skill tag,
# joint states, the right wrist's force-torque sensor and the gripper finger, all at about 100 Hz.
# Import a bag with: taskmon import-bag BAG --mapping birl_baxter --out TRIAL_DIR
# Bounds below were measured on the nine nominal fixture bags (docs/tasks.md lists the numbers).
# The force-torque sensor's zero differs between recording days (+17 N on z on day 1), so every
# force bound is on the tared signal (value minus the value at the start of the trial).
schema_version: 1
task: birl_pick_place
description: >
  Baxter picks an object from the table with its right arm, lifts it, carries it to the place pose,
  puts it down and releases it, then returns to idle. No camera: the monitor ticks on the ~100 Hz
  skill tag.
source: >
  BIRL Baxter pick-and-place recordings (birlrobotics/HMM, BSD-3-Clause), the fixtures in
  shared/fixtures/real/birl_baxter_pick_place. Skill ids are the recorded /tag_multimodal tag;
  skill names come from the data (force and gripper per tag), not from documentation. Failure
  modes follow thesis ch. 2 (execution failures of pick and place) and the anomalous bag
  (a person collided with the hand).
robot:
  name: baxter
  urdf: example-robot-data:baxter
  base_frame: base
  end_effector_frame: right_gripper
  gripper_thresholds: [0.015, 0.019]   # r_gripper_l_finger_joint: ~0.0208 open, ~0.011 on the object
modalities: [joints, wrench, gripper]

actions:
  - id: 0
    name: idle
    description: Arm at rest before the task starts and after it ends (the tag is 0 at both ends).
    relevant: false
    expectations:
      - name: idle_gripper_open
        signal: gripper
        below: 0.25
        when: at_end
        description: the gripper is open when the robot starts (and ends) the task

  - id: 1
    name: approach
    description: The arm moves the open gripper to the object.
    duration: {min: 2.0, max: 8.0}         # measured 4.1-4.3 s
    expectations:
      - name: approach_gripper_open
        signal: gripper
        below: 0.25
        description: the gripper stays open while approaching
      - name: approach_force_quiet
        signal: wrench.fz
        tare: true
        above: -6.0
        below: 6.0
        description: nothing touches the hand while it moves through free space (measured -3.3..3.9 N)

  - id: 2
    name: grasp
    description: The gripper descends around the object and closes on it.
    duration: {min: 3.0, max: 12.0}        # measured 6.2 s
    expectations:
      - name: grasp_force_bounded
        signal: force
        tare: true
        below: 20.0
        description: no hard impact while grasping (pressing on the object reaches about 8 N)

  - id: 5
    name: lift
    description: The closed gripper lifts the object off the table.
    duration: {min: 2.0, max: 8.0}         # measured 4.1-4.3 s
    expectations:
      - name: lift_gripper_closed
        signal: gripper
        above: 0.25
        when: at_end
        description: the gripper is closed on the object once lifted (fully open means it missed)
      - name: lift_weight_felt
        signal: wrench.fz
        tare: true
        above: 4.0
        when: eventually
        within_s: 4.5
        description: the wrist feels the object's weight, about 8 N on z (measured 6.6-10 N peaks)

  - id: 3
    name: carry
    description: The arm carries the object to the place pose.
    duration: {min: 2.0, max: 8.0}         # measured 4.1-4.3 s
    expectations:
      - name: carry_gripper_closed
        signal: gripper
        above: 0.25
        description: the gripper holds the object all the way
      - name: carry_holding_weight
        signal: wrench.fz
        tare: true
        above: 3.0
        after_s: 0.3
        description: the object's weight stays on the wrist (measured at least 4.9 N); losing it means a drop

  - id: 4
    name: place
    description: The arm lowers the object onto the table and opens the gripper.
    duration: {min: 5.0, max: 15.0}        # measured 9.2-9.4 s
    expectations:
      - name: place_released
        signal: gripper
        below: 0.25
        when: at_end
        description: the gripper is open again at the end of the place
      - name: place_weight_gone
        signal: wrench.fz
        tare: true
        below: 4.0
        when: at_end
        description: the object rests on the table, no more weight on the wrist

action_graph:
  start: [idle]
  edges:
    - [idle, approach]
    - [approach, grasp]
    - [grasp, lift]
    - [lift, carry]
    - [carry, place]
    - [place, idle]
  end: [idle]

failure_modes:
  - name: collision
    class_id: 1
    actions: [approach, grasp, lift, carry, place]
    description: >
      Something hit the arm or the hand (in the fixture a person collided with the hand): the
      force-torque signal leaves its usual course for this skill.
    recovery: Stop the arm, check the workspace is clear of people, then resume from the current skill.
    signatures: [approach_force_quiet, grasp_force_bounded, hmm]
  - name: object_dropped
    class_id: 2
    actions: [lift, carry, place]
    description: The object slipped out of the gripper while lifting or carrying; its weight vanished from the wrist.
    recovery: Look for the object near the carry path and pick it up again.
    signatures: [carry_holding_weight, carry_gripper_closed]
  - name: grasp_missed
    class_id: 3
    actions: [grasp, lift]
    description: The gripper closed beside the object or fully closed on nothing; the lift feels no weight.
    recovery: Re-estimate the object pose and retry the grasp.
    signatures: [lift_weight_felt, lift_gripper_closed]
  - name: release_failed
    class_id: 4
    actions: [place]
    description: The gripper did not open at the place pose; the object is still held.
    recovery: Command the gripper open again; check the gripper for faults.
    signatures: [place_released, place_weight_gone]

detectors:
  - type: expectations
  - type: hmm
    config:
      # Only the high-passed wrench: impacts are transients, while force levels, torque offsets and the
      # gripper's closing time differ between recording days (docs/hmm.md shows the numbers).
      signals: [wrench_hp]
      n_states: 5
      margin: 1.25   # threshold 2.25x as far above the nominal median as held-out nominal maxima (other days)
      actions: [approach, grasp, lift, carry, place]   # idle is not part of the task's failure modes
  - type: predicate_chain   # Markov chain per action over its expectations' predicates (Hegemann et al.)
fusion:
  strategy: max
