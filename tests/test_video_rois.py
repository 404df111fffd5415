"""Per-action ROI crops of the video classifier."""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.video import rois as r
from taskmon_plugins.video.clips import prepare_frames
from taskmon_plugins.video.toy import DESTINATION, SOURCE, toy_task, toy_trial

from taskmon.errors import TaskModelError
from taskmon.task.model import BoxROI, ObjectROI


def test_box_roi_is_clipped_to_the_image():
    assert r.roi_box(BoxROI(name="b", box=(-5, 10, 50, 300)), {}, 100, 80) == (0, 10, 50, 80)


def test_object_roi_union_along_axes_with_margin_ignores_unseen_frames():
    boxes = {"a": np.array([[10, 20, 30, 40], [np.nan] * 4, [50, 25, 60, 45]]),
             "b": np.array([[70, 30, 80, 35]] * 3)}
    x = ObjectROI(name="x", objects=["a", "b"], axis="x", margin=2)
    assert r.roi_box(x, boxes, 100, 80) == (8, 0, 82, 80)
    y = ObjectROI(name="y", objects=["a"], axis="y")
    assert r.roi_box(y, boxes, 100, 80) == (0, 20, 100, 45)
    xy = ObjectROI(name="xy", objects=["a"], axis="xy", margin=1)
    assert r.roi_box(xy, boxes, 100, 80) == (9, 19, 61, 46)


def test_object_roi_without_any_sighting_gives_none_and_full_frame_crop():
    roi = ObjectROI(name="x", objects=["ghost"], axis="x")
    assert r.roi_box(roi, {"a": np.zeros((2, 4))}, 100, 80) is None
    assert r.roi_box(roi, {"ghost": np.full((3, 4), np.nan)}, 100, 80) is None
    assert r.segment_box([roi], {}, 100, 80) == (0, 0, 100, 80)


def test_crop_boxes_constant_per_action_run_and_from_that_run_only():
    task = toy_task()
    rois = r.action_crop_rois(task)
    trial = toy_trial(0, np.random.default_rng(0), lengths=(5, 6, 10, 5, 6, 4))
    boxes = r.crop_boxes(trial.actions, trial.n_frames, rois, trial.object_boxes, 128, 96)
    # Idle (0) and PostIdle (5) have no ROI: full frame
    assert (boxes[trial.actions == 0] == [0, 0, 128, 96]).all()
    assert (boxes[trial.actions == 5] == [0, 0, 128, 96]).all()
    for action in (1, 2, 3, 4):
        run = boxes[trial.actions == action]
        assert (run == run[0]).all()
        assert run[0][1] == 0 and run[0][3] == 96  # axis x: full height
    wait = boxes[trial.actions == 3][0]
    ee = trial.object_boxes["end_effector"][trial.actions == 3]
    assert wait[0] == min(DESTINATION[0], int(np.floor(ee[:, 0].min()))) - 4
    move = boxes[trial.actions == 2][0]
    assert move[0] <= SOURCE[0] and move[2] >= ee[:, 2].max()  # moves from source towards destination
    half = r.crop_boxes(trial.actions, trial.n_frames, rois, trial.object_boxes, 64, 48, scale=0.5)
    assert abs(int(half[trial.actions == 3][0][0]) - int(np.floor((DESTINATION[0] - 4 * 2) / 2))) <= 3


def test_rois_selection_errors_name_action_and_roi():
    task = toy_task()
    with pytest.raises(TaskModelError, match="no action 'Carry'"):
        r.action_crop_rois(task, {"Carry": ["x"]})
    with pytest.raises(TaskModelError, match="no ROI named 'nope'"):
        r.action_crop_rois(task, {"Wait": ["nope"]})
    chosen = r.action_crop_rois(task, {"Wait": []})
    assert 3 not in chosen and 4 in chosen


def test_crop_resize_and_downscale_shapes():
    frame = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    assert r.crop_resize(frame, (100, 0, 300, 480), 32).shape == (32, 32, 3)
    scale = r.buffer_scale(640, 480, 256)
    assert scale == pytest.approx(0.4)
    assert r.downscale(frame, scale).shape == (192, 256, 3)
    assert r.downscale(frame[:100, :100], 1.0).shape == (100, 100, 3)


def test_prepared_crops_show_the_roi_not_the_whole_image():
    task = toy_task()
    trial = toy_trial(0, np.random.default_rng(2))
    frames = [trial.frames[i] for i in range(trial.n_frames)]
    crops, boxes, small = prepare_frames(frames, trial.actions, r.action_crop_rois(task), trial.object_boxes,
                                         32, 256, crop=True)
    full, full_boxes, _ = prepare_frames(frames, trial.actions, r.action_crop_rois(task), trial.object_boxes,
                                         32, 256, crop=False)
    assert crops.shape == full.shape == (trial.n_frames, 32, 32, 3)
    assert (full_boxes == [0, 0, 128, 96]).all()
    i = int(np.flatnonzero(trial.actions == 3)[0])
    assert boxes[i][2] - boxes[i][0] < 128
    assert not np.array_equal(crops[i], full[i])
    idle = int(np.flatnonzero(trial.actions == 0)[0])
    assert np.array_equal(crops[idle], full[idle])
