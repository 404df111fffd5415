"""The report an operator reads: signals in physical units, one story per failure, the index, re-rendering."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from taskmon_plugins.expectations import ExpectationDetector
from test_report_html import monitored, task, trial

from taskmon.cli import main
from taskmon.monitor.offline import monitor_trial
from taskmon.pipeline.batch import VIDEO_FILE, render, rerender, write_report
from taskmon.report.html import evidence_traces, render_html, stories, write_index
from taskmon.report.model import ModeCandidate, load_report
from taskmon.report.traces import MAX_SAMPLES, TraceRecorder
from taskmon.trial.native import write_trial


@pytest.fixture(scope="module")
def reports():
    return monitored()


def test_expectation_traces_carry_the_signal_in_its_unit_against_its_bound(reports):
    report, tr = reports[True]
    traces = {t.name: t for t in report.traces}
    weight, holding = traces["book_weight"], traces["holding"]
    assert (weight.label, weight.unit, weight.kind, holding.label) == ("wrench.fz", "N", "bound", "gripper")
    carry = (tr.frame_times >= 2.5 - 1e-9) & (tr.frame_times < 5.0 - 1e-9)  # frames 25-49: where it is checked
    assert weight.times == pytest.approx(list(tr.frame_times[carry]))
    assert weight.values == pytest.approx([8.0] * 13 + [0.5] * 12)  # the drop at frame 38
    assert set(weight.lower) == {3.0} and set(weight.upper) == {None} and weight.actions == ["carry"]
    # the evidence plot of the failure marks exactly the 12 samples under the bound, for each signal
    html = render_html(report, tr)
    assert "<b>wrench.fz</b> in N" in html and "expected above 3 N" in html
    assert html.count('class="violation"') == 24
    assert "first out at t = 3.80 s" in html


def test_a_nominal_report_says_what_was_checked(reports):
    report, tr = reports[False]
    assert evidence_traces(report, 0.0, 6.0) == []
    html = render_html(report, tr)
    assert "What was checked" in html and 'class="violation"' not in html
    assert "book_weight (wrench.fz, N; in carry)" in html and "holding (gripper; in carry)" in html
    assert "60 of 60 frames scored" in html


def test_one_clock_on_the_whole_page_even_when_the_recording_does_not_start_at_zero():
    t = task()
    tr = trial(True)
    tr.frame_times = tr.frame_times + 100.0
    for stream in tr.streams.values():
        stream.times = stream.times + 100.0
    report = monitor_trial(t, [ExpectationDetector(t)], tr)
    assert report.onset == pytest.approx(103.8)
    html = render_html(report, tr)
    assert "t = 0 s is 100.000 s on the recording's clock" in html
    assert "drop during “carry” at t = 3.80 s" in html and "first out at t = 3.80 s" in html
    assert "at t=3.80 s in action &#x27;carry&#x27;" in html  # the detectors' sentences use the same clock
    assert "103.8" not in re.sub(r"<script.*?</script>|data-t[01]?=\"[^\"]*\"", "", html, flags=re.S)


def test_follow_on_alarms_fold_into_the_failure_and_runner_ups_say_why_not(reports):
    report, tr = reports[True]
    folded = report.model_copy(deep=True)
    place = folded.actions[-1]
    place.verdict, place.onset, place.onset_frame, place.contributing = "unknown_failure", 5.2, 52, ["expectations"]
    carry = folded.actions[2]
    carry.candidates = [ModeCandidate(name="drop", score=12.0, reason="signatures holding, book_weight fired"),
                        ModeCandidate(name="slip", score=1.0, reason="its signature 'grip_force' held")]
    told = stories(folded)
    assert [(f.name, [c.name for c in cs]) for f, cs in told] == [("carry", ["place"])]
    html = render_html(folded, tr)
    assert html.count('class="verdict fail story"') == 1  # one red box: the follow-on alarm is no second failure
    assert "“place” alarmed too (unknown_failure at t = 5.20 s" in html
    assert "<b>slip</b> <span class='muted'>(score 1.0)</span>: why not: its signature &#x27;grip_force&#x27; held" \
        in html
    assert "consequence of drop in “carry”" in html  # and in the actions table
    # the lead's consequence_of says it explicitly, whatever the verdict
    place.verdict, place.consequence_of = "drop", "drop in carry"
    assert [(f.name, [c.name for c in cs]) for f, cs in stories(folded)] == [("carry", ["place"])]
    place.consequence_of = None  # the same mode lasting into the next action: still one failure
    assert [(f.name, [c.name for c in cs]) for f, cs in stories(folded)] == [("carry", ["place"])]
    place.verdict = "slip"
    assert len(stories(folded)) == 2  # another named failure is a story of its own
    place.verdict = "drop"
    folded.actions[-1:-1] = [folded.actions[1].model_copy(update={"start": 4.95, "end": 4.99})]  # nominal between
    assert len(stories(folded)) == 2


def test_confidence_says_whether_it_is_calibrated(reports):
    report, tr = reports[True]
    assert "(uncalibrated score)" in render_html(report, tr)
    calibrated = report.model_copy(update={"confidence_calibrated": True})
    assert "(calibrated probability)" in render_html(calibrated, tr)


def test_long_label_is_not_clipped(reports):
    report, tr = reports[True]
    long = report.model_copy(deep=True)
    long.scores.detectors = {"motion_expectation_wrist": long.scores.detectors["expectations"]}
    html = render_html(long, tr)
    # two lines, each within the 22 characters the left margin holds at 13 px
    assert '<tspan x="162.0">motion_</tspan><tspan x="162.0" dy="15">expectation_wrist</tspan>' in html


def test_trace_recorder_is_bounded_and_ignores_malformed_items():
    recorder = TraceRecorder()
    for i in range(3 * MAX_SAMPLES):
        recorder.add("d", i * 0.1, i, {"traces": [{"name": "x", "value": i, "unit": "N", "above": 1.0}]}, "a")
    recorder.add("d", 0.0, 0, {"traces": "nonsense"}, "a")
    recorder.add("d", 0.0, 0, {"traces": [{"value": 1}]}, "a")
    (trace,) = recorder.traces()
    assert len(trace.times) <= MAX_SAMPLES and trace.times[0] == 0.0 and trace.times[-1] >= 0.1 * (2.5 * MAX_SAMPLES)
    assert trace.frames_per_sample == 4 and recorder.malformed == 2
    band = TraceRecorder()
    band.add("m", 1.0, 5, {"traces": [{"name": "unexpected_motion:book", "value": 3.0, "mean": 1.0, "spread": 0.5,
                                       "box": [1, 2, 30, 40], "size": [64, 48]}]}, "carry")
    (trace,) = band.traces()
    assert (trace.kind, trace.lower, trace.upper, trace.mean) == ("band", [0.5], [1.5], [1.0])
    assert trace.boxes == {"5": [1.0, 2.0, 30.0, 40.0]} and trace.image_size == [64, 48]


def test_index_is_sortable_filterable_with_a_confusion_summary(reports, tmp_path):
    bad, _ = reports[True]
    ok, _ = reports[False]
    wrong = ok.model_copy(deep=True)
    wrong.trial = "missed_01"
    wrong.ground_truth.outcome, wrong.ground_truth.outcome_name = 1, "drop"
    index = write_index([(bad, "drop/report.html"), (ok, "ok/report.html"), (wrong, "missed/report.html")],
                        tmp_path, failed=[("broken_01", "trial broken_01: cannot load")]).read_text()
    assert index.count("<th class='sortable'>") == 7 and "id='filter'" in index and "id='verdict'" in index
    assert "data-verdict='drop' data-agree='yes'" in index and "data-verdict='nominal' data-agree='no'" in index
    assert "<td data-v='3.800000'>t = 3.80 s</td>" in index
    assert "2 of 3 labelled trials agree (67%)" in index
    # rows: truth; columns: verdict (nominal first): drop was once called nominal, once drop
    assert "<tr><th>nominal</th><td class='diag'>1</td><td class=''></td></tr>" in index
    assert "<tr><th>drop</th><td class=''>1</td><td class='diag'>1</td></tr>" in index
    assert not re.search(r'(src|href)="https?:', index)


def test_report_command_rerenders_html_and_video_from_a_saved_report(reports, tmp_path, capsys):
    import cv2

    report, tr = reports[True]
    saved = tmp_path / "saved"
    saved.mkdir()
    write_report(report, saved)
    trial_dir = write_trial(tr, tmp_path / tr.name)
    out = tmp_path / "rendered"
    assert main(["report", str(saved / "report.json"), "--trial", str(trial_dir), "--out", str(out)]) == 0
    assert "drop_01: drop in 'carry'" in capsys.readouterr().out
    html = (out / "report.html").read_text()
    assert f'<video id="video" controls preload="auto" muted playsinline src="{VIDEO_FILE}">' in html
    assert html.count("data:image/jpeg;base64,") >= 5  # key frames from the trial's frames
    capture = cv2.VideoCapture(str(out / VIDEO_FILE))
    count = 0
    while capture.grab():
        count += 1
    capture.release()
    assert count == tr.n_frames
    again = load_report(out / "report.json")
    assert [a.path for a in again.artifacts if a.kind == "video"] == [VIDEO_FILE]
    # without the trial: the page alone, the video beside the report copied along
    bare = tmp_path / "bare"
    _, problems = rerender(out / "report.json", bare)
    assert problems == [] and (bare / VIDEO_FILE).read_bytes() == (out / VIDEO_FILE).read_bytes()
    assert "no key frames" in (bare / "report.html").read_text()


def test_report_command_refuses_a_bad_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "report.json"
    bad.write_text(json.dumps({"schema_version": 1, "taskmon_version": "x", "task": "t", "trial": "a",
                               "verdict": "nominal", "confidence": 2.0, "actions": [], "health": {"frames": 1}}))
    assert main(["report", str(bad), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert f"{bad}: confidence: Input should be less than or equal to 1" in err and "Traceback" not in err
    bad.write_text('{"schema_version": 7}')
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    assert "schema_version: expected 1 (a taskmon report), got 7" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_report_of_a_10s_320x240_trial_weighs_under_5_mb(tmp_path):
    """Page and video together, for a textured camera image panning under a moving object.

    (Per-pixel noise that changes every frame is incompressible: OpenCV gives no bitrate control, so a
    video of white noise is bigger; recorded camera streams arrive compressed, without it.)"""
    t = task()
    n, fps = 300, 30.0
    rng = np.random.default_rng(0)
    times = np.arange(n) / fps
    actions = np.repeat([0, 1, 2, 3], [75, 50, 125, 50])
    gripper = np.where(actions >= 2, 0.5, -0.5)
    fz = np.where(actions == 2, 8.0, 0.0)
    gripper[190:250], fz[190:250] = -0.5, 0.5
    wrench = np.zeros((n, 6))
    wrench[:, 2] = fz
    yy, xx = np.mgrid[0:240, 0:320]
    texture = (128 + 60 * np.sin(xx / 7.0) * np.cos(yy / 11.0)).astype(np.int16)
    texture += rng.integers(-12, 13, size=(240, 320), dtype=np.int16)
    frames = np.empty((n, 240, 320, 3), dtype=np.uint8)
    for i in range(n):
        image = np.roll(texture, 2 * i, axis=1)
        frames[i] = np.clip(image, 0, 255).astype(np.uint8)[..., None]
        frames[i, 100:140, 40 + i // 2:80 + i // 2] = (200, 40, 40)
    from taskmon.trial.trial import GRIPPER, WRENCH, FrameSource, Stream, Trial

    tr = Trial(name="long_drop", frame_times=times, actions=actions, frames=FrameSource.from_array(frames),
               streams={GRIPPER: Stream(times, gripper), WRENCH: Stream(times, wrench)})
    report = monitor_trial(t, [ExpectationDetector(t)], tr)
    assert report.verdict == "drop"
    assert render(report, tr, tmp_path) == []
    sizes = {p.name: p.stat().st_size for p in tmp_path.iterdir()}
    assert set(sizes) == {"report.html", VIDEO_FILE}
    assert sum(sizes.values()) < 5 * 1024 * 1024, sizes


@pytest.mark.real
def test_a_real_robot_recording_renders_a_playable_light_report(real_fixtures, tmp_path):
    """FINO-Net's failed put-in (a real Baxter head camera, 224x224, 10 fps): real key frames, every frame in
    the WebM, and page plus video well under 5 MB per 10 s."""
    import cv2

    from taskmon.trial.layouts import load_trial

    path = real_fixtures / "fino_net" / "put_in_f.gif"
    if not path.exists():
        pytest.skip(f"{path} not found")
    tr = load_trial(path)
    n = tr.n_frames
    tr.actions = np.repeat([0, 1, 2, 3], [n // 4, n // 4, n // 4, n - 3 * (n // 4)])
    t = task()
    report = monitor_trial(t, [ExpectationDetector(t)], tr)
    assert render(report, tr, tmp_path) == []
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/jpeg;base64,") >= 8 and f'src="{VIDEO_FILE}"' in html
    capture = cv2.VideoCapture(str(tmp_path / VIDEO_FILE))
    count = 0
    while capture.grab():
        count += 1
    capture.release()
    assert count == n
    seconds = float(tr.frame_times[-1] - tr.frame_times[0])
    weight = sum(p.stat().st_size for p in tmp_path.iterdir())
    assert weight * 10.0 / seconds < 5 * 1024 * 1024
