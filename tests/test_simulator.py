"""The built-in simulator: determinism, ground truth that agrees with the rendered world, the native format."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from taskmon.errors import TaskmonError
from taskmon.robot import RobotModel, expected_body_flow, project_body, project_points
from taskmon.simulator import simulate_dataset, simulate_trial, simulated_failures
from taskmon.simulator.dataset import plan_outcomes
from taskmon.task import load_task
from taskmon.trial.layouts import find_trials, load_trial
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, WRENCH

sys.path.insert(0, str(Path(__file__).parent))
from sim_expectations import violated  # noqa: E402

SMALL = (96, 72)
TASKS = ("bookshelf_place", "handover_r2h", "handover_h2r", "armbench_pick_place")


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("bundled:mobile_manipulator")


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return np.array_equal(a, b, equal_nan=a.dtype.kind == "f" and b.dtype.kind == "f")


def test_same_seed_same_trial_different_seed_differs() -> None:
    a = simulate_trial("bookshelf_place", 7, "book_falls", size=SMALL)
    b = simulate_trial("bookshelf_place", 7, "book_falls", size=SMALL)
    c = simulate_trial("bookshelf_place", 8, "book_falls", size=SMALL)
    assert _same(a.frame_times, b.frame_times)
    assert all(_same(a.frames[i], b.frames[i]) for i in range(a.n_frames))
    for key in a.streams:
        assert _same(a.streams[key].values, b.streams[key].values)
    assert _same(a.camera_poses, b.camera_poses) and _same(a.actions, b.actions)
    assert all(_same(a.object_boxes[k], b.object_boxes[k]) for k in a.object_boxes)
    assert a.labels == b.labels
    assert not _same(a.streams[WRENCH].values[:50], c.streams[WRENCH].values[:50])


def test_dataset_is_deterministic_across_processes(tmp_path: Path) -> None:
    one = simulate_dataset("handover_r2h", 2, 3, tmp_path / "one", size=SMALL, workers=1)
    two = simulate_dataset("handover_r2h", 2, 3, tmp_path / "two", size=SMALL, workers=2)
    assert one["outcomes"] == two["outcomes"]
    for trial in ("trial_0000", "trial_0001"):
        for f in sorted((tmp_path / "one" / trial).glob("*.npy")):
            assert _same(np.load(f), np.load(tmp_path / "two" / trial / f.name)), f.name
        va, vb = load_trial(tmp_path / "one" / trial).frames, load_trial(tmp_path / "two" / trial).frames
        assert len(va) == len(vb) and all(_same(va[i], vb[i]) for i in range(0, len(va), 17))
    assert (tmp_path / "one" / "split.json").read_text() == (tmp_path / "two" / "split.json").read_text()


def test_outcomes_mix_every_failure_mode() -> None:
    task = load_task("bookshelf_place")
    outcomes = plan_outcomes(task, 20, 1, 0.5)
    assert outcomes.count(None) == 10
    assert set(outcomes) - {None} == set(simulated_failures(task))
    with pytest.raises(TaskmonError):
        plan_outcomes(task, 4, 1, 1.5)


def test_written_dataset_loads_and_passes_info(tmp_path: Path) -> None:
    summary = simulate_dataset("bookshelf_place", 4, 1, tmp_path, failure_rate=0.5, size=SMALL)
    split = json.loads((tmp_path / "split.json").read_text())
    names = sorted(p.name for p in find_trials(tmp_path))
    assert sorted(split["train"] + split["val"] + split["test"]) == names
    task = load_task("bookshelf_place")
    for name in names:
        trial = load_trial(tmp_path / name)
        assert trial.n_frames > 100 and trial.frames is not None and trial.frames[0].shape == (72, 96, 3)
        assert trial.camera_poses.shape == (trial.n_frames, 4, 4)
        assert set(np.unique(trial.actions)) <= {a.id for a in task.actions}
        assert trial.camera_info["camera_frame"] == "head_camera_optical"
        assert {"book", "end_effector", "shelf"} <= set(trial.object_boxes)
        assert trial.streams[JOINT_POSITIONS].rate_hz > 40 and trial.streams[WRENCH].rate_hz > 90
        if name in split["train"] + split["val"]:
            assert trial.labels.outcome == 0 and not trial.labels.anomalies
        if trial.labels.outcome:
            assert trial.labels.anomalies and name in split["test"]
    assert sum(summary["outcomes"].values()) == 4
    try:
        import taskmon.cli.info  # noqa: F401
        from taskmon.cli import main
    except ImportError:
        return
    assert main(["info", str(tmp_path / names[0])]) == 0


def test_camera_pose_matches_forward_kinematics(robot: RobotModel) -> None:
    trial = simulate_trial("handover_h2r", 2, None, size=SMALL, video=False)
    q = robot.configurations(trial.per_frame(JOINT_POSITIONS), trial.joint_names)
    for i in range(0, trial.n_frames, 10):
        fk = robot.camera_pose(q[i], "head_camera_optical")
        # joints are read at 50 Hz: the latest reading is up to 20 ms older than the frame
        assert np.abs(fk[:3, 3] - trial.camera_poses[i][:3, 3]).max() < 0.01
        assert np.abs(fk[:3, :3] - trial.camera_poses[i][:3, :3]).max() < 0.03


def test_camera_moves_in_the_image_with_the_torso() -> None:
    """The background shifts by what the camera poses predict while the torso lifts during the approach."""
    trial = simulate_trial("bookshelf_place", 5, None, size=(160, 120))
    K = np.array(trial.camera_info["K"])
    names = list(trial.joint_names)
    torso = trial.per_frame(JOINT_POSITIONS)[:, names.index("torso_lift_joint")]
    approach = [i for i, a in enumerate(trial.actions) if a == 0]
    i0, i1 = approach[5], approach[-5]
    assert torso[i1] - torso[i0] > 0.05  # the torso lifts while the arm approaches
    edge = np.array(trial.labels.extra["board_edge"]) + [0.1, 0.2, 0.35]  # a point on the upper books
    (p0,), _ = project_points(edge[None], trial.camera_poses[i0], K)
    (p1,), _ = project_points(edge[None], trial.camera_poses[i1], K)
    expected = p1 - p0
    assert np.linalg.norm(expected) > 5  # the camera motion is visible, in pixels
    # the patch of books around that point in the first frame is found where the poses predict in the second
    x, y = np.round(p0).astype(int)
    patch = trial.frames[i0][y - 8:y + 8, x - 14:x + 14]
    score = cv2.matchTemplate(trial.frames[i1], patch, cv2.TM_CCOEFF_NORMED)
    _, best, _, (bx, by) = cv2.minMaxLoc(score)
    found = np.array([bx + 14, by + 8]) - np.array([x, y])
    assert best > 0.6 and np.abs(found - expected).max() < 2.5, (found, expected)


def _board_row(trial, i: int) -> float:
    K = np.array(trial.camera_info["K"])
    (uv,), _ = project_points(np.array(trial.labels.extra["board_edge"])[None], trial.camera_poses[i], K)
    return float(uv[1])


def test_fallen_book_leaves_the_shelf_and_placed_book_stays() -> None:
    fell = simulate_trial("bookshelf_place", 11, "book_falls", size=SMALL, video=False)
    kept = simulate_trial("bookshelf_place", 11, None, size=SMALL, video=False)
    (start, end), = fell.labels.anomalies
    for trial, last in ((fell, end), (kept, kept.n_frames - 1)):
        box = trial.object_boxes["book"][last]
        on_shelf = bool(np.all(np.isfinite(box)) and box[3] <= _board_row(trial, last) + 2)
        assert on_shelf == (trial is kept)
    # before the fall starts the book stands at the board's edge, in view
    box = fell.object_boxes["book"][start - 1]
    assert np.all(np.isfinite(box)) and abs(box[3] - _board_row(fell, start - 1)) < 8
    assert fell.labels.outcome == load_task("bookshelf_place").failure_mode_by_name("book_falls").class_id
    assert kept.labels.outcome == 0 and kept.labels.anomalies == []


def test_wrench_drops_when_the_book_is_dropped() -> None:
    dropped = simulate_trial("bookshelf_place", 4, "book_dropped", size=SMALL, video=False)
    t_drop = dropped.labels.extra["drop_time"]
    w = dropped.streams[WRENCH]
    before = w.values[(w.times > t_drop - 0.3) & (w.times < t_drop - 0.05), 2].mean()
    after = w.values[(w.times > t_drop + 0.2) & (w.times < t_drop + 0.5), 2].mean()
    assert before - after > 2.5
    frame = dropped.frame_of_time(t_drop + 0.3)
    assert dropped.per_frame(GRIPPER)[frame, 0] == 0.5  # fingers closed on nothing
    assert dropped.labels.anomalies[0][0] == dropped.frame_of_time(t_drop) + (dropped.frame_times[
        dropped.frame_of_time(t_drop)] < t_drop)


def _boxes_meet(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and a[0] <= b[2] and b[0] <= a[2]
                and a[1] <= b[3] and b[1] <= a[3])


@pytest.mark.parametrize("task", ["handover_r2h", "handover_h2r"])
def test_hand_never_enters_the_handover_region_without_approach(task: str) -> None:
    for seed, failure, expect in ((6, None, True), (6, "no_approach", False), (7, "no_approach", False)):
        trial = simulate_trial(task, seed, failure, size=(160, 120), video=False)
        interact = [i for i, a in enumerate(trial.actions) if a == 2]
        region = trial.object_boxes["end_effector"][interact[0]]  # the gripper as the interaction starts
        # while the robot interacts its camera holds still, so the region stays where the handover happens
        met = any(_boxes_meet(trial.object_boxes["hand"][i], region) for i in interact)
        assert met == expect, failure
        if failure == "no_approach":
            assert set(trial.human_actions.tolist()) == {0}  # idle throughout


def test_body_projection_agrees_with_the_rendered_gripper(robot: RobotModel) -> None:
    trial = simulate_trial("armbench_pick_place", 1, None, size=(160, 120), video=False)
    K = np.array(trial.camera_info["K"])
    q = robot.configurations(trial.per_frame(JOINT_POSITIONS), trial.joint_names)
    for i in range(10, trial.n_frames, 25):
        mask = project_body(robot, q[i], trial.camera_poses[i], K, 160, 120).mask
        ee = trial.object_boxes["end_effector"][i]
        if not np.all(np.isfinite(ee)):
            continue
        ys, xs = np.nonzero(mask)
        assert xs.min() - 3 <= ee[0] and ee[2] <= xs.max() + 3 and ys.min() - 3 <= ee[1] and ee[3] <= ys.max() + 3
        cx, cy = int((ee[0] + ee[2]) / 2), int((ee[1] + ee[3]) / 2)
        assert mask[max(cy - 3, 0):cy + 4, max(cx - 3, 0):cx + 4].any()


@pytest.mark.parametrize("task", TASKS)
def test_expectations_hold_in_nominal_runs_and_failures_hit_their_signatures(task: str) -> None:
    model = load_task(task)
    for seed in (0, 1):
        assert violated(model, simulate_trial(model, seed, None, size=SMALL, video=False)) == set()
    sensed = {"book_dropped", "books_disturbed", "external_push", "no_approach", "no_grasp", "no_release", "slip",
              "empty_grasp"}
    for failure in simulated_failures(model):
        trial = simulate_trial(model, 2, failure, size=SMALL, video=False)
        assert trial.labels.anomalies, failure
        assert all(0 <= s <= e < trial.n_frames for s, e in trial.labels.anomalies)
        hits = violated(model, trial) & set(model.failure_mode_by_name(failure).signatures)
        if failure == "deconstruction":
            continue  # the weight lost depends on the piece that falls: sometimes sensed, always seen
        assert bool(hits) == (failure in sensed or (task == "handover_h2r" and failure == "drop")), failure


def test_errors_are_clear() -> None:
    with pytest.raises(TaskmonError, match="produces"):
        simulate_trial("bookshelf_place", 0, "no_such_failure", size=SMALL, video=False)
    with pytest.raises(TaskmonError, match="no scenario"):
        simulate_trial("vt_grasp", 0, None, size=SMALL, video=False)


def test_rendered_body_moves_as_the_expected_body_flow_predicts(robot: RobotModel) -> None:
    """Optical flow measured on the rendered frames follows the URDF projection's expected flow."""
    trial = simulate_trial("bookshelf_place", 2, None, size=(160, 120))
    K = np.array(trial.camera_info["K"])
    q = robot.configurations(trial.per_frame(JOINT_POSITIONS), trial.joint_names)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    expected, observed = [], []
    for i in range(2, trial.n_frames, 3):
        g0, g1 = (cv2.cvtColor(trial.frames[k], cv2.COLOR_RGB2GRAY) for k in (i - 1, i))
        flow, mask = expected_body_flow(robot, q[i - 1], q[i], trial.camera_poses[i - 1], trial.camera_poses[i], K,
                                        (160, 120), return_mask=True)
        inner = cv2.erode((mask > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        if inner.sum() < 50:
            continue
        expected.append(np.median(flow[inner], axis=0))
        observed.append(np.median(dis.calc(g0, g1, None)[inner], axis=0))
    expected, observed = np.array(expected), np.array(observed)
    assert len(expected) > 30
    for k in range(2):
        assert np.corrcoef(expected[:, k], observed[:, k])[0, 1] > 0.85
    assert np.median(np.abs(expected - observed)) < 0.6


def test_occluded_frames_lose_the_scene_and_a_push_shakes_the_head() -> None:
    occluded = simulate_trial("bookshelf_place", 9, "camera_occluded", size=SMALL)
    (s, e), = occluded.labels.anomalies
    grey = [cv2.cvtColor(occluded.frames[i], cv2.COLOR_RGB2GRAY).std() for i in (max(s - 5, 0), (s + e) // 2)]
    assert grey[1] < 0.6 * grey[0]  # a smooth, out-of-focus hand covers most of the image
    pushed = simulate_trial("bookshelf_place", 9, "external_push", size=SMALL, video=False)
    nominal = simulate_trial("bookshelf_place", 9, None, size=SMALL, video=False)
    (s, e), = pushed.labels.anomalies
    # the same seed commands the same trajectory: the difference is the push (plus encoder noise)
    pan = list(pushed.joint_names).index("head_pan_joint")
    a, b = pushed.streams[JOINT_POSITIONS], nominal.streams[JOINT_POSITIONS]
    n = min(len(a), len(b))
    assert np.allclose(a.times[:n], b.times[:n])
    deviation = np.abs(a.values[:n, pan] - b.values[:n, pan])
    t0, t1 = pushed.frame_times[s], pushed.frame_times[e]
    assert deviation[a.times[:n] < t0 - 0.05].max() < 0.002
    assert deviation[(a.times[:n] >= t0) & (a.times[:n] <= t1)].max() > 0.02
    assert deviation[a.times[:n] > t1 + 0.5].max() < 0.01  # it has died down after the labelled range
