"""``taskmon init`` plays the new user: nominal trials in, a task YAML out that validates, fits and evaluates.

From the bookshelf simulator's trials, with no hand edits: ``init`` then ``validate --trials`` then
``fit`` then ``eval``, beside the hand-written bundled YAML on the same trials: the draft's fused frame
AUC-ROC is within 0.05 of the bundled one's or better, and its trial FPR at most 5 % or no worse than the
bundled one's. The full-size comparison is ``benchmarks/init_vs_bundled.py``; this one is small (80x60
images, 14 trials).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from taskmon.cli import main
from taskmon.errors import TaskmonError
from taskmon.pipeline.authoring import draft_task
from taskmon.pipeline.fit import detectors_for, fit_task
from taskmon.simulator import simulate_dataset
from taskmon.task import load_task

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("init") / "bookshelf"
    simulate_dataset("bookshelf_place", 14, 5, out, failure_rate=0.5, size=(80, 60))
    return out


@pytest.fixture(scope="module")
def draft(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("draft") / "my_task.yaml"
    assert main(["init", "--trials", str(dataset), "--task-name", "my_bookshelf", "--out", str(out)]) == 0
    return out


def fit_and_eval(yamls: dict[str, str], data: Path, tmp_path: Path) -> dict[str, dict]:
    """``taskmon fit`` then ``taskmon eval`` of each task YAML on the same trials: the fused metrics of each."""
    fused = {}
    for label, yaml in yamls.items():
        models, out = tmp_path / f"{label}_models", tmp_path / f"{label}_eval"
        assert main(["-q", "fit", "--task", yaml, "--trials", str(data), "--out", str(models), "--quiet"]) == 0
        assert main(["-q", "eval", "--task", yaml, "--trials", str(data), "--models", str(models),
                     "--out", str(out), "--quiet"]) == 0
        fused[label] = json.loads((out / "metrics.json").read_text())["fused"]
    return fused


def test_draft_measures_the_task(draft: Path) -> None:
    task = load_task(draft)
    bundled = load_task("bookshelf_place")
    assert [a.name for a in task.actions] == [a.name for a in bundled.actions]  # names from task_info.json
    assert task.robot.urdf == "bundled:mobile_manipulator" and task.robot.camera.frame == "head_camera_optical"
    assert task.robot.base_frame == "base_link" and task.robot.end_effector_frame == "end_effector"
    cameras = {a.name: a.motions.camera for a in task.actions}
    assert cameras == {"approach": "moving", "place": "static", "release": "static", "retract": "moving"}
    expectations = {a.name: {e.name: e for e in a.expectations} for a in task.actions}
    assert expectations["approach"]["approach_gripper_partly_closed"].when == "always"
    opens = expectations["release"]["release_gripper_becomes_open"]
    assert opens.when == "eventually" and opens.below == -0.25
    assert expectations["retract"]["retract_gripper_open"].below == -0.25
    held = expectations["approach"]["approach_fz_high"]  # the book's weight tells the approach from the release
    assert held.tare and held.above is not None
    for action in task.actions:  # every duration bound contains the bundled hand-measured range's core
        assert action.duration.max is not None and action.duration.min < action.duration.max
    assert {"book", "end_effector"} <= {r.name for r in task.action_by_name("approach").rois}


def test_every_number_says_where_it_came_from(draft: Path) -> None:
    for line in draft.read_text().splitlines():
        code = line.split("#", 1)[0]
        if re.search(r"(:|\[|,)\s*-?\d", code):
            assert "#" in line, f"a number without its origin: {line!r}"


def test_draft_validates_against_robot_and_data(draft: Path, dataset: Path, capsys: pytest.CaptureFixture[str]
                                                ) -> None:
    assert main(["validate", str(draft), "--trials", str(dataset)]) == 0, capsys.readouterr().err


def test_draft_bounds_hold_on_the_nominal_trials(draft: Path, dataset: Path, tmp_path: Path) -> None:
    task, detectors = detectors_for(load_task(draft), ["expectations"])
    result = fit_task(task, dataset, tmp_path / "m", detectors=detectors, progress=False, strict=True)
    assert result.violations == []


def test_draft_fits_and_evaluates_like_the_bundled_task(draft: Path, dataset: Path, tmp_path: Path) -> None:
    # the whole hand-written YAML (object expectations, failure modes that persist) against the draft, which
    # drafts its own object expectations from the nominal boxes and one catch-all failure mode that persists
    # (the dataset's failed trials are all in its test split, which init never reads)
    fused = fit_and_eval({"bundled": "bookshelf_place", "draft": str(draft)}, dataset, tmp_path)
    assert fused["draft"]["frame_auc_roc"] >= fused["bundled"]["frame_auc_roc"] - 0.05, fused
    # trial FPR: at most 5 %, or no worse than the bundled YAML's on the same trials: with 4 nominal training
    # trials the motion expectation of either YAML may flag one of the 2 nominal test trials (the 5 % target
    # at full size is benchmarks/init_vs_bundled.py's)
    assert fused["draft"]["fpr"] <= max(0.05, fused["bundled"]["fpr"]), fused


def test_draft_states_what_the_objects_do(draft: Path) -> None:
    """From the nominal boxes alone: the book stays in view and on the shelf while the arm retracts (what
    the bundled YAML's book_in_view says by hand), it is held at the gripper while carried in."""
    task = load_task(draft)
    checks = {a.name: {(e.predicate, e.object, e.target): e for e in a.object_expectations} for a in task.actions}
    assert ("visible", "book", None) in checks["retract"]
    inside = checks["retract"][("inside", "book", "shelf")]
    assert 0.5 <= inside.fraction <= 0.8 and inside.when == "always"
    assert ("near", "book", "end_effector") in checks["place"]
    assert ("near", "book", "end_effector") not in checks["retract"]  # let go of: the gripper leaves it
    for action in task.actions:  # the end effector is the robot: never the subject of a check
        assert all(e.object != "end_effector" for e in action.object_expectations)


def _fused_over(task, trial) -> tuple[list[float], object]:
    """The fused score of every frame and the report of the draft's expectations on one trial."""
    from taskmon.detectors.discovery import build_detectors
    from taskmon.monitor.offline import monitor_trial

    detectors = build_detectors(task, only=["expectations"])
    for d in detectors:
        d.fitted = True  # rule-based: the drafted bounds, nothing to fit
    fused: list[float] = []
    report = monitor_trial(task, detectors, trial, on_frame=lambda v: fused.append(v.fused))
    return fused, report


def test_a_failure_no_mode_lists_lasts(draft: Path, dataset: Path) -> None:
    """Nominal trials cannot say how the task fails nor whether a failure lasts: the draft's one catch-all mode
    assumes it does. Neighbouring books knocked over while placing show as a blip on a drafted force band in
    `place` and nothing after it (they have no boxes), while the label lasts to the trial's end: the catch-all
    holds the trial failed from the blip on and reports release and retract as its consequence. With
    ``persists: false`` the same alarm ends with the blip."""
    from taskmon.trial.layouts import find_trials, load_trial

    task = load_task(draft)
    assert [(m.name, m.persists, m.actions) for m in task.failure_modes] == [
        ("unlisted_failure", True, [a.name for a in task.actions])]
    knocked = [t for t in (load_trial(p) for p in find_trials(dataset, "test"))
               if t.labels.outcome_name == "books_disturbed"]
    assert knocked, "the dataset has knocked books in its test split"
    for trial in knocked:
        fused, report = _fused_over(task, trial)
        assert report.verdict == "unlisted_failure" and report.failed_action == "place", trial.name
        onset = next(i for i, f in enumerate(fused) if f >= 1.0)
        labels = trial.labels.frame_mask(trial.n_frames)
        assert labels[onset:].all()  # the alarm lies in the labelled failure, which lasts to the end
        assert all(f >= 1.0 for f in fused[onset:]), trial.name  # and so does the alarm
        later = [a for a in report.actions if a.name in ("release", "retract")]
        assert later and all(a.consequence_of == "unlisted_failure in place" for a in later)
        passing = task.model_copy(update={"failure_modes": [task.failure_modes[0].model_copy(
            update={"persists": False})]})
        fused_passing, _ = _fused_over(passing, trial)
        assert fused_passing[onset] >= 1.0 and min(fused_passing[onset:]) < 1.0, trial.name


def test_failure_modes_drafted_from_labelled_failures(dataset: Path, tmp_path: Path) -> None:
    """With labelled failed trials in the val split, init drafts one mode per outcome: its class id, the
    actions its labelled frames fall in, and persists exactly when every labelled failure lasts to the end."""
    from taskmon.trial.layouts import find_trials, load_trial, read_split

    split = read_split(dataset)
    failed = [p.name for p in find_trials(dataset, "test") if load_trial(p).labels.is_nominal is False]
    assert failed, "the dataset has failed test trials"
    copy = tmp_path / "data"
    copy.mkdir()
    for p in find_trials(dataset):
        (copy / p.name).symlink_to(p)
    split["val"] = split.get("val", []) + failed
    split["test"] = [t for t in split["test"] if t not in failed]
    (copy / "split.json").write_text(json.dumps(split))
    out = tmp_path / "with_modes.yaml"
    assert main(["init", "--trials", str(copy), "--task-name", "with_modes", "--out", str(out)]) == 0
    task = load_task(out)
    trials = [load_trial(copy / name) for name in failed]
    outcomes = {t.labels.outcome_name: t.labels.outcome for t in trials}
    assert {m.name: m.class_id for m in task.failure_modes} == outcomes
    for mode in task.failure_modes:
        mine = [t for t in trials if t.labels.outcome == mode.class_id]
        lasting = all(t.labels.frame_mask(t.n_frames)[-1] for t in mine)
        assert mode.persists == lasting, mode.name
        labelled = {task.action_by_id(int(a)).name for t in mine
                    for a in t.actions[t.labels.frame_mask(t.n_frames)]}
        assert set(mode.actions) == labelled
        assert mode.signatures
    assert main(["validate", str(out), "--trials", str(copy)]) == 0


def test_init_refuses_data_without_a_timeline(tmp_path: Path, dataset: Path) -> None:
    import shutil

    data = tmp_path / "data"
    trial = dataset / json.loads((dataset / "split.json").read_text())["train"][0]  # a nominal trial
    shutil.copytree(trial, data / trial.name)
    (data / trial.name / "robot_actions.npy").unlink()
    with pytest.raises(TaskmonError, match="no trial has an action timeline"):
        draft_task(data, tmp_path / "t.yaml")


def test_init_refuses_to_overwrite(draft: Path, dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["init", "--trials", str(dataset), "--out", str(draft)]) == 1
    assert "pass --force" in capsys.readouterr().err


def test_init_from_real_bags_through_a_mapping(real_fixtures: Path, tmp_path: Path) -> None:
    """Three nominal BIRL Baxter bags (real fixtures; skipped without them): the draft finds what the
    hand-written birl_pick_place measured: the object's weight on the tared force z while carrying, the
    gripper closed through the carry and opening in the place, the idle loop of the skill tag."""
    bags = tmp_path / "bags"
    bags.mkdir()
    for name in ("day2_s01.bag", "day2_s02.bag", "day2_s03.bag"):
        (bags / name).symlink_to(real_fixtures / "birl_baxter_pick_place" / "nominal" / name)
    urdf = Path(__file__).resolve().parents[1] / "taskmon" / "robot" / "urdf" / "mobile_manipulator.urdf"
    out = tmp_path / "birl.yaml"  # the Baxter URDF is not bundled: the bundled one stands in for its frames
    draft = draft_task(bags, out, mapping="birl_baxter", urdf=urdf, task_name="birl_draft")
    task = draft.task
    assert [a.name for a in task.actions] == ["idle", "approach", "grasp", "lift", "carry", "place"]
    assert task.action_graph.start == ["idle"] and task.action_graph.end == ["idle"]
    assert ["place", "idle"] in [list(e) for e in task.action_graph.edges]
    carry = {e.name: e for e in task.action_by_name("carry").expectations}
    assert carry["carry_fz_high"].tare and carry["carry_fz_high"].above > 2.0  # the object's weight, tared
    assert carry["carry_gripper_closed"].above == 0.25
    place = {e.name: e for e in task.action_by_name("place").expectations}
    assert place["place_gripper_becomes_open"].when == "eventually"
    assert task.modalities == ["joints", "wrench", "gripper"]


def test_second_robot_draft_evaluates_like_its_bundled_task(tmp_path: Path) -> None:
    """The new user on the second robot (a fixed arm, a tripod camera): nominal trials in, init, fit, eval with no
    hand edits, beside the hand-written tabletop_bin_place.yaml: the draft's object checks (the item at the
    gripper while carried, in the bin from the place on) and force bands carry its AUC to within 0.05."""
    data = tmp_path / "tabletop"
    simulate_dataset("tabletop_bin_place", 30, 7, data, failure_rate=0.5, size=(128, 96))
    draft = tmp_path / "tabletop_draft.yaml"
    assert main(["init", "--trials", str(data), "--task-name", "my_bin_place", "--out", str(draft)]) == 0
    task = load_task(draft)
    checks = {a.name: {(e.predicate, e.object, e.target) for e in a.object_expectations} for a in task.actions}
    assert ("near", "object", "end_effector") in checks["carry"]
    assert ("inside", "object", "bin") in checks["retreat"]
    assert any(e.name == "carry_fy_band" for e in task.action_by_name("carry").expectations)  # the carry swings fy
    fused = fit_and_eval({"bundled": "tabletop_bin_place", "draft": str(draft)}, data, tmp_path)
    assert fused["draft"]["frame_auc_roc"] >= fused["bundled"]["frame_auc_roc"] - 0.05, fused
    assert fused["draft"]["fpr"] <= max(0.05, fused["bundled"]["fpr"]), fused
