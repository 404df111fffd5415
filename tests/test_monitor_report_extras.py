"""What detectors hand the monitor beyond scores: files for the report and predicted human actions."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from taskmon.detectors.contract import Detector, FrameContext, Score
from taskmon.monitor.offline import monitor_trial
from taskmon.report.html import write_html
from tests.toy_monitoring import toy_task, toy_trial


class _ClipWriter(Detector):
    """Writes a picture when an action ends, like the video classifier's contact sheets."""

    name: ClassVar[str] = "clip_writer"
    modalities: ClassVar[tuple[str, ...]] = ("wrench",)

    def score_frame(self, context: FrameContext) -> float:
        return 0.0

    def action_ended(self, action, context: FrameContext) -> Score | None:
        if context.artifacts_dir is None:
            return None
        import cv2
        import numpy as np

        path = Path(context.artifacts_dir) / f"{action.name}.png"
        cv2.imwrite(str(path), np.full((8, 8, 3), 200, dtype=np.uint8))
        return Score(0.0, details={"artifacts": [{"kind": "classifier_frames", "path": str(path),
                                                  "caption": f"frames of {action.name}", "action": action.name}]})

    def trial_ended(self, context: FrameContext | None) -> Score | None:
        return Score(0.0, details={"human_actions": [
            {"label": "approach", "start": 0.0, "end": 1.9, "start_frame": 0, "end_frame": 19, "confidence": 0.8},
            {"label": "interact", "start": 2.0, "end": 7.9, "start_frame": 20, "end_frame": 79}]})


def test_artifacts_written_by_detectors_reach_the_report_with_relative_paths(tmp_path):
    task = toy_task(detectors=[])
    detector = _ClipWriter(task)
    report = monitor_trial(task, [detector], toy_trial(), artifacts_dir=tmp_path)
    kinds = {(a.kind, a.action) for a in report.artifacts}
    assert kinds == {("classifier_frames", name) for name in ("reach", "grasp", "carry", "place")}
    assert all(not Path(a.path).is_absolute() and (tmp_path / a.path).exists() for a in report.artifacts)
    html = write_html(report, None, tmp_path).read_text()
    assert "What the detectors looked at" in html and html.count("data:image/png;base64,") == 4


def test_without_a_report_folder_no_files_are_written(tmp_path):
    task = toy_task(detectors=[])
    report = monitor_trial(task, [_ClipWriter(task)], toy_trial())
    assert report.artifacts == []


def test_predicted_human_actions_from_a_trial_verdict_appear_in_the_report():
    task = toy_task(detectors=[])
    report = monitor_trial(task, [_ClipWriter(task)], toy_trial())
    assert [s.label for s in report.predicted_human_actions] == ["approach", "interact"]
    assert report.predicted_human_actions[0].confidence == 0.8
