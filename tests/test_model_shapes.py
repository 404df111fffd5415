"""Saved models whose tensors, state or config do not fit the detector are refused at load (issue 13, item 5).

Found by ``benchmarks/bad_inputs.py``: wrong tensor shapes loaded and the
detector failed at run time; a config value of the wrong type was a
traceback. Each is now a one-line ModelFileError naming the file and the
tensor or key (the config through the typed plugin configs).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import test_hmm
import test_hmm_predicate_chain
from safetensors.numpy import load_file, save_file
from taskmon_plugins.expectations.detector import ExpectationDetector
from taskmon_plugins.hmm.detector import HMMDetector
from taskmon_plugins.hmm.predicate_chain import PredicateChainDetector
from taskmon_plugins.motion.motion_expectation import MotionExpectationDetector
from taskmon_plugins.motion.synthetic import SceneEvents, synthetic_task, synthetic_trial
from toy_monitoring import toy_task, toy_trial

from taskmon.detectors.contract import CONFIG_FILE, FORMAT, Detector, FrameContext, Score
from taskmon.errors import ModelFileError
from taskmon.saved_models import TENSOR_FILE


@pytest.fixture(scope="module")
def saved_hmm(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, HMMDetector]:
    rng = np.random.default_rng(7)
    trials = [test_hmm.make_trial(rng, f"n{i}") for i in range(6)]
    detector = HMMDetector(test_hmm.make_task(), {"n_states": 3, "n_iter": 10, "cv_folds": 2})
    detector.fit(trials)
    detector.calibrate(trials, 0.01)
    folder = tmp_path_factory.mktemp("hmm") / "hmm"
    detector.save(folder)
    return folder, detector


def copy_of(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / folder.name
    out.mkdir()
    for name in (CONFIG_FILE, TENSOR_FILE):
        (out / name).write_bytes((folder / name).read_bytes())
    return out


def edit_tensor(folder: Path, key: str, value: np.ndarray, kind: str) -> None:
    arrays = load_file(str(folder / TENSOR_FILE))
    arrays[key] = np.ascontiguousarray(value)
    save_file(arrays, str(folder / TENSOR_FILE), metadata={"format": FORMAT, "type": kind})


def edit_meta(folder: Path, edit: Any) -> None:
    meta = json.loads((folder / CONFIG_FILE).read_text())
    edit(meta)
    (folder / CONFIG_FILE).write_text(json.dumps(meta))


def test_a_saved_hmm_loads_back_with_its_shapes(saved_hmm: tuple[Path, HMMDetector]) -> None:
    folder, fitted = saved_hmm
    back = HMMDetector.load(folder, fitted.task)
    assert back.models.keys() == fitted.models.keys()
    np.testing.assert_array_equal(back.models[1].params.transmat, fitted.models[1].params.transmat)


@pytest.mark.parametrize(("key", "cut", "expected"), [
    ("model1.transmat", lambda a: a[:-1, :-1], "expected (3, 3)"),
    ("model2.means", lambda a: a[:, :-1], "expected (3, "),
    ("model1.covars", lambda a: a[:-1], "expected (3, "),
    ("norm.center", lambda a: a[:-1], "expected ("),
    ("model3.occupancy3.low", lambda a: a[:-1], "expected (3,)"),
    ("model1.stats1.sigma", lambda a: a[:-1], "expected ("),
])
def test_wrong_hmm_tensor_shapes_are_refused_naming_file_and_tensor(saved_hmm: tuple[Path, HMMDetector],
                                                                     tmp_path: Path, key: str, cut: Any,
                                                                     expected: str) -> None:
    folder, fitted = saved_hmm
    damaged = copy_of(folder, tmp_path)
    edit_tensor(damaged, key, cut(load_file(str(folder / TENSOR_FILE))[key]), "hmm")
    with pytest.raises(ModelFileError) as err:
        HMMDetector.load(damaged, fitted.task)
    message = str(err.value)
    assert message.startswith(f"{damaged / TENSOR_FILE}: tensor {key!r} has shape ")
    assert expected in message and "\n" not in message


class BrittleDetector(Detector):
    """Restores its tensor with a reshape that any other shape breaks (a plugin without its own checks)."""

    name: ClassVar[str] = "toy_brittle"

    def __init__(self, task: Any, config: Mapping[str, Any] | None = None, instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.table = np.zeros((2, 3))

    def score_frame(self, context: FrameContext) -> Score | None:
        return Score(float(self.table.sum()))

    def state_tensors(self) -> dict[str, np.ndarray]:
        return {"table": self.table}

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self.table = np.asarray(tensors["table"]).reshape(2, 3)

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.offset = float(state.get("offset", 0.0))


def test_any_error_of_a_plugin_loader_is_a_model_file_error_naming_the_file(tmp_path: Path) -> None:
    task = toy_task()
    BrittleDetector(task).save(tmp_path / "b")
    assert BrittleDetector.load(tmp_path / "b", task).table.shape == (2, 3)
    edit_tensor(tmp_path / "b", "table", np.zeros(5), "toy_brittle")
    with pytest.raises(ModelFileError) as err:
        BrittleDetector.load(tmp_path / "b", task)
    assert str(err.value).startswith(f"{tmp_path / 'b' / TENSOR_FILE}: saved state does not fit the detector "
                                     f"(ValueError: cannot reshape")


def test_a_bad_extra_state_is_a_model_file_error_naming_the_file(tmp_path: Path) -> None:
    task = toy_task()
    BrittleDetector(task).save(tmp_path / "b")
    edit_meta(tmp_path / "b", lambda meta: meta.update(state={"offset": "far"}))
    with pytest.raises(ModelFileError) as err:
        BrittleDetector.load(tmp_path / "b", task)
    assert str(err.value).startswith(f"{tmp_path / 'b' / CONFIG_FILE} (with {TENSOR_FILE}): saved state does not "
                                     f"fit the detector (ValueError: could not convert string to float")


def test_a_saved_config_of_the_wrong_type_is_refused_naming_file_and_key(tmp_path: Path) -> None:
    task = toy_task()
    detector = ExpectationDetector(task)
    detector.fit([toy_trial("t0", seed=0)])
    detector.save(tmp_path / "e")
    edit_meta(tmp_path / "e", lambda meta: meta["config"].update(joint_names=5))
    with pytest.raises(ModelFileError) as err:
        ExpectationDetector.load(tmp_path / "e", task)
    assert str(err.value) == f"{tmp_path / 'e' / CONFIG_FILE}: config.joint_names: Input should be a valid list (got 5)"


def test_motion_expectation_stats_of_the_wrong_shape_are_refused(tmp_path: Path) -> None:
    task = synthetic_task(160, 120)
    nominal = [synthetic_trial(task, 60, seed=s, events=SceneEvents(hand_at=36)) for s in range(2)]
    detector = MotionExpectationDetector(task)
    detector.fit(nominal)
    detector.save(tmp_path / "me")
    assert MotionExpectationDetector.load(tmp_path / "me", task).stats.keys() == detector.stats.keys()

    def cut(meta: dict[str, Any]) -> None:
        meta["state"]["stats"][0]["mean"] = meta["state"]["stats"][0]["mean"][:-1]
    edit_meta(tmp_path / "me", cut)
    with pytest.raises(ModelFileError) as err:
        MotionExpectationDetector.load(tmp_path / "me", task)
    assert str(err.value).startswith(f"{tmp_path / 'me' / CONFIG_FILE}: state.stats[0].mean (action ")
    assert "expected (10, 6) from config.bins = 10; refit" in str(err.value)


def test_predicate_chain_states_of_the_wrong_width_are_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    trials = [test_hmm_predicate_chain.make_trial(rng, f"n{i}") for i in range(6)]
    detector = PredicateChainDetector(test_hmm_predicate_chain.make_task())
    detector.fit(trials)
    detector.save(tmp_path / "pc")
    PredicateChainDetector.load(tmp_path / "pc", detector.task)

    def widen(meta: dict[str, Any]) -> None:
        action, rows = next(iter(meta["state"]["starts"].items()))
        meta["state"]["starts"][action] = {state + "1": n for state, n in rows.items()}
    edit_meta(tmp_path / "pc", widen)
    with pytest.raises(ModelFileError) as err:
        PredicateChainDetector.load(tmp_path / "pc", detector.task)
    assert str(err.value).startswith(f"{tmp_path / 'pc' / CONFIG_FILE}: state.starts.")
    assert "does not fit the" in str(err.value)


def test_a_lock_file_that_cannot_be_written_is_one_line(tmp_path: Path) -> None:
    """``fit`` under ``ulimit -f 0`` was an OSError traceback from the lock file (found by benchmarks/bad_inputs.py)."""
    import subprocess
    import sys

    out = tmp_path / "models"
    code = ("import sys\nfrom taskmon.atomic import output_lock\nfrom taskmon.errors import TaskmonError\n"
            "try:\n    with output_lock(sys.argv[1], 'taskmon fit'):\n        pass\n"
            "except TaskmonError as err:\n    print(err)\n    sys.exit(1)\n")
    done = subprocess.run(["bash", "-c", 'ulimit -f 0 && exec "$@"', "bash", sys.executable, "-c", code, str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert done.stdout.startswith(f"{tmp_path / '.models.taskmon-lock'}: ") and len(done.stdout.splitlines()) == 1
