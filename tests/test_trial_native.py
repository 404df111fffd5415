"""The native trial format: round trip, the resampling rule, clear errors on malformed trials."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from taskmon.errors import TrialError
from taskmon.trial import Labels, Stream, Trial, load_trial, read_trial, resample_latest, write_trial
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, JOINT_VELOCITIES, TACTILE, WRENCH, WRENCH_AXES


def make_trial(m: int = 12, seed: int = 0) -> tuple[Trial, np.ndarray]:
    rng = np.random.default_rng(seed)
    frame_times = np.arange(m) / 10.0
    frames = np.zeros((m, 32, 48, 3), dtype=np.uint8)
    for i in range(m):  # a bright square moving right: survives lossy video coding
        frames[i, 8:24, 2 * i: 2 * i + 16] = (200, 120, 40)
    joint_t = np.arange(2 * m) / 20.0 + 0.01
    names = ("j1", "j2", "j3")
    streams = {
        JOINT_POSITIONS: Stream(joint_t, rng.normal(size=(2 * m, 3)), names),
        JOINT_VELOCITIES: Stream(joint_t, rng.normal(size=(2 * m, 3)), names),
        WRENCH: Stream(np.arange(5 * m) / 50.0, rng.normal(size=(5 * m, 6)), WRENCH_AXES),
        GRIPPER: Stream(frame_times, np.where(np.arange(m) < m // 2, -0.5, 0.5)),
        TACTILE: Stream(frame_times, rng.uniform(size=(m, 16))),
    }
    boxes = np.tile([1.0, 2.0, 11.0, 12.0], (m, 1))
    boxes[0] = np.nan
    trial = Trial(name="t", frame_times=frame_times, streams=streams, joint_names=names,
                  actions=np.repeat([0, 1, 2], m // 3), human_actions=np.zeros(m, dtype=int),
                  camera_poses=np.tile(np.eye(4), (m, 1, 1)),
                  camera_info={"K": [[50, 0, 24], [0, 50, 16], [0, 0, 1]], "width": 48, "height": 32},
                  object_boxes={"cup": boxes}, labels=Labels(outcome=2, outcome_name="drop", anomalies=[(3, 5)]),
                  task="handover_r2h", robot="hsr")
    return trial, frames


def test_round_trip(tmp_path: Path) -> None:
    trial, frames = make_trial()
    out = write_trial(trial, tmp_path / "trial_a", frames=frames)
    back = load_trial(out)
    assert back.name == "trial_a"
    np.testing.assert_array_equal(back.frame_times, trial.frame_times)
    assert back.frames is not None and len(back.frames) == trial.n_frames
    first = back.frames[5]
    assert first.shape == (32, 48, 3)
    assert np.abs(first.astype(int) - frames[5].astype(int)).mean() < 12  # lossy mp4
    assert back.joint_names == ("j1", "j2", "j3")
    for key in (JOINT_POSITIONS, JOINT_VELOCITIES, WRENCH):
        np.testing.assert_allclose(back.streams[key].times, trial.streams[key].times)
        np.testing.assert_allclose(back.streams[key].values, trial.streams[key].values)
    np.testing.assert_allclose(back.per_frame(GRIPPER), trial.per_frame(GRIPPER))
    np.testing.assert_allclose(back.per_frame(TACTILE), trial.per_frame(TACTILE))
    np.testing.assert_array_equal(back.actions, trial.actions)
    np.testing.assert_array_equal(back.human_actions, trial.human_actions)
    np.testing.assert_allclose(back.camera_poses, trial.camera_poses)
    assert back.camera_info == trial.camera_info
    np.testing.assert_allclose(back.object_boxes["cup"], trial.object_boxes["cup"])
    assert (back.labels.outcome, back.labels.outcome_name, back.labels.anomalies) == (2, "drop", [(3, 5)])
    assert (back.task, back.robot) == ("handover_r2h", "hsr")
    # the resampled copy for HFD compatibility is the latest joint reading at or before each frame
    resampled = np.load(out / "joint_pos_resampled.npy")
    np.testing.assert_allclose(resampled, trial.per_frame(JOINT_POSITIONS), equal_nan=True)


def test_trial_without_video_round_trips(tmp_path: Path) -> None:
    trial = Trial(name="x", frame_times=np.arange(5) * 0.01, actions=np.array([0, 0, 1, 1, 0]))
    back = read_trial(write_trial(trial, tmp_path / "x"))
    assert back.frames is None and not back.has_video
    assert back.action_segments() == [(0, 0, 1), (1, 2, 3), (0, 4, 4)]


def test_resampling_takes_the_latest_reading_at_or_before() -> None:
    times = np.array([0.0, 1.0, 2.0])
    values = np.array([[10.0], [20.0], [30.0]])
    out = resample_latest(times, values, np.array([-0.5, 0.0, 0.5, 1.0, 1.999, 2.5]))
    np.testing.assert_array_equal(out[1:, 0], [10, 10, 20, 20, 30])
    assert np.isnan(out[0, 0])  # before the first reading: unknown
    stream = Stream(times, values)
    np.testing.assert_array_equal(stream.at(np.array([1.5]))[:, 0], [20])


def test_repeated_timestamps_take_the_last_reading() -> None:
    out = resample_latest(np.array([0.0, 1.0, 1.0]), np.array([1.0, 2.0, 3.0]), np.array([1.0]))
    assert out[0] == 3.0


@pytest.fixture
def trial_dir(tmp_path: Path) -> Path:
    trial, frames = make_trial()
    return write_trial(trial, tmp_path / "bad", frames=frames)


def test_missing_required_file(trial_dir: Path) -> None:
    (trial_dir / "joint_names.npy").unlink()
    with pytest.raises(TrialError, match=r"joint_names\.npy: required"):
        read_trial(trial_dir)
    (trial_dir / "head_cam_ts.npy").unlink()
    with pytest.raises(TrialError, match=r"head_cam_ts\.npy: required file is missing"):
        read_trial(trial_dir)
    with pytest.raises(TrialError, match="not a trial in any known layout"):
        load_trial(trial_dir)


def test_shape_mismatch_names_the_file(trial_dir: Path) -> None:
    np.save(trial_dir / "wrench.npy", np.zeros((7, 6)))
    with pytest.raises(TrialError, match=r"wrench\.npy: has 7 rows but its timestamps have 60"):
        read_trial(trial_dir)


def test_wrong_width_names_the_file(trial_dir: Path) -> None:
    np.save(trial_dir / "joint_positions.npy", np.zeros((24, 2)))
    with pytest.raises(TrialError, match=r"joint_positions\.npy: expected 3 columns"):
        read_trial(trial_dir)


def test_non_increasing_timestamps_name_the_index(trial_dir: Path) -> None:
    ts = np.load(trial_dir / "head_cam_ts.npy")
    ts[7] = ts[6]
    np.save(trial_dir / "head_cam_ts.npy", ts)
    with pytest.raises(TrialError, match=r"head_cam_ts\.npy: timestamps are not strictly increasing at index 7"):
        read_trial(trial_dir)


def test_decreasing_sensor_timestamps_name_the_index(trial_dir: Path) -> None:
    ts = np.load(trial_dir / "wrench_ts.npy")
    ts[30] = ts[28]
    np.save(trial_dir / "wrench_ts.npy", ts)
    with pytest.raises(TrialError, match=r"wrench_ts\.npy: timestamps are not increasing at index 30"):
        read_trial(trial_dir)


def test_nan_reading_names_the_index(trial_dir: Path) -> None:
    w = np.load(trial_dir / "wrench.npy")
    w[13, 4] = np.nan
    np.save(trial_dir / "wrench.npy", w)
    with pytest.raises(TrialError, match=r"wrench\.npy: NaN or infinite reading at index \(13, 4\)"):
        read_trial(trial_dir)


def test_frame_count_mismatch(trial_dir: Path) -> None:
    np.save(trial_dir / "head_cam_ts.npy", np.arange(20) / 10.0)
    with pytest.raises(TrialError, match=r"head_cam\.mp4: has 12 frames but head_cam_ts\.npy has 20"):
        read_trial(trial_dir)


def test_bad_labels(trial_dir: Path) -> None:
    (trial_dir / "labels" / "bad.json").write_text(json.dumps({"outcome": 0, "anomalies": [[3, 99]]}))
    with pytest.raises(TrialError, match=r"bad\.json: anomalies\[0\] = \[3, 99\] is outside the trial's 12 frames"):
        read_trial(trial_dir)
    (trial_dir / "labels" / "bad.json").write_text("{not json")
    with pytest.raises(TrialError, match=r"bad\.json: not valid JSON"):
        read_trial(trial_dir)


def test_corrupt_npy(trial_dir: Path) -> None:
    (trial_dir / "robot_actions.npy").write_bytes(b"garbage")
    with pytest.raises(TrialError, match=r"robot_actions\.npy: not a readable \.npy array"):
        read_trial(trial_dir)


def test_action_labels_outside_the_task_are_refused_by_info(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """An out-of-range robot action label passed ``taskmon info`` silently (found by benchmarks/bad_inputs.py)."""
    from taskmon.cli import main
    from taskmon.simulator.dataset import simulate_trial
    from taskmon.task import load_task
    from taskmon.trial.trial import check_action_labels

    task = load_task("handover_r2h")
    trial = simulate_trial(task, 0, size=(32, 24), fps=10, video=False)
    check_action_labels(trial, task)  # the simulator's labels are the task's
    write_trial(trial, tmp_path / "t")
    assert main(["info", str(tmp_path / "t"), "--task", "handover_r2h"]) == 0
    actions = np.load(tmp_path / "t" / "robot_actions.npy")
    actions[7] = 99
    np.save(tmp_path / "t" / "robot_actions.npy", actions)
    assert main(["info", str(tmp_path / "t"), "--task", "handover_r2h"]) == 1
    assert (f"{tmp_path / 't' / 'robot_actions.npy'}: action id 99 at frame 7 is not an action of task "
            f"'handover_r2h' (its ids: 0, 1, 2, 3, 4)") in capsys.readouterr().err
