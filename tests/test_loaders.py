"""Dataset loaders on small generated data in each layout, and the real FINO-Net clips."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from taskmon.cli import main
from taskmon.errors import TrialError
from taskmon.trial import find_trials, load_trial
from taskmon.trial.layouts import layout_of
from taskmon.trial.loaders import load_armbench


def write_images(folder: Path, n: int, name: str = "frame_%04d.jpg", size: tuple[int, int] = (24, 32)) -> None:
    folder.mkdir(parents=True)
    for i in range(n):
        img = np.full((*size, 3), 10 * i, dtype=np.uint8)
        cv2.imwrite(str(folder / (name % i)), img)


def write_video(path: Path, n: int, size: tuple[int, int] = (32, 48), fps: float = 15.0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (size[1], size[0]))
    for i in range(n):
        writer.write(np.full((*size, 3), 8 * i, dtype=np.uint8))
    writer.release()


# -- Bookshelf ----------------------------------------------------------------------------------------

def make_bookshelf(folder: Path, m: int = 6, anomalies: list | None = None) -> Path:
    write_images(folder / "rgb", m)
    write_images(folder / "rendered_body", m, name="%04d.png")
    np.save(folder / "joint_names.npy", np.array(["head_tilt", "arm_lift"]))
    np.save(folder / "joint_state_positions.npy", np.arange(2 * m, dtype=float).reshape(m, 2))
    np.save(folder / "joint_state_velocities.npy", np.zeros((m, 2)))
    np.save(folder / "camera_matrix.npy", np.tile(np.eye(4), (m, 1, 1)))
    (folder / "annotation.json").write_text(json.dumps({"Anomalies": anomalies or []}))
    return folder


def test_bookshelf_trial(tmp_path: Path) -> None:
    folder = make_bookshelf(tmp_path / "trial_01", anomalies=[[1, 2], [4, 4]])
    assert layout_of(folder).name == "bookshelf"
    trial = load_trial(folder)
    assert trial.n_frames == 6 and trial.fps == pytest.approx(10.0)  # no timestamps: 10 Hz
    assert trial.frames[2].shape == (24, 32, 3) and abs(int(trial.frames[2][0, 0, 0]) - 20) <= 2
    assert trial.rendered_body is not None and len(trial.rendered_body) == 6
    assert trial.joint_names == ("head_tilt", "arm_lift")
    np.testing.assert_allclose(trial.per_frame("joint_positions")[3], [6, 7])
    assert "joint_velocities" in trial.streams
    assert trial.camera_poses.shape == (6, 4, 4)
    assert trial.labels.anomalies == [(1, 2), (4, 4)] and trial.labels.is_nominal is False
    assert trial.labels.frame_mask(6).tolist() == [False, True, True, False, True, False]
    assert trial.task == "bookshelf_place"


def test_bookshelf_nominal_and_timestamps(tmp_path: Path) -> None:
    folder = make_bookshelf(tmp_path / "t")
    np.save(folder / "timestamps.npy", np.array([0.0, 0.05, 0.1, 0.2, 0.25, 0.3]))
    trial = load_trial(folder)
    assert trial.labels.outcome == 0 and trial.labels.is_nominal
    assert trial.frame_times[3] == 0.2


@pytest.mark.parametrize("breakage, message", [
    (lambda f: np.save(f / "joint_state_positions.npy", np.zeros((5, 2))),
     r"joint_state_positions\.npy: has 5 rows but its timestamps have 6"),
    (lambda f: np.save(f / "camera_matrix.npy", np.zeros((6, 3, 4))), r"camera_matrix\.npy: expected shape \(6, 4, 4\)"),
    (lambda f: (f / "annotation.json").write_text('{"Anomalies": [[2, 9]]}'),
     r"annotation\.json: Anomalies\[0\] = \[2, 9\] is outside the trial's 6 frames"),
    (lambda f: (f / "annotation.json").write_text('{"Anomalies": [[3, 1]]}'), r"Anomalies\[0\] must be"),
    (lambda f: next((f / "rendered_body").iterdir()).unlink(), r"rendered_body: has 5 images but rgb/ has 6"),
    (lambda f: (f / "joint_names.npy").unlink(), r"joint_names\.npy: required"),
])
def test_bookshelf_malformed(tmp_path: Path, breakage, message: str) -> None:
    folder = make_bookshelf(tmp_path / "t")
    breakage(folder)
    with pytest.raises(TrialError, match=message):
        load_trial(folder)


def test_bookshelf_nan_joint(tmp_path: Path) -> None:
    folder = make_bookshelf(tmp_path / "t")
    values = np.zeros((6, 2))
    values[4, 1] = np.nan
    np.save(folder / "joint_state_positions.npy", values)
    with pytest.raises(TrialError, match=r"joint_state_positions\.npy: NaN or infinite reading at index \(4, 1\)"):
        load_trial(folder)


# -- ARMBench -----------------------------------------------------------------------------------------

def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def make_armbench(root: Path, segments: bool = True) -> Path:
    labels = {"a1": "nominal", "a2": "open", "a3": "deconstruction"}
    for vid, label in labels.items():
        write_video(root / "videos" / f"{vid}.mp4", 10)
        (root / "annotations").mkdir(parents=True, exist_ok=True)
        (root / "annotations" / f"{vid}.json").write_text(json.dumps({"label": label}))
    if segments:
        pa = pytest.importorskip("pyarrow")
        import pyarrow.parquet as pq

        actions = np.repeat([0, 1, 2, 3, 4], 2)
        boxes = {"end_effector": [[0, 0, 10, 10]] * 5 + [None] * 5}
        table = pa.table({
            "id": ["a1", "a2", "a3"],
            "actions": [npy_bytes(actions.astype(np.int16)), actions.astype(np.uint8).tobytes(), npy_bytes(actions)],
            "fps": [20.0, 20.0, None],
            "object_boxes": [json.dumps(boxes), None, None],
        })
        pq.write_table(table, root / "action_segments.parquet")
    return root


def test_armbench_root(tmp_path: Path) -> None:
    root = make_armbench(tmp_path / "armbench")
    trials = load_armbench(root)
    assert [t.name for t in trials] == ["a1", "a2", "a3"]
    assert [t.labels.outcome for t in trials] == [0, 1, 2]
    assert [t.labels.outcome_name for t in trials] == ["nominal", "open", "deconstruction"]
    for t in trials:
        assert t.n_frames == 10 and t.has_video
        assert [a for a, _, _ in t.action_segments()] == [0, 1, 2, 3, 4]
        assert t.task == "armbench_pick_place"
    assert trials[0].fps == pytest.approx(20.0)  # from the parquet row
    assert trials[2].fps == pytest.approx(15.0)  # from the video
    assert np.isnan(trials[0].object_boxes["end_effector"][7]).all()
    assert [t.name for t in load_armbench(root, ids=["a2"])] == ["a2"]
    with pytest.raises(TrialError, match="no video for ids"):
        load_armbench(root, ids=["zz"])


def test_armbench_video_as_a_trial_and_find_trials(tmp_path: Path) -> None:
    root = make_armbench(tmp_path / "armbench")
    video = root / "videos" / "a2.mp4"
    assert layout_of(video).name == "armbench"
    trial = load_trial(video)
    assert trial.labels.outcome == 1 and trial.actions is not None
    assert [p.name for p in find_trials(root / "videos")] == ["a1.mp4", "a2.mp4", "a3.mp4"]
    assert find_trials(root) == find_trials(root / "videos")  # the dataset root lists its videos


def test_armbench_without_segments(tmp_path: Path) -> None:
    root = make_armbench(tmp_path / "armbench", segments=False)
    trial = load_trial(root / "videos" / "a1.mp4")
    assert trial.actions is None and trial.labels.outcome == 0


def test_armbench_malformed(tmp_path: Path) -> None:
    root = make_armbench(tmp_path / "armbench")
    (root / "annotations" / "a1.json").write_text('{"lable": "nominal"}')
    with pytest.raises(TrialError, match=r"a1\.json: expected \{\"label\""):
        load_trial(root / "videos" / "a1.mp4")
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"id": ["a2"], "actions": [np.zeros(4, np.uint8).tobytes()]}),
                   root / "action_segments.parquet")
    with pytest.raises(TrialError, match=r"has 4 per-frame actions but .*a2\.mp4 has 10 frames"):
        load_trial(root / "videos" / "a2.mp4")
    (root / "action_segments.parquet").write_bytes(b"not parquet")
    with pytest.raises(TrialError, match="not a readable parquet file"):
        load_trial(root / "videos" / "a2.mp4")


# -- FINO-Net / FAILURE clips ---------------------------------------------------------------------------

def test_generated_clip_with_annotation(tmp_path: Path) -> None:
    folder = tmp_path / "pour"
    write_video(folder / "7.mp4", 5)
    write_video(folder / "8.mp4", 5)
    with zipfile.ZipFile(tmp_path / "annotation.zip", "w") as zf:
        zf.writestr("pour_annotation.txt", "name,label\n7,1\n8,0\n")
    assert load_trial(folder / "7.mp4").labels.outcome == 1
    trial = load_trial(folder / "8.mp4")
    assert trial.labels.outcome == 0 and trial.n_frames == 5 and trial.fps == pytest.approx(10.0)
    assert trial.task == "failure_baxter" and not trial.streams


@pytest.mark.real
def test_fino_net_clips(real_fixtures: Path, capsys: pytest.CaptureFixture[str]) -> None:
    clips = sorted((real_fixtures / "fino_net").glob("*.gif"))
    if not clips:
        pytest.skip("no FINO-Net clips")
    for clip in clips:
        trial = load_trial(clip)
        assert 39 <= trial.n_frames <= 129, clip.name
        assert trial.frames[0].shape == (224, 224, 3)
        assert trial.labels.outcome == (1 if clip.stem.endswith("_f") else 0)
        assert trial.fps == pytest.approx(10.0) and trial.task == "failure_baxter"
    trial = load_trial(clips[0])
    last = trial.frames[trial.n_frames - 1]
    again = trial.frames[0]  # random access back to the start re-opens the clip
    assert last.shape == again.shape
    capsys.readouterr()
    assert main(["info", str(clips[0])]) == 0
    out = capsys.readouterr().out
    assert "layout: clip" in out and "224x224" in out and "outcome:" in out
