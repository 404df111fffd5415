# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
schema_version: 1
task: armbench_pick_place
description: >
  Warehouse pick and place: the robot picks an item from a source container on its left and places it in a
  destination container on a conveyor on its right, its head following the gripper (the camera moves).
source: >
  Thesis chapter 6 and the ARMBench Video Defect dataset: actions Pick, MoveDestination, Wait, Place,
  MoveSource (section 6.1.1), per-action crops from the source container, the destination container and the
  end-effector boxes (Fig. 6.6), defects open and deconstruction (section 3.3); slip and empty grasp are
  added for a two-finger gripper. Class ids 1-3 match the ARMBench loader's labels. Simulated by
  `taskmon simulate --task armbench_pick_place` (all modes except multi_pick).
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
modalities: [video, joints, wrench, gripper]
objects: [object, source_container, destination_container, end_effector]
actions:
  - id: 0
    name: pick
    description: Reach into the source container, close the gripper on the item and lift it.
    duration: {min: 1.2, max: 3.0}
    relevant: false
    rois:
      - {name: source, objects: [source_container, end_effector], axis: x, margin: 8}
    motions:
      camera: any
    expectations:
      - name: item_grasped
        signal: gripper
        above: -0.25
        below: 0.25
        when: at_end
        description: The gripper is partially closed on the item (not empty) once it is lifted.
  - id: 1
    name: move_destination
    description: Carry the item over to the destination container.
    duration: {min: 0.6, max: 2.0}
    rois:
      - {name: source, objects: [source_container, end_effector], axis: x, margin: 8}
    motions:
      camera: moving
    expectations:
      - name: carrying_force
        signal: wrench.fz
        above: 1.2
        after_s: 0.1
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
        within_px: 10
        after_s: 0.1
        description: The item moves with the gripper while it is carried (its box touches the gripper's).
      - name: load_kept
        signal: wrench.fz
        relative_to: action_start
        change: ratio
        above: 0.65
        after_s: 0.1
        description: The wrist keeps at least 65 % of the load it carried when the move began (no part fell off;
          a part of the item weighs 40-60 % of it).
      - name: item_keeps_shape
        object: object
        predicate: keeps_size
        relative_to: end_effector
        within_fraction: 0.35
        after_s: 0.1
        description: The item's box keeps its size against the gripper's (within 35 %) while it is carried; packaging
          that opens or an item that comes apart makes it grow.
  - id: 2
    name: wait
    description: Hold the item above the destination container.
    duration: {min: 0.2, max: 1.5}
    rois:
      - {name: destination, objects: [destination_container, end_effector], axis: x, margin: 8}
    motions:
      camera: static
    expectations:
      - name: waiting_force
        signal: wrench.fz
        above: 1.2
        description: The item still hangs on the wrist.
      - name: waiting_gripper
        signal: gripper
        above: -0.25
        below: 0.25
        description: The gripper still holds the item.
      - name: item_held_waiting
        object: object
        predicate: near
        to: end_effector
        within_px: 10
        description: The item is still in the gripper.
      - name: load_kept
        signal: wrench.fz
        relative_to: action_start
        change: ratio
        above: 0.65
        description: The wrist keeps at least 65 % of the load it held when the wait began.
      - name: item_keeps_shape
        object: object
        predicate: keeps_size
        relative_to: end_effector
        within_fraction: 0.15
        description: The item's box keeps its size against the gripper's (within 15 %, as the camera holds still)
          while the robot waits.
  - id: 3
    name: place
    description: Lower the item into the destination container and open the gripper.
    duration: {min: 0.5, max: 1.5}
    rois:
      - {name: destination, objects: [destination_container, end_effector], axis: x, margin: 8}
    motions:
      camera: any
    expectations:
      - name: released
        signal: gripper
        below: -0.25
        when: eventually
        within_s: 1.5
        description: The gripper opens over the destination container.
      - name: item_in_destination
        object: object
        predicate: inside
        of: destination_container
        fraction: 0.8
        when: at_end
        description: The item lies in the destination container once it is put down.
  - id: 4
    name: move_source
    description: Return above the source container for the next pick.
    duration: {min: 0.8, max: 2.5}
    relevant: false
    rois:
      - {name: destination, objects: [destination_container, end_effector], axis: x, margin: 8}
    motions:
      camera: moving
    expectations:
      - name: nothing_carried_back
        signal: wrench.fz
        below: 1.2
        when: at_end
        description: Nothing hangs on the wrist on the way back.
      - name: item_stays_in_destination
        object: object
        predicate: inside
        of: destination_container
        fraction: 0.8
        description: The item stays in the destination container while the arm goes back to the source.
action_graph:
  start: [pick]
  end: [move_source]
failure_modes:
  - name: open
    class_id: 1
    actions: [move_destination, wait, place]
    description: The item's packaging opened while it was carried (its lid swung open).
    recovery: Put the item aside for inspection and repackaging.
    signatures: [video_classifier, item_keeps_shape]
    persists: true
  - name: deconstruction
    class_id: 2
    actions: [move_destination, wait, place]
    description: The item came apart into two pieces; one piece fell.
    recovery: Collect both pieces and send the item for inspection.
    signatures: [video_classifier, load_kept, item_keeps_shape]
    persists: true
  - name: multi_pick
    class_id: 3
    actions: [pick, move_destination]
    description: More than one item was picked at once (ARMBench image data; not simulated).
    recovery: Return the extra item to the source container.
    signatures: [video_classifier]
    persists: true
  - name: slip
    class_id: 4
    actions: [move_destination, wait]
    description: The item slipped out of the gripper while it was carried and fell.
    recovery: Pick the item up from where it fell, with a firmer or better centred grasp.
    signatures: [carrying_force, carrying_gripper, waiting_force, waiting_gripper, item_in_gripper, item_held_waiting]
    persists: true
  - name: empty_grasp
    class_id: 5
    actions: [pick]
    description: The gripper closed beside the item; the robot lifted nothing.
    recovery: Locate the item again and retry the grasp.
    signatures: [item_grasped, carrying_force, carrying_gripper, item_in_gripper]
    persists: true
  - name: placed_beside
    class_id: 6
    actions: [place, move_source]
    description: The item was put down beside the destination container, not in it.
    recovery: Pick the item up from the table and place it in the destination container; check the container's
      position.
    signatures: [item_in_destination, item_stays_in_destination]
    persists: true
detectors:
  - type: expectations
fusion: {strategy: max}
