"""The HTML report renders the timeline, the scores and the explanation; the annotated video has every frame."""

from __future__ import annotations

import re

import numpy as np
import pytest
from taskmon_plugins.expectations import ExpectationDetector

from taskmon.monitor.offline import monitor_trial
from taskmon.report.html import key_frame_list, write_html, write_index
from taskmon.report.video import write_annotated_video
from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, WRENCH, FrameSource, Labels, Stream, Trial


def task() -> TaskModel:
    return TaskModel.model_validate({
        "schema_version": 1, "task": "carry_book", "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["video", "wrench", "gripper"],
        "actions": [{"id": 0, "name": "approach"}, {"id": 1, "name": "grasp"},
                    {"id": 2, "name": "carry", "expectations": [
                        {"name": "holding", "signal": "gripper", "above": 0.25},
                        {"name": "book_weight", "signal": "wrench.fz", "above": 3.0}]},
                    {"id": 3, "name": "place"}],
        "failure_modes": [{"name": "drop", "class_id": 1, "actions": ["carry"],
                           "description": "the book slipped out of the gripper",
                           "recovery": "stop, look for the book on the floor and grasp it again",
                           "signatures": ["holding", "book_weight"]}],
        "detectors": [{"type": "expectations"}],
    })


def trial(drop: bool) -> Trial:
    n = 60
    times = np.arange(n) / 10
    actions = np.repeat([0, 1, 2, 3], [15, 10, 25, 10])
    gripper = np.where(actions >= 2, 0.5, -0.5)
    fz = np.where(actions == 2, 8.0, 0.0)
    if drop:
        gripper[38:50] = -0.5
        fz[38:50] = 0.5
    wrench = np.zeros((n, 6))
    wrench[:, 2] = fz
    frames = np.zeros((n, 48, 64, 3), dtype=np.uint8)
    frames[:, :, :, 1] = (np.arange(n) * 4)[:, None, None]
    return Trial(name="drop_01" if drop else "ok_01", frame_times=times, actions=actions,
                 frames=FrameSource.from_array(frames),
                 streams={GRIPPER: Stream(times, gripper), WRENCH: Stream(times, wrench)},
                 labels=Labels(outcome=1 if drop else 0, outcome_name="drop" if drop else "nominal"))


def monitored() -> dict:
    """drop -> (report, trial): the toy task's two trials, monitored by its expectations."""
    t = task()
    out = {}
    for drop in (True, False):
        tr = trial(drop)
        out[drop] = (monitor_trial(t, [ExpectationDetector(t)], tr), tr)
    return out


@pytest.fixture(scope="module")
def reports():
    return monitored()


def test_html_has_timeline_scores_explanation_and_key_frames(reports, tmp_path):
    report, tr = reports[True]
    assert report.verdict == "drop"
    path = write_html(report, tr, tmp_path)
    text = path.read_text()
    assert path.name == "report.html"
    # the explanation in plain words, with the recovery hint
    assert "stop, look for the book on the floor and grasp it again" in text
    assert "gripper = -0.50, expected above 0.25" in text
    assert "drop during “carry” at t = 3.80 s" in text
    # the timeline: one band per action, the failed one outlined in red, named
    bands = re.findall(r'<rect x="[\d.]+" y="24" width="[\d.]+" height="34" fill="(#[0-9a-f]{6})"'
                       r'( stroke="#d62828")?', text)
    assert len(bands) == 4 and [bool(b[1]) for b in bands] == [False, False, True, False]
    assert ">carry</text>" in text
    # score curves with a threshold per panel (fused + 1 detector)
    assert text.count('class="threshold"') == 2 + 2 and "<polyline" in text  # + the bound of each violated signal
    # key frames as embedded JPEG at the onset and action boundaries, no external resources
    assert text.count("data:image/jpeg;base64,") == len(key_frame_list(report)) >= 5
    assert not re.search(r'(src|href)="https?:', text) and not re.search(r"<script[^>]* src=", text)
    assert "Ground truth recorded with the trial: <b>drop</b> ✔ agrees" in text


def test_key_frames_start_with_the_onset(reports):
    report, _ = reports[True]
    frames = key_frame_list(report)
    onset = [f for f, _, is_onset in frames if is_onset]
    assert onset == [38]
    assert {15, 24, 25, 49} <= {f for f, _, _ in frames}


def test_nominal_report_and_index(reports, tmp_path):
    report, tr = reports[False]
    text = write_html(report, tr, tmp_path / "ok").read_text()
    assert "All 4 actions ran as expected." in text and 'stroke="#d62828" stroke-width="3"' not in text
    bad, bad_trial = reports[True]
    index = write_index([(bad, "drop/report.html"), (report, "ok/report.html")], tmp_path).read_text()
    assert 'href="drop/report.html"' in index and 'href="ok/report.html"' in index
    assert "2 trials, 1 with a failure" in index and "agrees with the ground truth in 2/2" in index


def test_report_without_video_or_scores_still_renders(reports, tmp_path):
    report, tr = reports[True]
    tr = trial(True)
    tr.frames = None
    bare = report.model_copy(update={"scores": None})
    text = write_html(bare, tr, tmp_path).read_text()
    assert "no key frames" in text and "No score timeline" in text


@pytest.mark.parametrize("suffix", [".webm", ".mp4"])
def test_annotated_video_has_the_trials_frame_count(reports, tmp_path, suffix):
    import cv2

    for drop in (True, False):
        report, tr = reports[drop]
        path = write_annotated_video(report, tr, tmp_path / f"{tr.name}{suffix}")
        if suffix == ".webm":
            assert path.read_bytes()[:4] == b"\x1a\x45\xdf\xa3"  # EBML: a WebM browsers play
        capture = cv2.VideoCapture(str(path))
        count = 0
        last = None
        while True:
            ok, image = capture.read()
            if not ok:
                break
            count += 1
            if count == 45:
                last = image
        capture.release()
        assert count == tr.n_frames
        # after the onset (frame 38) the verdict badge at the top right is red
        b, g, r = last[18, last.shape[1] - 12].astype(int)
        assert (r > 150 and g < 90) == drop


def test_long_score_curves_are_decimated_keeping_the_peaks():
    from taskmon.report.html import decimate

    times = np.arange(100_000) / 30.0
    values = np.zeros(100_000)
    values[54_321] = 3.5
    t, v = decimate(times, [None if i % 7 == 0 else x for i, x in enumerate(values)], max_points=1000)
    assert len(t) == len(v) == 1000
    assert max(x for x in v if x is not None) == 3.5
    assert t[0] == 0.0 and t == sorted(t)


def test_report_and_video_writes_are_atomic(reports, tmp_path, monkeypatch):
    """A full disk while renaming keeps the old report.html; a video cut short never reaches its final path."""
    import errno
    import os

    from taskmon.errors import TaskmonError

    report, tr = reports[True]
    path = write_html(report, tr, tmp_path)
    before = path.read_text()
    video = write_annotated_video(report, tr, tmp_path / "video.webm")
    video_bytes = video.read_bytes()

    def full(*_):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(TaskmonError, match=f"^{re.escape(str(path))}: cannot write, disk full"):
        write_html(report.model_copy(update={"scores": None}), tr, tmp_path)
    with pytest.raises(TaskmonError, match=f"^{re.escape(str(video))}: cannot write, disk full"):
        write_annotated_video(report, tr, video)
    monkeypatch.undo()
    assert path.read_text() == before and video.read_bytes() == video_bytes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html", "video.webm"]
