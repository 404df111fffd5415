"""Saved detector files are checked when loaded: corrupt or truncated tensors, NaN / Inf, another task."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.numpy import save_file
from toy_monitoring import WeightDetector, toy_task, toy_trial

from taskmon.detectors.contract import CONFIG_FILE, FORMAT
from taskmon.errors import ModelFileError
from taskmon.saved_models import TENSOR_FILE


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    detector = WeightDetector(toy_task(), instance_name="weight")
    detector.fit([toy_trial(f"t{i}", seed=i) for i in range(3)])
    folder = tmp_path_factory.mktemp("models") / "weight"
    detector.save(folder)
    return folder


def copy_of(saved: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "weight"
    folder.mkdir()
    for name in (CONFIG_FILE, TENSOR_FILE):
        (folder / name).write_bytes((saved / name).read_bytes())
    return folder


def test_a_saved_detector_loads_back(saved: Path) -> None:
    back = WeightDetector.load(saved, toy_task())
    assert back.fitted and back.mean[2] < -9.0  # the carry action reads the book's weight
    assert sorted(p.name for p in saved.iterdir()) == [CONFIG_FILE, TENSOR_FILE]  # no temporary file left


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_tensors_are_refused_naming_file_and_key(saved: Path, tmp_path: Path, bad: float) -> None:
    folder = copy_of(saved, tmp_path)
    std = np.ones(4)
    std[2] = bad
    save_file({"mean": np.zeros(4), "std": std}, str(folder / TENSOR_FILE), metadata={"format": FORMAT,
                                                                                      "type": "toy_weight"})
    with pytest.raises(ModelFileError) as err:
        WeightDetector.load(folder, toy_task())
    assert str(err.value) == (f"{folder / TENSOR_FILE}: tensor 'std' holds NaN or infinite values "
                              f"(first at index (2,)); refit the model")


def test_a_detector_of_another_task_is_refused(saved: Path, tmp_path: Path) -> None:
    folder = copy_of(saved, tmp_path)
    with pytest.raises(ModelFileError) as err:
        WeightDetector.load(folder, toy_task(task="other_carry"))
    assert str(err.value) == (f"{folder / CONFIG_FILE}: task: fitted for task 'toy_carry', not for task "
                              f"'other_carry'; refit it for this task")
    meta = json.loads((folder / CONFIG_FILE).read_text())
    meta["task"] = "other_carry"
    (folder / CONFIG_FILE).write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="fitted for task 'other_carry', not for task 'toy_carry'"):
        WeightDetector.load(folder, toy_task())


FUZZ = settings(max_examples=80, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(data=st.data())
def test_truncated_or_corrupted_tensors_are_a_model_file_error(saved: Path, tmp_path_factory: pytest.TempPathFactory,
                                                               data: st.DataObject) -> None:
    folder = copy_of(saved, tmp_path_factory.mktemp("case"))
    original = (folder / TENSOR_FILE).read_bytes()
    how = data.draw(st.sampled_from(["truncate", "flip", "splice", "empty"]))
    if how == "truncate":
        damaged = original[:data.draw(st.integers(0, len(original) - 1))]
    elif how == "flip":
        i = data.draw(st.integers(0, len(original) - 1))
        damaged = original[:i] + bytes([original[i] ^ data.draw(st.integers(1, 255))]) + original[i + 1:]
    elif how == "splice":
        i = data.draw(st.integers(0, len(original)))
        damaged = original[:i] + data.draw(st.binary(min_size=1, max_size=32)) + original[i:]
    else:
        damaged = b""
    (folder / TENSOR_FILE).write_bytes(damaged)
    try:
        back = WeightDetector.load(folder, toy_task())
    except ModelFileError as err:
        assert str(err).startswith(f"{folder / TENSOR_FILE}: ") and "\n" not in str(err)
        return
    # A flipped bit inside the float data still parses: the values are finite numbers of the right shape.
    assert how == "flip" and np.isfinite(back.mean).all() and np.isfinite(back.std).all()


def test_a_renamed_tensor_is_a_model_file_error(saved: Path, tmp_path: Path) -> None:
    folder = copy_of(saved, tmp_path)
    save_file({"mean": np.zeros(4), "stdev": np.ones(4)}, str(folder / TENSOR_FILE),
              metadata={"format": FORMAT, "type": "toy_weight"})
    with pytest.raises(ModelFileError) as err:
        WeightDetector.load(folder, toy_task())
    assert str(err.value) == f"{folder / TENSOR_FILE}: tensor 'std' is missing (the file holds mean, stdev)"


def test_truncated_tensors(saved: Path, tmp_path: Path) -> None:
    folder = copy_of(saved, tmp_path)
    original = (folder / TENSOR_FILE).read_bytes()
    (folder / TENSOR_FILE).write_bytes(original[: len(original) - 8])
    with pytest.raises(ModelFileError, match="corrupt or truncated safetensors file"):
        WeightDetector.load(folder, toy_task())


def test_saving_on_a_full_disk_is_one_line_and_keeps_the_old_model(saved: Path, tmp_path: Path) -> None:
    import subprocess
    import sys
    import textwrap

    folder = copy_of(saved, tmp_path)
    before = {name: (folder / name).read_bytes() for name in (CONFIG_FILE, TENSOR_FILE)}
    code = textwrap.dedent("""
        import resource, sys
        sys.path.insert(0, "tests")
        from toy_monitoring import WeightDetector, toy_task, toy_trial
        from taskmon.errors import TaskmonError
        detector = WeightDetector(toy_task(), instance_name="weight")
        detector.fit([toy_trial("t0", seed=5)])
        resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
        try:
            detector.save(sys.argv[1])
        except TaskmonError as exc:
            print(exc)
            sys.exit(1)
    """)
    done = subprocess.run([sys.executable, "-c", code, str(folder)], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1], timeout=120)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert done.stdout.strip().startswith(f"{folder / TENSOR_FILE}: cannot write, disk full or file too large")
    assert {name: (folder / name).read_bytes() for name in before} == before
    assert sorted(p.name for p in folder.iterdir()) == sorted(before)
