"""The second simulated robot: a fixed-base arm (bundled:fixed_arm) watched by a static tripod camera.

Known answers come from the simulator's ground truth: forward kinematics of
the URDF, the renderer's own rasterisation of the arm, and the scenario's
event times (docs/simulator.md).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from taskmon_plugins.expectations import ExpectationDetector
from taskmon_plugins.motion.kinematics import CameraPoses

from taskmon.cli import main
from taskmon.monitor.offline import monitor_trial
from taskmon.robot import RobotModel, body_mask
from taskmon.simulator import simulate_trial, simulated_failures, tabletop
from taskmon.simulator.episode import Kinematics
from taskmon.simulator.fixed_arm import reach
from taskmon.simulator.render import Renderer, RigidParts
from taskmon.simulator.shapes import Solid
from taskmon.simulator.tabletop import FAILURES, LASTING
from taskmon.task import load_task
from taskmon.task.loading import bundled_tasks_dir
from taskmon.trial.layouts import load_trial
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, WRENCH

TASK = "tabletop_bin_place"


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("bundled:fixed_arm")


@pytest.fixture(scope="module")
def task():
    return load_task(TASK)


def test_closed_form_reach_matches_pinocchio(robot: RobotModel) -> None:
    for x, y, z, yaw in [(0.5, 0.24, 0.05, 0.3), (0.43, -0.33, 0.07, -1.0), (0.30, 0.0, 0.42, 1.57),
                         (0.62, -0.2, 0.12, 2.5)]:
        q = robot.configuration(reach(x, y, z, yaw=yaw))
        ee = robot.frame_pose(q, "end_effector")
        assert np.allclose(ee[:3, 3], (x, y, z), atol=1e-9)
        assert np.allclose(ee[:3, 0], (0, 0, -1), atol=1e-9)  # the tool points straight down
        closing = ee[:3, 1]  # the fingers close along the gripper's y axis, parallel to the yaw direction
        assert abs(abs(closing @ (math.cos(yaw), math.sin(yaw), 0.0)) - 1.0) < 1e-9
        sensor = robot.frame_pose(q, "wrist_ft_link")
        assert np.allclose(sensor[:3, 2], (0, 0, -1), atol=1e-9)  # F/T z along the tool: weight reads +fz


def test_bundled_task_validates_and_simulates(task, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", TASK]) == 0, capsys.readouterr().err
    assert simulated_failures(task) == list(FAILURES)
    trial = simulate_trial(task, 0, None, video=False)
    assert trial.robot == "fixed_arm" and trial.camera_info["camera_frame"] == "tripod_camera_optical"
    assert [task.action_by_id(int(a)).name for a in dict.fromkeys(trial.actions.tolist())] == [
        "approach", "grasp", "lift", "carry", "place", "release", "retreat"]
    # a copy of the YAML on another robot is refused with one line naming the field
    with pytest.raises(Exception, match="robot.urdf: the simulator's tabletop_bin_place scenario is planned for"):
        simulate_trial(task.model_copy(update={"robot": task.robot.model_copy(
            update={"urdf": "bundled:mobile_manipulator"})}), 0, None, video=False)


def test_the_tripod_camera_does_not_move(task, robot: RobotModel) -> None:
    trial = simulate_trial(task, 4, "collision", size=(64, 48), video=False)
    poses = trial.camera_poses
    assert np.array_equal(poses, np.broadcast_to(poses[0], poses.shape))  # identical, to the bit
    assert np.allclose(poses[0], robot.frame_pose(robot.neutral(), "tripod_camera_optical"))
    # about 1.8 m from the work area, in front of the table, looking down at it
    work = np.array([0.45, 0.0, 0.05])
    assert 1.6 < np.linalg.norm(poses[0][:3, 3] - work) < 2.0 and poses[0][2, 3] > 0.8
    view = (work - poses[0][:3, 3]) / np.linalg.norm(work - poses[0][:3, 3])
    assert view @ poses[0][:3, 2] > 0.97
    # the motion features get the same pose from the joints (forward kinematics) as from the recording
    q = trial.per_frame(JOINT_POSITIONS)
    kinematics = CameraPoses(task, {"pose_source": "kinematics"})
    for i in (0, trial.n_frames // 2, trial.n_frames - 1):
        assert np.allclose(kinematics.pose(None, q[i], trial.joint_names), poses[i], atol=1e-12)


def _rendered_arm(robot: RobotModel, q: np.ndarray, camera: np.ndarray, K: np.ndarray, size: tuple[int, int]
                  ) -> np.ndarray:
    """The arm's pixels as the simulator's renderer paints them (its own faces and rasteriser)."""
    geoms = robot.geometries
    solids = [Solid(g.vertices, g.faces, np.full((len(g.faces), 3), 255.0), "", 3) for g in geoms if g.faces]
    robot.forward(q)
    poses = np.stack([robot.placement(g.frame_id) for g in geoms if g.faces])
    image = np.zeros((size[1], size[0], 3), np.uint8)
    Renderer(K, *size, ambient=0.5, diffuse=0.4).draw_faces(image, RigidParts(solids).at(poses),
                                                            np.linalg.inv(camera))
    return image.max(axis=2) > 0


def test_body_mask_covers_the_arm_in_rendered_frames(task, robot: RobotModel) -> None:
    size = (160, 120)
    trial = simulate_trial(task, 5, None, size=size)
    K = np.array(trial.camera_info["K"])
    # the true joint trajectory: the scenario replanned from the trial's seed (simulate_trial draws the plan first)
    kin = Kinematics(robot, tabletop.plan(robot, np.random.default_rng(5), None, K, *size).trajectory)
    readings = trial.per_frame(JOINT_POSITIONS)
    for i in range(5, trial.n_frames, 30):
        truth = _rendered_arm(robot, kin.q(trial.frame_times[i:i + 1])[0], trial.camera_poses[i], K, size)
        mask = body_mask(robot, robot.configuration(readings[i], trial.joint_names), trial.camera_poses[i], K,
                         *size) > 0
        assert truth.sum() > 300  # the arm is well in view from the tripod
        # from the joint readings (up to 20 ms old) the mask covers the painted arm, and little else; dilated
        # by the body feature's default 2 px it covers all of it
        assert (mask & truth).sum() / truth.sum() > 0.95 and (mask & truth).sum() / mask.sum() > 0.95, i
        dilated = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert (dilated & truth).sum() / truth.sum() > 0.995, i
        # the rendered frame differs from its own background where the arm is: the arm is really drawn there
        frame = trial.frames[i].astype(np.float64)
        assert np.abs(frame[truth] - frame[~mask].mean(axis=0)).mean() > 20


def test_failures_are_labelled_where_the_scenario_put_them(task) -> None:
    nominal = simulate_trial(task, 7, None, video=False)
    assert nominal.labels.anomalies == [] and nominal.labels.outcome == 0
    for failure in FAILURES:
        trial = simulate_trial(task, 7, failure, video=False)
        t = trial.frame_times
        (start, end), = trial.labels.anomalies
        assert trial.labels.outcome == task.failure_mode_by_name(failure).class_id
        event = {"grasp_missed": "miss_time", "dropped": "slip_time", "placed_beside": "put_down_time",
                 "collision": "push_time"}[failure]
        onset = trial.labels.extra[event]
        assert t[start - 1] < onset <= t[start]  # the first anomalous frame is the first at or after the event
        assert (end == trial.n_frames - 1) == (failure in LASTING)
        gripper = trial.per_frame(GRIPPER)[:, 0]
        fz = trial.per_frame(WRENCH)[:, 2] - trial.streams[WRENCH].values[0, 2]
        item, ee, bin_ = (trial.object_boxes[k] for k in ("object", "end_effector", "bin"))
        carry = np.flatnonzero(trial.actions == task.action_by_name("carry").id)
        if failure == "grasp_missed":  # the fingers close on nothing, nothing is lifted, the item stays put
            assert gripper[start + 10] == 0.5 and fz[carry].max() < 1.0
            assert np.allclose(item[start:], item[0])
        if failure == "dropped":  # the gripper closes, the weight goes, the item falls away from the gripper
            assert gripper[start - 2] == 0.0 and gripper[min(start + 8, end)] == 0.5
            assert fz[start - 3] > 2.0 and np.abs(fz[start + 10:]).max() < 1.0
            assert _gap(item[-1], ee[-1]) > 10
        if failure == "placed_beside":  # every sensor as in a nominal place, the item beside the bin
            assert _inside(item[-1], bin_[-1]) < 0.3 < 0.95 < _inside(nominal.object_boxes["object"][-1],
                                                                         nominal.object_boxes["bin"][-1])
        if failure == "collision":  # a sideways force while carried, the arm sways, the item stays held
            lateral = np.hypot(*(trial.per_frame(WRENCH)[:, :2] - trial.streams[WRENCH].values[0, :2]).T)
            assert lateral[start:end + 1].max() > 10.0 > 5.0 > lateral[:start].max()
            assert _inside(item[-1], bin_[-1]) > 0.95


def test_the_yaml_expectations_hold_in_nominal_trials_and_name_each_failure(task) -> None:
    """The bundled YAML's sensor and object checks (no training), through the monitor, on boxes and sensors only."""
    detector = ExpectationDetector(task)
    for seed in (20, 21):
        assert monitor_trial(task, [detector], simulate_trial(task, seed, None, video=False)).verdict == "nominal"
    for failure in FAILURES:
        report = monitor_trial(task, [detector], simulate_trial(task, 22, failure, video=False))
        assert report.verdict == failure
        first = next(a for a in report.actions if a.verdict != "nominal")
        assert first.name in task.failure_mode_by_name(failure).actions


def _gap(a: np.ndarray, b: np.ndarray) -> float:
    dx = max(0.0, a[0] - b[2], b[0] - a[2])
    dy = max(0.0, a[1] - b[3], b[1] - a[3])
    return math.hypot(dx, dy)


def _inside(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    return ix * iy / ((a[2] - a[0]) * (a[3] - a[1]))


def test_simulate_fit_monitor_flags_a_dropped_item_not_a_nominal_trial(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    data = yaml.safe_load((bundled_tasks_dir() / f"{TASK}.yaml").read_text())
    data["detectors"] = [{"type": "expectations"}]  # the sensor and object checks: no video model to train
    task_file = tmp_path / "task.yaml"
    task_file.write_text(yaml.safe_dump(data, sort_keys=False))
    trials, models, reports = tmp_path / "trials", tmp_path / "models", tmp_path / "reports"
    assert main(["-q", "simulate", "--task", str(task_file), "--trials", "10", "--seed", "3", "--size", "64x48",
                 "--failure-rate", "0.4", "--workers", "1", "--out", str(trials)]) == 0
    assert main(["-q", "fit", "--task", str(task_file), "--trials", str(trials), "--out", str(models),
                 "--quiet"]) == 0
    split = json.loads((trials / "split.json").read_text())
    outcomes = {name: load_trial(trials / name).labels.outcome_name for name in split["test"]}
    dropped = next(n for n, o in outcomes.items() if o == "dropped")
    nominal = next(n for n, o in outcomes.items() if o == "nominal")
    for name in (dropped, nominal):
        assert main(["-q", "monitor", "--task", str(task_file), "--trial", str(trials / name), "--models",
                     str(models), "--out", str(reports), "--no-html", "--no-video"]) == 0
    verdicts = {name: json.loads((reports / name / "report.json").read_text())["verdict"]
                for name in (dropped, nominal)}
    assert verdicts == {dropped: "dropped", nominal: "nominal"}

