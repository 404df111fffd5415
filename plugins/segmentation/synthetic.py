"""Small synthetic robot-to-human handovers for tests and benchmarks of the segmentation plugin.

Not a simulator (``taskmon.simulator`` is): just enough structure, fast
enough for a shared CPU, that each modality carries part of the outcome,
as in HFD. A 64x48 video shows the robot's gripper (dark box) carrying an
object (red square) to the middle, a hand (skin-coloured blob) coming from
the right; force-torque z carries the object's weight; the gripper opens
when the person takes the object. Outcomes: success, no approach (the
person never comes), no grasp (the person comes but does not take the
object: the gripper stays closed), drop (the gripper opens but the object
falls: visible only in the video and in the human's "dropped" action).
"""

from __future__ import annotations

import numpy as np

from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, WRENCH, WRENCH_AXES, FrameSource, Labels, Stream, Trial

ROBOT_ACTIONS = ("idle", "approach", "interact", "retract", "post_idle")
HUMAN_ACTIONS = ("idle", "approach", "interact", "retract", "post_idle", "not_released", "dropped")
OUTCOMES = ("success", "no_approach", "no_grasp", "drop")


def handover_task() -> TaskModel:
    """A robot-to-human handover task with the thesis' classes (R2H)."""
    return TaskModel.model_validate({
        "schema_version": 1,
        "task": "handover_r2h_synthetic",
        "robot": {"name": "synthetic", "urdf": "bundled:mobile_manipulator",
                  "camera": {"frame": "head_camera_optical", "width": 64, "height": 48, "fps": 15.0,
                             "intrinsics": {"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0}}},
        "modalities": ["video", "wrench", "gripper", "human_actions"],
        "actions": [{"id": i, "name": n} for i, n in enumerate(ROBOT_ACTIONS)],
        "failure_modes": [
            {"name": "no_approach", "class_id": 1, "actions": ["interact"],
             "description": "The person did not come to take the object."},
            {"name": "no_grasp", "class_id": 2, "actions": ["interact"],
             "description": "The person came but did not take the object."},
            {"name": "drop", "class_id": 3, "actions": ["interact", "retract"],
             "description": "The object fell during the handover."},
        ],
        "human_actions": [{"id": i, "name": n} for i, n in enumerate(HUMAN_ACTIONS)],
        "detectors": [{"type": "segmentation", "config": {"causal": True}}],
    })


def _durations(rng: np.random.Generator, fps: float) -> list[int]:
    seconds = [rng.uniform(0.4, 0.9), rng.uniform(1.2, 2.0), rng.uniform(1.4, 2.2), rng.uniform(1.2, 2.0),
               rng.uniform(0.4, 0.9)]
    return [max(3, int(round(s * fps))) for s in seconds]


def synthetic_handover_trial(rng: np.random.Generator, outcome: int, name: str, fps: float = 15.0,
                             size: tuple[int, int] = (64, 48), noise: float = 12.0, nuisance: float = 1.0) -> Trial:
    """One trial with video, wrench, gripper, robot and human actions and its outcome label.

    ``nuisance`` scales what varies between trials without telling the
    outcome (lighting, camera shake, a passer-by in the background, the
    force sensor's bias and noise): 0 gives an easy, clean dataset.
    """
    w, h = size
    lengths = _durations(rng, fps)
    robot = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
    m = len(robot)
    bounds = np.cumsum([0] + lengths)  # action i spans bounds[i] .. bounds[i+1]-1
    human = np.zeros(m, dtype=np.int64)
    # the person's approach starts somewhere in the robot's approach and ends in its interaction
    h_start = int(bounds[1] + rng.integers(1, max(2, lengths[1] - 2)))
    h_reach = int(min(bounds[3] - 3, bounds[2] + rng.integers(0, max(1, lengths[2] // 3))))
    release = int(min(bounds[3] - 2, h_reach + rng.integers(2, max(3, lengths[2] // 2))))
    h_leave = int(bounds[3] + rng.integers(0, max(1, lengths[3] // 3)))
    h_gone = int(min(m - 1, h_leave + rng.integers(4, 8)))
    if outcome != 1:
        human[h_start:h_reach] = 1
        human[h_reach:h_leave] = 2
        human[h_leave:h_gone] = 3
        human[h_gone:] = 4
        if outcome == 3:
            human[release:h_gone] = 6  # dropped
    # robot gripper x position (pixels) along the timeline
    home, meet = 0.15 * w, 0.45 * w
    gx = np.full(m, home)
    a0, a1, r0, r1 = bounds[1], bounds[2], bounds[3], bounds[4]
    gx[a0:a1] = np.linspace(home, meet, a1 - a0)
    gx[a1:r0] = meet
    gx[r0:r1] = np.linspace(meet, home, r1 - r0)
    hx = np.full(m, 1.1 * w)
    if outcome != 1:
        hx[h_start:h_reach] = np.linspace(1.1 * w, meet + 0.12 * w, h_reach - h_start)
        hx[h_reach:h_leave] = meet + 0.12 * w
        hx[h_leave:h_gone] = np.linspace(meet + 0.12 * w, 1.1 * w, h_gone - h_leave)
    released = outcome in (0, 3)
    gripper = np.full(m, 0.5)
    if released:
        gripper[release:release + 2] = 0.0
        gripper[release + 2:] = -0.5
    # force z: object weight while the robot holds it, a tug when the person pulls
    fz = np.full(m, -2.0)
    if released:
        fz[release:] = 0.0
    if outcome in (0, 2, 3):
        tug = slice(h_reach, min(release if released else h_leave, m))
        fz[tug] += 0.8
    wrench = np.zeros((m, 6))
    wrench[:, 2] = fz + nuisance * rng.normal(0, 0.8)  # a per-trial bias, as between recording days
    wrench += rng.normal(0, 0.25 + 0.35 * nuisance, wrench.shape)
    # object position
    ox, oy = gx + 3.0, np.full(m, 0.5 * h)
    if outcome == 0:
        ox[release:] = hx[release:] - 2.0
    if outcome == 3:
        fall = np.arange(m - release)
        ox[release:] = meet + 3.0
        oy[release:] = np.minimum(0.5 * h + 0.6 * fall ** 1.5, h - 4)
    light = 1.0 + nuisance * rng.uniform(-0.3, 0.3)
    base = light * np.linspace(60, 140, w)[None, :, None] * np.ones((h, 1, 3))
    frames = np.empty((m, h, w, 3), np.uint8)
    yy = np.arange(h)[:, None]
    xx = np.arange(w)[None, :]
    shake = np.round(nuisance * rng.normal(0, 0.7, size=(m, 2))).astype(int)
    walker = rng.random() < 0.5 * nuisance  # someone passes at the back, unrelated to the handover
    walk_y = rng.uniform(0.1, 0.25) * h
    walk_x = np.linspace(-0.2 * w, 1.2 * w, m) if rng.random() < 0.5 else np.linspace(1.2 * w, -0.2 * w, m)
    for i in range(m):
        img = base + rng.normal(0, noise, (h, w, 3))
        if walker:
            img[(yy - walk_y) ** 2 + (xx - walk_x[i]) ** 2 < 14] = (215, 165, 135)
        img[int(0.4 * h):int(0.6 * h), max(0, int(gx[i]) - 4):int(gx[i]) + 2] = (30, 30, 40)
        hand = (yy - 0.5 * h) ** 2 + (xx - hx[i]) ** 2 < 16
        img[hand] = (220, 170, 140)
        obj = (np.abs(yy - oy[i]) < 2.5) & (np.abs(xx - ox[i]) < 2.5)
        img[obj] = (200, 30, 30)
        frames[i] = np.roll(np.clip(img, 0, 255), tuple(shake[i]), axis=(0, 1))
    times = np.arange(m) / fps
    wrench_times = times - 0.004  # each reading just before its frame
    return Trial(
        name=name, frame_times=times, frames=FrameSource.from_array(frames, name),
        streams={WRENCH: Stream(wrench_times, wrench, WRENCH_AXES),
                 GRIPPER: Stream(wrench_times, gripper[:, None], ("gripper",))},
        actions=robot.astype(np.int64), human_actions=human, robot="synthetic",
        labels=Labels(outcome=int(outcome), outcome_name=OUTCOMES[outcome]), task="handover_r2h_synthetic")


def synthetic_handover_dataset(n: int, seed: int = 0, **kwargs: object) -> list[Trial]:
    """``n`` trials with the outcomes in turn (balanced), seeded."""
    rng = np.random.default_rng(seed)
    return [synthetic_handover_trial(rng, i % len(OUTCOMES), f"synthetic_{seed}_{i:03d}", **kwargs)
            for i in range(n)]
