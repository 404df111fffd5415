# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
schema_version: 1
task: tabletop_bin_place
description: >
  A fixed-base 7-DOF arm bolted to a work table picks a box-shaped item from the table and puts it into an
  open bin beside it, watched by a camera on a tripod in front of the table (the camera does not move).
source: >
  The second simulated robot of taskmon (issue 16): `bundled:fixed_arm`, a Panda-like arm with a parallel
  gripper and a wrist force-torque sensor, and a static external camera given as a fixed frame of the URDF
  (its extrinsic calibration, base_link -> tripod_camera_optical). Failure families of table-top pick and
  place: a missed grasp, an item dropped while carried, an item put down beside the bin, a bump into the
  gripper. Simulated by `taskmon simulate --task tabletop_bin_place` (docs/simulator.md).
robot:
  name: fixed_arm
  urdf: bundled:fixed_arm
  base_frame: base_link
  end_effector_frame: end_effector
  gripper_thresholds: [0.006, 0.035]
  camera:
    # a tripod camera: a fixed frame of the URDF, so its pose is the same in every frame
    frame: tripod_camera_optical
    width: 320
    height: 240
    intrinsics: {fx: 250.0, fy: 250.0, cx: 159.5, cy: 119.5}
    fps: 30
modalities: [video, joints, wrench, gripper]
objects: [object, bin, end_effector]
actions:
  - id: 0
    name: approach
    description: Move the open gripper above the item, turned to it.
    duration: {min: 0.8, max: 1.8}
    relevant: false
    rois:
      - {name: item, objects: [object, end_effector], axis: xy, margin: 12}
    motions:
      camera: static
    expectations:
      - name: open_on_approach
        signal: gripper
        below: -0.25
        description: The gripper is open while it comes to the item.
  - id: 1
    name: grasp
    description: Lower the gripper around the item and close the fingers on it.
    duration: {min: 0.6, max: 1.3}
    rois:
      - {name: item, objects: [object, end_effector], axis: xy, margin: 12}
    motions:
      camera: static
    expectations:
      - name: item_grasped
        signal: gripper
        above: -0.25
        below: 0.25
        when: at_end
        description: The fingers stop on the item (partially closed), not fully closed on nothing.
  - id: 2
    name: lift
    description: Lift the item off the table.
    duration: {min: 0.35, max: 1.0}
    rois:
      - {name: item, objects: [object, end_effector], axis: xy, margin: 12}
    motions:
      camera: static
    expectations:
      - name: lifting_gripper
        signal: gripper
        above: -0.25
        below: 0.25
        description: The gripper stays partially closed on the item.
      - name: lifting_force
        signal: wrench.fz
        above: 1.2
        tare: true
        after_s: 0.25
        description: The item's weight hangs on the wrist once it is off the table (tared at the trial start).
      - name: item_lifted
        object: object
        predicate: near
        to: end_effector
        within_px: 6
        after_s: 0.2
        description: The item rises with the gripper.
  - id: 3
    name: carry
    description: Carry the item over to the bin.
    duration: {min: 0.8, max: 1.8}
    rois:
      - {name: item, objects: [object, end_effector], axis: xy, margin: 12}
    motions:
      camera: static
    expectations:
      - name: carrying_force
        signal: wrench.fz
        above: 1.2
        tare: true
        description: The item's weight hangs on the wrist while it is carried.
      - name: carrying_gripper
        signal: gripper
        above: -0.25
        below: 0.25
        description: The gripper stays partially closed on the item.
      - name: item_in_gripper
        object: object
        predicate: near
        to: end_effector
        within_px: 6
        description: The item moves with the gripper.
      - name: no_bump_x
        signal: wrench.fx
        above: -7.0
        below: 7.0
        tare: true
        description: No sideways force on the gripper (nothing bumps into it or into the item).
      - name: no_bump_y
        signal: wrench.fy
        above: -7.0
        below: 7.0
        tare: true
        description: No sideways force on the gripper (nothing bumps into it or into the item).
  - id: 4
    name: place
    description: Lower the item into the bin.
    duration: {min: 0.4, max: 1.0}
    rois:
      - {name: bin, objects: [bin, object], axis: xy, margin: 12}
    motions:
      camera: static
    expectations:
      - name: placing_force
        signal: wrench.fz
        above: 1.2
        tare: true
        description: The item still hangs on the wrist until it is released.
      - name: placing_gripper
        signal: gripper
        above: -0.25
        below: 0.25
        description: The gripper holds the item until it is in the bin.
      - name: item_over_bin
        object: object
        predicate: inside
        of: bin
        fraction: 0.8
        when: at_end
        description: The item is down in the bin when the arm stops lowering it.
  - id: 5
    name: release
    description: Open the gripper, leaving the item in the bin.
    duration: {min: 0.3, max: 0.9}
    rois:
      - {name: bin, objects: [bin, object], axis: xy, margin: 12}
    motions:
      camera: static
    expectations:
      - name: released
        signal: gripper
        below: -0.25
        when: eventually
        within_s: 0.8
        description: The gripper opens over the bin.
      - name: item_in_bin
        object: object
        predicate: inside
        of: bin
        fraction: 0.8
        description: The item lies in the bin while the gripper lets go of it.
  - id: 6
    name: retreat
    description: Pull the gripper up out of the bin and go back to the ready pose.
    duration: {min: 0.9, max: 2.0}
    relevant: false
    rois:
      - {name: bin, objects: [bin, object], axis: xy, margin: 12}
    motions:
      camera: static
    expectations:
      - name: nothing_carried_back
        signal: wrench.fz
        below: 1.2
        tare: true
        when: at_end
        description: Nothing hangs on the wrist once the arm is back.
      - name: item_stays_in_bin
        object: object
        predicate: inside
        of: bin
        fraction: 0.8
        description: The item stays in the bin while the arm goes back.
action_graph:
  start: [approach]
  end: [retreat]
failure_modes:
  - name: grasp_missed
    class_id: 1
    actions: [grasp, lift, carry]
    description: The gripper came down beside the item and closed on nothing; the item is still on the table.
    recovery: Locate the item again (its pose estimate was off) and retry the grasp.
    signatures: [item_grasped, lifting_gripper, lifting_force, item_lifted, carrying_force, carrying_gripper,
      item_in_gripper]
    persists: true
  - name: dropped
    class_id: 2
    actions: [carry, place]
    description: The item slipped out of the gripper while it was carried and fell onto the table.
    recovery: Pick the item up from where it fell, with a firmer or better centred grasp.
    signatures: [carrying_force, carrying_gripper, item_in_gripper, placing_force, placing_gripper]
    persists: true
  - name: placed_beside
    class_id: 3
    actions: [place, release, retreat]
    description: The item was put down on the table beside the bin, not in it.
    recovery: Pick the item up from the table and place it in the bin; check the bin's position.
    signatures: [item_over_bin, item_in_bin, item_stays_in_bin]
    persists: true
  - name: collision
    class_id: 4
    actions: [carry]
    description: Something bumped into the gripper while the item was carried; the arm swayed off its path.
    recovery: Check the surroundings for people or obstacles, then check that the item is still held.
    signatures: [no_bump_x, no_bump_y, motion_expectation]
detectors:
  - type: expectations
  # what should move where in each action (the rois above), learned from nominal video; wants 12 or more
  # nominal training trials (docs/motion.md)
  - type: motion_expectation
fusion:
  strategy: max
  min_duration_s: 0.1
  # trial-level calibration (docs/monitor.md): motion_expectation's threshold keeps all but 5 % of nominal
  # trials quiet. The frame-quantile default let 3-5 of 40 held-out nominal trials alarm (seeds 603, 604);
  # with this, 1 of 40 at the same recall (seed 604, benchmarks/init_vs_bundled.py)
  target_trial_fpr: 0.05
