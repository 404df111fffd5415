# yaml-language-server: $schema=../taskmon/schemas/task.schema.json
#
# The FAILURE dataset's Baxter manipulation tasks (thesis sec. 3.3 and 6.3): push, pick and place,
# pour, place in a container, put on top. Each execution is approach / act / retract, watched by
# the head camera. The FINO-Net sample clips in shared/fixtures/real/fino_net load as trials of
# this task (224x224, about 10 fps, no sensors, no action boundaries).
schema_version: 1
task: failure_baxter
description: >
  A Baxter robot approaches an object, performs the manipulation (push, place, pour, put in,
  put on) and retracts its arm; the outcome is success or failure of the manipulation.
source: >
  FAILURE dataset (Inceoglu et al., FINO-Net, IROS 2021; ref. [9] of the thesis), 229 executions of
  five tasks with binary labels (1 = failure); actions {Approach, Act, Retract} as annotated in
  thesis sec. 6.3. Example failures (Fig. 3.7): the object falls, misses the container or is pushed
  off course.
robot:
  name: baxter
  urdf: example-robot-data:baxter
  camera:
    frame: head_camera
    width: 224     # the clips are resized to 224x224
    height: 224
    intrinsics: {fx: 200.0, fy: 200.0, cx: 112.0, cy: 112.0}  # nominal, for the resized clips
    fps: 10.0
modalities: [video]

actions:
  - id: 0
    name: approach
    description: The arm moves to the object.
    duration: {min: 0.5, max: 20.0}
    relevant: false
    rois:
      - {name: workspace, box: [16, 48, 208, 224]}
    motions:
      camera: static
      body_visible: true
  - id: 1
    name: act
    description: The manipulation itself (push, place, pour, put in, put on).
    duration: {min: 0.5, max: 20.0}
    rois:
      - {name: workspace, box: [16, 48, 208, 224]}
    motions:
      camera: static
      body_visible: true
      scene:
        - {roi: workspace, expected: some}
  - id: 2
    name: retract
    description: The arm moves back; the object should stay where the act left it.
    duration: {min: 0.5, max: 20.0}
    rois:
      - {name: workspace, box: [16, 48, 208, 224]}
    motions:
      camera: static
      body_visible: true

action_graph:
  start: [approach]
  edges:
    - [approach, act]
    - [act, retract]
  end: [retract]

failure_modes:
  - name: manipulation_failed
    class_id: 1
    actions: [act, retract]
    description: >
      The manipulation did not reach its goal: the object fell or toppled, missed the container or
      the object below, spilled, or was pushed off course.
    recovery: Reset the object and retry the manipulation; check the object pose estimate first.
    signatures: [video_classifier, flow_prediction]

detectors:
  - type: expectations
fusion:
  strategy: max
