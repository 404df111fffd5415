"""Fuzzing the inputs users write or record: task YAMLs, trial folders, bag mappings.

Whatever the input, the loaders either succeed or raise the project's own
error type with a message; never a raw exception from yaml, numpy or pydantic.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from taskmon.errors import MappingError, TaskModelError, TrialError
from taskmon.task import parse_task
from taskmon.trial import Labels, Stream, Trial, read_trial, write_trial
from taskmon.trial.bags import parse_mapping

TASKS = Path(__file__).resolve().parents[1] / "tasks"
BIRL_TASK = (TASKS / "birl_pick_place.yaml").read_text()
BIRL_MAPPING = (TASKS / "bag_mappings" / "birl_baxter.yaml").read_text()

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                      HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-5, 300), st.floats(allow_nan=True),
                    st.text(max_size=8), st.sampled_from(["idle", "gripper", "wrench.fz", "always", "/tag"]))
keys = st.one_of(st.sampled_from(["schema_version", "task", "robot", "actions", "id", "name", "topic", "field",
                                  "expectations", "signal", "above", "modalities", "action", "joints", "urdf"]),
                 st.text(max_size=6))
documents = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                          st.dictionaries(keys, inner, max_size=5)), max_leaves=20)


def mutate(text: str, data: st.DataObject) -> str:
    """Delete, duplicate or replace a random slice of a valid document."""
    lines = text.splitlines(keepends=True)
    i = data.draw(st.integers(0, len(lines) - 1))
    how = data.draw(st.sampled_from(["delete", "duplicate", "replace", "insert", "indent"]))
    if how == "delete":
        del lines[i]
    elif how == "duplicate":
        lines.insert(i, lines[i])
    elif how == "indent":
        lines[i] = data.draw(st.sampled_from([" ", "  ", "\t", ""])) + lines[i].lstrip()
    else:
        line = lines[i]
        a = data.draw(st.integers(0, len(line)))
        b = data.draw(st.integers(a, len(line)))
        piece = data.draw(st.text(alphabet=st.sampled_from(list(":-[]{}#&*!|>'\"%@ ,0123456789abcxyz\n")), max_size=6))
        lines[i] = line[:a] + piece + (line[b:] if how == "replace" else line[a:])
    return "".join(lines)


def check_problems(err: Exception) -> None:
    assert str(err).strip(), "the error has no message"
    for p in getattr(err, "problems", []):
        assert p.message


# -- task YAML ------------------------------------------------------------------------------------------

@FUZZ
@given(st.text(max_size=200))
def test_task_loader_on_any_text(text: str) -> None:
    try:
        parse_task(text, file="f.yaml")
    except TaskModelError as err:
        check_problems(err)


@FUZZ
@given(documents)
def test_task_loader_on_any_yaml_structure(doc: object) -> None:
    text = yaml.safe_dump(doc)
    try:
        parse_task(text, file="f.yaml")
    except TaskModelError as err:
        check_problems(err)


@FUZZ
@given(st.data())
def test_task_loader_on_mutated_task(data: st.DataObject) -> None:
    text = mutate(BIRL_TASK, data)
    try:
        parse_task(text, file="birl.yaml")
    except TaskModelError as err:
        check_problems(err)
        assert all(p.file == "birl.yaml" for p in err.problems)


# -- bag mapping ----------------------------------------------------------------------------------------

@FUZZ
@given(st.one_of(st.text(max_size=200), documents.map(yaml.safe_dump)))
def test_mapping_loader_on_any_input(text: str) -> None:
    try:
        parse_mapping(text, file="m.yaml")
    except MappingError as err:
        check_problems(err)


@FUZZ
@given(st.data())
def test_mapping_loader_on_mutated_mapping(data: st.DataObject) -> None:
    try:
        parse_mapping(mutate(BIRL_MAPPING, data), file="m.yaml")
    except MappingError as err:
        check_problems(err)


# -- trial reader -----------------------------------------------------------------------------------------

FILES = ["head_cam_ts.npy", "joint_names.npy", "joint_state_ts.npy", "joint_positions.npy", "joint_velocities.npy",
         "wrench_ts.npy", "wrench.npy", "gripper.npy", "tactile.npy", "robot_actions.npy", "human_activity.npy",
         "camera_matrix.npy", "camera_info.json", "object_boxes.json", "task_info.json", "labels/t.json"]


@pytest.fixture(scope="module")
def template() -> Iterator[Path]:
    folder = Path(tempfile.mkdtemp(prefix="taskmon_fuzz_"))
    m = 8
    rng = np.random.default_rng(1)
    times = np.arange(m) / 10.0
    trial = Trial(name="t", frame_times=times,
                  streams={"joint_positions": Stream(times, rng.normal(size=(m, 2)), ("a", "b")),
                           "joint_velocities": Stream(times, rng.normal(size=(m, 2)), ("a", "b")),
                           "wrench": Stream(times, rng.normal(size=(m, 6))),
                           "gripper": Stream(times, np.full(m, 0.5)), "tactile": Stream(times, np.ones((m, 16)))},
                  joint_names=("a", "b"), actions=np.zeros(m, dtype=int), human_actions=np.zeros(m, dtype=int),
                  camera_poses=np.tile(np.eye(4), (m, 1, 1)), camera_info={"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
                  object_boxes={"cup": np.zeros((m, 4))}, labels=Labels(outcome=0, anomalies=[(1, 2)]))
    write_trial(trial, folder / "t")
    read_trial(folder / "t")  # the template itself is valid
    yield folder / "t"
    shutil.rmtree(folder)


arrays = st.one_of(
    st.builds(lambda shape, fill: np.full(shape, fill), st.lists(st.integers(0, 9), max_size=3).map(tuple),
              st.sampled_from([0.0, 1.0, -1.0, np.nan, np.inf, 0.5])),
    st.builds(lambda n: np.arange(n)[::-1].astype(float), st.integers(0, 12)),
    st.builds(lambda n: np.array(["x"] * n), st.integers(0, 9)),
    st.builds(lambda n: np.zeros(n, dtype=bool), st.integers(0, 9)),
    st.builds(lambda n: np.zeros(n, dtype=np.complex64), st.integers(1, 9)),
    st.just(np.float64(3.0)),
)
json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-3, 20), st.floats(allow_nan=False),
                                     st.text(max_size=5)),
                           lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                   st.dictionaries(st.sampled_from(["outcome", "anomalies", "cup", "K",
                                                                                    "task", "x"]), inner, max_size=3)),
                           max_leaves=12)


@FUZZ
@given(name=st.sampled_from(FILES), how=st.sampled_from(["bytes", "array", "json", "delete"]), data=st.data())
def test_trial_reader_on_corrupt_files(template: Path, name: str, how: str, data: st.DataObject) -> None:
    folder = Path(tempfile.mkdtemp(prefix="taskmon_fuzz_case_")) / "t"
    try:
        shutil.copytree(template, folder)
        path = folder / name
        if how == "delete":
            path.unlink()
        elif how == "bytes":
            original = path.read_bytes()
            cut = data.draw(st.integers(0, len(original)))
            path.write_bytes(original[:cut] + data.draw(st.binary(max_size=16)))
        elif how == "array" and name.endswith(".npy"):
            with open(path, "wb") as f:
                np.save(f, data.draw(arrays), allow_pickle=False)
        else:
            path.write_text(json.dumps(data.draw(json_values)))
        try:
            read_trial(folder)
        except TrialError as err:
            check_problems(err)
            assert str(folder) in str(err)  # the message names the file
    finally:
        shutil.rmtree(folder.parent)


BOOKSHELF_FILES = ["annotation.json", "joint_names.npy", "joint_state_positions.npy", "camera_matrix.npy",
                   "timestamps.npy", "rgb/frame_0001.jpg"]


@pytest.fixture(scope="module")
def bookshelf_template() -> Iterator[Path]:
    import cv2

    folder = Path(tempfile.mkdtemp(prefix="taskmon_fuzz_bs_")) / "b"
    (folder / "rgb").mkdir(parents=True)
    for i in range(4):
        cv2.imwrite(str(folder / "rgb" / f"frame_{i:04d}.jpg"), np.full((8, 8, 3), 40 * i, dtype=np.uint8))
    np.save(folder / "joint_names.npy", np.array(["a"]))
    np.save(folder / "joint_state_positions.npy", np.zeros((4, 1)))
    np.save(folder / "camera_matrix.npy", np.tile(np.eye(4), (4, 1, 1)))
    np.save(folder / "timestamps.npy", np.arange(4) / 10.0)
    (folder / "annotation.json").write_text('{"Anomalies": [[1, 2]]}')
    yield folder
    shutil.rmtree(folder.parent)


@FUZZ
@given(name=st.sampled_from(BOOKSHELF_FILES), how=st.sampled_from(["bytes", "array", "json", "delete"]),
       data=st.data())
def test_bookshelf_loader_on_corrupt_files(bookshelf_template: Path, name: str, how: str,
                                           data: st.DataObject) -> None:
    from taskmon.trial import load_trial

    folder = Path(tempfile.mkdtemp(prefix="taskmon_fuzz_bs_case_")) / "b"
    try:
        shutil.copytree(bookshelf_template, folder)
        path = folder / name
        if how == "delete":
            path.unlink()
        elif how == "bytes":
            original = path.read_bytes()
            path.write_bytes(original[: data.draw(st.integers(0, len(original)))] + data.draw(st.binary(max_size=16)))
        elif how == "array" and name.endswith(".npy"):
            with open(path, "wb") as f:
                np.save(f, data.draw(arrays), allow_pickle=False)
        else:
            path.write_text(json.dumps(data.draw(json_values)))
        try:
            trial = load_trial(folder)
            for i in range(trial.n_frames):  # frames decode lazily: a broken image fails here
                trial.frames[i]
        except TrialError as err:
            check_problems(err)
            assert str(folder) in str(err)
    finally:
        shutil.rmtree(folder.parent)


@pytest.fixture(scope="module")
def bag_bytes() -> bytes:
    pytest.importorskip("rosbags")
    from test_bags import write_ros1_bag

    folder = Path(tempfile.mkdtemp(prefix="taskmon_fuzz_bag_"))
    try:
        write_ros1_bag(folder / "a.bag", n=20)
        return (folder / "a.bag").read_bytes()
    finally:
        shutil.rmtree(folder)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_import_bag_on_corrupt_bags(bag_bytes: bytes, data: st.DataObject) -> None:
    from test_bags import ROS1_MAPPING

    from taskmon.errors import TaskmonError
    from taskmon.trial.bags import import_bag

    raw = bytearray(bag_bytes)
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    else:
        for _ in range(data.draw(st.integers(1, 8))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    folder = Path(tempfile.mkdtemp(prefix="taskmon_fuzz_bag_case_"))
    try:
        (folder / "c.bag").write_bytes(bytes(raw))
        try:
            import_bag(folder / "c.bag", parse_mapping(ROS1_MAPPING))
        except TaskmonError as err:
            check_problems(err)
    finally:
        shutil.rmtree(folder)
