# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
schema_version: 1
task: bookshelf_place
description: >
  The robot stands in front of a bookshelf holding a book, moves it to a gap on the middle board
  (lifting its torso and tilting its head, so the head camera moves), pushes it in, releases it and
  pulls its arm back.
source: >
  Thesis chapter 4 (the Bookshelf dataset, section 4.2 and Appendix A): a Toyota HSR places a book on a
  shelf; anomalies are books falling off the shelf, books on the shelf disturbed, camera occlusions and
  external disturbances of the robot. Simulated by `taskmon simulate --task bookshelf_place`.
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
objects: [book, shelf, end_effector]
actions:
  - id: 0
    name: approach
    description: Move the held book from the body to just in front of the gap on the shelf.
    duration: {min: 1.2, max: 3.0}
    rois:
      - {name: book, objects: [book, end_effector], axis: xy, margin: 12}
      - {name: shelf, box: [0, 0, 320, 110]}
    motions:
      camera: moving
      scene:
        - {roi: shelf, expected: none}
    expectations:
      - name: holding_book_force
        signal: wrench.fz
        above: 1.8
        after_s: 0.2
        description: The book's weight hangs on the wrist while it is carried.
      - name: holding_book_gripper
        signal: gripper
        above: -0.25
        below: 0.25
        description: The gripper is partially closed (on the book), neither open nor fully closed.
      - name: book_in_gripper
        object: book
        predicate: near
        to: end_effector
        within_px: 10
        description: The book moves with the gripper (its box touches the gripper's); a push shakes both alike.
      - name: no_bump
        signal: wrench.fy
        above: -3.0
        below: 3.0
        tare: true
        description: No sideways force on the wrist while the book is carried (nobody bumps into the arm); the
          carry itself stays within 1 N.
  - id: 1
    name: place
    description: Push the book into the gap and set it down on the board.
    duration: {min: 0.6, max: 1.6}
    rois:
      - {name: book, objects: [book, end_effector], axis: xy, margin: 12}
      # the books beside the one being placed: around it, without the book and the gripper themselves
      - {name: neighbours, objects: [book], axis: xy, margin: 20, exclude: [book, end_effector]}
    motions:
      camera: static
      scene:
        - {roi: neighbours, expected: none}
    expectations:
      - name: placing_gripper
        signal: gripper
        above: -0.25
        below: 0.25
        description: The book stays in the gripper until it is released.
      - name: lateral_contact
        signal: wrench.fy
        above: -2.5
        below: 2.5
        description: No sideways force on the book (it slides into the gap without pushing other books).
      - name: book_in_gripper
        object: book
        predicate: near
        to: end_effector
        within_px: 10
        description: The book is still in the gripper while it is pushed into the gap.
  - id: 2
    name: release
    description: Open the gripper, leaving the book on the board.
    duration: {min: 0.3, max: 1.0}
    rois:
      - {name: book, objects: [book], axis: xy, margin: 12}
    motions:
      camera: static
      scene:
        - {roi: book, expected: none}
    expectations:
      - name: gripper_opens
        signal: gripper
        below: -0.25
        when: eventually
        within_s: 1.0
        description: The gripper opens.
      - name: book_stays_put
        object: book
        predicate: still
        within_px: 6
        description: The book does not move while the gripper lets go of it (the camera is still).
  - id: 3
    name: retract
    description: Pull the arm back out of the shelf and tuck it in; the torso goes down.
    duration: {min: 1.0, max: 2.5}
    rois:
      - {name: book, objects: [book], axis: xy, margin: 12}
      - {name: shelf, box: [0, 0, 320, 110]}
    motions:
      camera: moving
      scene:
        - {roi: book, expected: none}
    expectations:
      - name: book_left_on_shelf
        signal: wrench.fz
        below: 1.8
        when: at_end
        description: Nothing hangs on the wrist any more once the arm is back.
      - name: book_in_view
        object: book
        predicate: visible
        fraction: 0.5
        description: The book stays on the shelf, in view, while the arm retracts (a book that falls off the
          shelf drops out of the image).
action_graph:
  start: [approach]
  end: [retract]
failure_modes:
  - name: book_falls
    class_id: 1
    actions: [release, retract]
    description: The book was left too close to the edge of the board, tipped over and fell off the shelf.
    recovery: Pick the book up and place it again, pushed deeper into the gap.
    signatures: [book_in_view, book_stays_put, flow_prediction, motion_expectation, unexpected_motion:book]
    persists: true
  - name: books_disturbed
    class_id: 2
    actions: [place]
    description: The gap was too narrow; pushing the book in knocked the neighbouring books over.
    recovery: Straighten the neighbouring books; widen the gap or choose another one before placing.
    signatures: [lateral_contact, flow_prediction, motion_expectation, unexpected_motion:neighbours]
    persists: true
  - name: book_dropped
    class_id: 3
    actions: [approach]
    description: The book slipped out of the gripper while the arm was moving towards the shelf.
    recovery: Stop, find the book on the floor and grasp it again with a firmer grip.
    signatures: [book_in_gripper, holding_book_force, holding_book_gripper, placing_gripper, unexpected_motion:book]
    persists: true
  - name: external_push
    class_id: 4
    actions: [approach, place]
    description: Something bumped into the robot; the arm and the head deviated from the commanded motion.
    recovery: Check the surroundings for people or obstacles, then resume from the approach.
    signatures: [no_bump, body_residual, camera_residual, motion_expectation, unexpected_motion:shelf]
  - name: camera_occluded
    class_id: 5
    actions: [approach, place, release, retract]
    description: Something covered the head camera, so the robot could not see the shelf.
    recovery: Pause until the view is clear, then check that the book is in place.
    signatures: [camera_residual, flow_prediction, motion_expectation, unexpected_motion:image]
detectors:
  - type: expectations
  # what should move where in each action (the rois and motions above), learned from nominal video;
  # wants 12 or more nominal training trials (docs/motion.md)
  - type: motion_expectation
  # the thesis' motion residuals (camera_residual, body_residual, flow_prediction) are selectable
  # here too; not on by default: their trial-level false-alarm rate is high (docs/motion.md)
# an alarm must last 0.15 s (6 frames at 30 fps): on the design seeds nominal trials flickered for at most
# 1 frame and failures lasted 9 frames or more
fusion: {strategy: max, min_duration_s: 0.15}
