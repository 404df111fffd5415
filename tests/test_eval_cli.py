"""``taskmon eval`` end to end on a tiny synthetic dataset: fit, eval, metrics.json and curves."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from taskmon_plugins.motion.synthetic import SceneEvents, synthetic_task, synthetic_trial

from taskmon.cli import main
from taskmon.trial.native import write_trial


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("motion_eval")
    task = synthetic_task(160, 120)
    data = task.model_dump(mode="json", exclude_none=True)
    data["detectors"] = [{"type": "camera_residual"},
                         {"type": "flow_prediction", "name": "copy", "config": {"model": "copy"}}]
    data["fusion"] = {"strategy": "binary_threshold"}
    task_file = root / "task.yaml"
    task_file.write_text(yaml.safe_dump(data, sort_keys=False))
    trials = root / "trials"
    split = {"train": [], "val": [], "test": []}
    plan = [("train", SceneEvents(hand_at=20), s) for s in range(2)] + [("val", SceneEvents(hand_at=20), 2)]
    plan += [("test", SceneEvents(hand_at=20), 3), ("test", SceneEvents(push_at=15, hand_at=20), 4),
             ("test", SceneEvents(fall_at=12, hand_at=20), 5)]
    for i, (part, events, seed) in enumerate(plan):
        name = f"trial_{i:02d}"
        write_trial(synthetic_trial(synthetic_task(160, 120), 36, seed=seed, events=events, name=name), trials / name)
        split[part].append(name)
    (trials / "split.json").write_text(json.dumps(split))
    return task_file, trials, root


def test_eval_writes_metrics_per_detector_and_fused(dataset, capsys) -> None:
    task_file, trials, root = dataset
    models, out = root / "models", root / "eval"
    assert main(["fit", "--task", str(task_file), "--trials", str(trials), "--out", str(models)]) == 0
    assert main(["eval", "--task", str(task_file), "--trials", str(trials), "--models", str(models),
                 "--out", str(out), "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["split"] == "test" and metrics["n_trials"] == 3 and metrics["n_failed_trials"] == 2
    for name in ("camera_residual", "copy", "fused"):
        entry = metrics[name]
        for key in ("frame_auc_roc", "frame_auc_pr", "precision", "recall", "f1", "fpr",
                    "detection_delay_median_s"):
            assert key in entry
    # the push is what the camera residual is for; it must rank those frames high
    assert metrics["camera_residual"]["frame_auc_roc"] > 0.6
    assert (out / "roc.svg").read_text().startswith("<svg") and (out / "pr.svg").exists()
    scores = np.load(out / "scores.npz")
    assert len(scores["labels"]) == 3 * 36
    assert "AUC-ROC" in capsys.readouterr().out


def test_eval_refuses_models_of_another_task(dataset, tmp_path, capsys) -> None:
    task_file, trials, root = dataset
    if not (root / "models" / "models.json").exists():
        pytest.skip("needs the models of the previous test")
    code = main(["eval", "--task", "bookshelf_place", "--trials", str(trials), "--models", str(root / "models"),
                 "--out", str(tmp_path / "x"), "--quiet"])
    assert code != 0
    assert "synthetic_motion" in capsys.readouterr().err  # the message names the models' task
    assert not (tmp_path / "x" / "metrics.json").exists()


def test_per_failure_mode_aucs_pit_each_modes_frames_against_all_normal_frames() -> None:
    from taskmon.pipeline.evaluate import Collected, compute_metrics

    data = Collected(["d"])
    t = np.arange(4) / 10.0

    def add(name: str, labels: list[bool], scores: list[float], mode: str | None) -> None:
        lab = np.array(labels)
        s = {"d": np.array(scores), "fused": np.array(scores)}
        data.add(name, t, lab, mode is not None, False, s, s, failure_mode=mode)

    add("ok", [False] * 4, [0.1, 0.2, 0.3, 0.4], None)
    add("fall", [False, False, True, True], [0.1, 0.2, 0.9, 0.8], "fall")  # seen: above every normal frame
    add("absent", [False, False, True, True], [0.5, 0.5, 0.15, 0.25], "absent")  # missed: below most
    per = compute_metrics(data)["d"]["per_failure_mode"]
    assert per["fall"]["frame_auc_roc"] == pytest.approx(1.0)
    assert per["fall"]["trials"] == 1 and per["fall"]["anomalous_frames"] == 2
    # 'absent' frames 0.15 and 0.25 against the 8 normal frames 0.1 0.2 0.3 0.4 0.1 0.2 0.5 0.5
    assert per["absent"]["frame_auc_roc"] == pytest.approx((2 + 4) / 16)
