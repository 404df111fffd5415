"""Object evidence in the operator report: a violated object expectation's number against its threshold, the
boxes it read drawn on the key frames, on simulated armbench_pick_place trials whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.expectations import ExpectationDetector

from taskmon.monitor.offline import monitor_trial
from taskmon.report.html import (
    OBJECT_RED,
    TARGET_AMBER,
    _with_regions,
    evidence_traces,
    key_frame_list,
    render_html,
    stories,
    story_html,
    violated_object_checks,
)
from taskmon.report.model import Report
from taskmon.report.traces import TraceRecorder, object_boxes
from taskmon.report.video import write_annotated_video
from taskmon.simulator.dataset import simulate_trial
from taskmon.task.loading import load_task

INSIDE = "item_in_destination"  # at_end: the item at least 80 % inside the destination container


@pytest.fixture(scope="module")
def pick():
    task = load_task("armbench_pick_place")
    out = {}
    for failure in ("placed_beside", None):
        trial = simulate_trial(task, 0, failure, video=True)
        out[failure] = (monitor_trial(task, [ExpectationDetector(task)], trial, with_frames=True), trial)
    return out


def test_object_checks_are_traced_as_their_predicates_number_against_the_threshold(pick):
    report, trial = pick["placed_beside"]
    traces = {t.name: t for t in report.traces}
    inside, near = traces[INSIDE], traces["item_in_gripper"]
    assert (inside.label, inside.unit, inside.kind, inside.when) == (
        "object inside destination_container", "fraction", "bound", "at_end")
    assert set(inside.lower) == {0.8} and set(inside.upper) == {None} and inside.actions == ["place"]
    assert (near.label, near.unit) == ("object gap to end_effector", "px") and set(near.upper) == {10.0}  # within_px: 10
    # the item ends the place beside the container: its last inside fraction is under the threshold,
    # and it is the value the violation reports
    assert inside.values[-1] < 0.8
    # every sample carries the boxes the check read: the object's and the container's, in the frame's pixels
    frame = int(next(iter(inside.objects)))
    assert set(inside.objects[str(frame)]) == {"object", "destination_container"}
    assert inside.image_size == [trial.frames[0].shape[1], trial.frames[0].shape[0]]
    item = inside.objects[str(frame)]["object"]
    assert item == pytest.approx([float(v) for v in trial.object_boxes["object"][frame]], abs=0.05)  # 0.1 px


def test_a_placed_beside_report_plots_the_inside_fraction_with_the_violation_marked(pick):
    report, trial = pick["placed_beside"]
    (failure, consequences), = stories(report)
    assert failure.verdict == "placed_beside" and failure.name == "place"
    end = max([failure.end] + [c.end for c in consequences])
    shown = [t.name for t in evidence_traces(report, failure.start, end)]
    assert shown == [INSIDE, "item_stays_in_destination"]
    story = story_html(report, failure, consequences, 0.0)
    assert "<b>object inside destination_container</b> in fraction · object expectation" in story
    assert "expected above 0.8 fraction at the end of the action" in story
    # at_end: exactly one red dot for it (its last sample), marked as out at the end
    inside_figure = story.split(f"<code>{INSIDE}</code>")[1].split("</figure>")[0]
    assert inside_figure.count('class="violation"') == 1 and "out at the end at t = " in inside_figure


def test_the_key_frames_of_the_failure_outline_the_object_and_its_container(pick):
    report, trial = pick["placed_beside"]
    (failure, _), = stories(report)
    onset = failure.onset_frame
    assert onset is not None and onset in [f for f, _, _ in key_frame_list(report)]
    t = float(trial.frame_times[onset])
    assert violated_object_checks(report, t) == {INSIDE, "item_stays_in_destination"}
    raw = np.asarray(trial.frames[onset])
    drawn = _with_regions(report, onset, raw, t)
    (_, boxes), *_ = [(tr, b) for tr, b in object_boxes(report, onset) if tr.name == INSIDE]
    for name, colour in (("object", OBJECT_RED), ("destination_container", TARGET_AMBER)):
        x0, y0, x1, y1 = (int(v) for v in boxes[name])
        x0, y0 = max(x0, 0), max(y0, 0)
        assert tuple(drawn[y0 + 1, (x0 + x1) // 2]) == colour  # its top edge, in its colour
    # the pick, long before the failure, is drawn as recorded
    assert np.array_equal(_with_regions(report, 1, np.asarray(trial.frames[1]), float(trial.frame_times[1])),
                          np.asarray(trial.frames[1]))


def test_a_nominal_pick_and_place_report_has_no_object_plot_and_no_boxes(pick):
    report, trial = pick[None]
    assert any(t.objects for t in report.traces)  # the checks ran and were traced
    assert stories(report) == [] and evidence_traces(report, report.actions[0].start, report.actions[-1].end) == []
    html = render_html(report, trial)
    assert "object expectation" not in html and 'class="violation"' not in html
    for frame, _, _ in key_frame_list(report):
        image = np.asarray(trial.frames[frame])
        assert np.array_equal(_with_regions(report, frame, image, float(trial.frame_times[frame])), image)


def test_object_boxes_survive_saving_the_report(pick):
    report, _ = pick["placed_beside"]
    again = Report.model_validate_json(report.model_dump_json())
    assert {t.name: t.objects for t in again.traces} == {t.name: t.objects for t in report.traces}


def test_the_recorder_keeps_well_formed_object_boxes_only():
    recorder = TraceRecorder()
    good = {"name": "in_bin", "value": 0.5, "unit": "fraction", "above": 0.8, "size": [64, 48],
            "objects": {"item": [1, 2, 3, 4], "bin": [0, 0, 10, "x"], "lid": [1, 2]}}
    recorder.add("expectations", 0.0, 7, {"traces": [good]}, "place")
    recorder.add("expectations", 0.1, 8, {"traces": [{**good, "objects": "not boxes"}]}, "place")
    trace, = recorder.traces()
    assert trace.objects == {"7": {"item": [1.0, 2.0, 3.0, 4.0]}} and trace.image_size == [64, 48]
    assert trace.boxes == {} and recorder.malformed == 0


def test_the_story_says_when_the_learned_identifier_overrode_the_task_models_ranking(pick):
    report, _ = pick["placed_beside"]
    (failure, consequences), = stories(report)
    assert "overrode" not in story_html(report, failure, consequences, 0.0)
    learned = failure.model_copy(update={"identified_by": "learned", "symbolic_verdict": "open"})
    text = story_html(report, learned, consequences, 0.0)
    assert text.count("overrode") == 1 and "which named <b>open</b>" in text
    agreed = failure.model_copy(update={"identified_by": "learned", "symbolic_verdict": "placed_beside"})
    assert "overrode" not in story_html(report, agreed, consequences, 0.0)


@pytest.fixture(scope="module")
def small_without_frames():
    """A trial recorded at half the task camera's size, monitored without reading its frames (the expectation
    detector needs none): the boxes are in the recording's pixels and the report must not scale them."""
    task = load_task("armbench_pick_place")
    trial = simulate_trial(task, 0, "placed_beside", size=(160, 120), video=True)
    return monitor_trial(task, [ExpectationDetector(task)], trial, with_frames=False), trial


@pytest.mark.parametrize("case", ["camera_size", "half_size_without_frames"])
def test_the_annotated_video_outlines_the_object_over_the_failure(pick, small_without_frames, case, tmp_path):
    import cv2

    report, trial = pick["placed_beside"] if case == "camera_size" else small_without_frames
    inside = next(t for t in report.traces if t.name == INSIDE)
    assert inside.image_size == ([320, 240] if case == "camera_size" else None)
    (failure, _), = stories(report)
    onset = failure.onset_frame
    path = write_annotated_video(report, trial, tmp_path / "annotated.mp4")
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, image = capture.read()
        if not ok:
            break
        frames.append(image)
    assert len(frames) == trial.n_frames
    scale = frames[0].shape[1] / trial.frames[0].shape[1]  # the video is at least 320 wide
    banner = frames[0].shape[0] - 28 - round(trial.frames[0].shape[0] * scale)  # the image: banner to strip
    (_, boxes), *_ = [(tr, b) for tr, b in object_boxes(report, onset) if tr.name == INSIDE]
    x0, y0, x1, _ = (int(v) for v in boxes["object"])

    def redness(image: np.ndarray, row: int, s: float) -> float:  # BGR: red over the larger of green and blue
        edge = image[row, int(x0 * s) + 2:int(x1 * s) - 2].astype(float)
        return float(np.mean(edge[:, 2] - np.maximum(edge[:, 0], edge[:, 1])))

    assert redness(frames[onset], banner + int(y0 * scale) + 1, scale) > 60  # the object's top edge, in red
    raw = cv2.cvtColor(np.asarray(trial.frames[onset]), cv2.COLOR_RGB2BGR)
    assert redness(raw, y0, 1.0) < 20  # what the camera saw there is not red
    key = _with_regions(report, onset, np.asarray(trial.frames[onset]), float(trial.frame_times[onset]))
    assert tuple(key[max(y0, 0) + 1, (x0 + x1) // 2]) == OBJECT_RED  # and on the key frame, at its own size
