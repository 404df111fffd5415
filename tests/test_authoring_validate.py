"""``taskmon validate`` checks a task against its robot and, with ``--trials``, against recorded data.

Each mistake a new user makes when writing a task YAML for their robot is a positioned
``file:line:col`` error naming the field: a URDF that does not exist, a frame or a joint the URDF
lacks, a failure-mode signature that names nothing, an ROI object the data never boxes, a modality
the data did not record, an action id of the data the task lacks, a misspelt detector setting.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from taskmon.cli import main
from taskmon.simulator import simulate_dataset
from taskmon.task.loading import bundled_tasks_dir

BOOKSHELF = (bundled_tasks_dir() / "bookshelf_place.yaml").read_text()
SMALL = (160, 120)


def write_task(tmp_path: Path, old: str, new: str, name: str = "task.yaml") -> tuple[Path, int, int]:
    """The bookshelf task with the first ``old`` replaced by ``new``; the 1-based line and column of ``new``."""
    assert old in BOOKSHELF
    text = BOOKSHELF.replace(old, new, 1)
    at = text.index(new)
    line = text.count("\n", 0, at) + 1
    column = at - (text.rfind("\n", 0, at) + 1) + 1
    path = tmp_path / name
    path.write_text(text)
    return path, line, column


def validate(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(["validate", *args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("validate") / "bookshelf"
    simulate_dataset("bookshelf_place", 2, 7, out, failure_rate=0.0, size=SMALL, workers=1)
    return out


def test_bundled_tasks_validate(capsys: pytest.CaptureFixture[str]) -> None:
    names = sorted(p.stem for p in bundled_tasks_dir().glob("*.yaml"))
    code, out, err = validate(capsys, *names)
    assert code == 0, err
    assert out.count(": ok (") == len(names)


def test_missing_urdf(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, line, column = write_task(tmp_path, "bundled:mobile_manipulator", "robots/my_arm.urdf")
    code, _, err = validate(capsys, str(path))
    assert code == 1 and "Traceback" not in err
    assert f"{path}:{line}:{column}: robot.urdf: URDF file" in err
    assert "my_arm.urdf' does not exist" in err


def test_urdf_pinocchio_cannot_load(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>"
                                          "<parent link='a'/><child link='nowhere'/></joint></robot>")
    path, line, column = write_task(tmp_path, "bundled:mobile_manipulator", "broken.urdf")
    code, _, err = validate(capsys, str(path))
    assert code == 1 and "Traceback" not in err
    assert f"{path}:{line}:{column}: robot.urdf:" in err


def test_camera_frame_not_in_urdf(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, line, column = write_task(tmp_path, "frame: head_camera_optical", "frame: head_camera_optcal")
    column += len("frame: ")
    code, _, err = validate(capsys, str(path))
    assert code == 1
    assert (f"{path}:{line}:{column}: robot.camera.frame: frame 'head_camera_optcal' is not in the URDF "
            f"mobile_manipulator.urdf (did you mean 'head_camera_optical'?)") in err


def test_end_effector_frame_not_in_urdf(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, line, column = write_task(tmp_path, "end_effector_frame: end_effector", "end_effector_frame: hand")
    code, _, err = validate(capsys, str(path))
    assert code == 1
    assert f"{path}:{line}:{column + len('end_effector_frame: ')}: robot.end_effector_frame: frame 'hand'" in err


def test_unknown_joint_signal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, line, column = write_task(tmp_path, "signal: wrench.fy", "signal: joint.torso_lift_jiont")
    code, _, err = validate(capsys, str(path))
    assert code == 1
    assert (f"{path}:{line}:{column + len('signal: ')}: actions[0].expectations[3].signal: signal "
            f"'joint.torso_lift_jiont': 'torso_lift_jiont' is not a joint of the URDF mobile_manipulator.urdf "
            f"(did you mean 'torso_lift_joint'?)") in err


def test_known_joint_signal_is_ok(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _, _ = write_task(tmp_path, "signal: wrench.fy", "signal: joint.torso_lift_joint")
    code, out, err = validate(capsys, str(path))
    assert code == 0, err


def test_misspelt_signature(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    old = "signatures: [lateral_contact, flow_prediction"
    path, line, column = write_task(tmp_path, old, "signatures: [lateral_contcat, flow_prediction")
    code, _, err = validate(capsys, str(path))
    assert code == 1
    assert (f"{path}:{line}:{column + len('signatures: [')}: failure_modes[1].signatures[0]: signature "
            f"'lateral_contcat' names no expectation, detector or check of this task (did you mean "
            f"'lateral_contact'?") in err
    assert err.count("signature '") == 1  # region checks (unexpected_motion:book), plugins and built-ins are known


def test_unknown_detector_config_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, line, column = write_task(tmp_path, "  - type: motion_expectation\n",
                                    "  - type: motion_expectation\n    config: {whole_imag: true}\n")
    code, _, err = validate(capsys, str(path))
    assert code == 1
    assert f"{path}:{line + 1}:{len('    config: {') + 1}: detectors[1].config.whole_imag: unknown setting" in err


def test_trials_misspelt_roi_object(tmp_path: Path, dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    old = "{name: book, objects: [book, end_effector], axis: xy, margin: 12}"
    path, line, column = write_task(tmp_path, old, "{name: book, objects: [bok, end_effector], axis: xy, margin: 12}")
    code, _, _ = validate(capsys, str(path))
    assert code == 0  # without the data nothing says which objects exist
    code, _, err = validate(capsys, str(path), "--trials", str(dataset))
    assert code == 1
    column += len("{name: book, objects: [")
    assert f"{path}:{line}:{column}: actions[0].rois[0].objects[0]: object 'bok' is in no object_boxes.json" in err
    assert "objects there: book, end_effector" in err


def test_trials_agree_with_bundled_task(dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = validate(capsys, "bookshelf_place", "--trials", str(dataset))
    assert code == 0, err
    assert "checked against 2 trials" in err


def test_trials_missing_modality_and_unknown_action(tmp_path: Path, dataset: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    shutil.copytree(dataset, data)
    trial = sorted(p for p in data.iterdir() if p.is_dir())[0]
    for name in ("wrench.npy", "wrench_ts.npy", "wrench_resampled.npy"):
        (trial / name).unlink(missing_ok=True)
    actions = np.load(trial / "robot_actions.npy")
    actions[-3:] = 9
    np.save(trial / "robot_actions.npy", actions)
    code, _, err = validate(capsys, "bookshelf_place", "--trials", str(data))
    assert code == 1
    text = BOOKSHELF
    at = text.index("modalities: [video, joints, wrench")
    line = text.count("\n", 0, at) + 1
    column = len("modalities: [video, joints, ") + 1
    assert (f"bookshelf_place:{line}:{column}: modalities[2]: modality 'wrench' is declared but 1 trial, "
            f"e.g. {trial.name} of 2 in {data} did not record it") in err
    assert f"action id 9 occurs in robot_actions.npy of 1 trial, e.g. {trial.name}" in err
