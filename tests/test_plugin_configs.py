"""Typed plugin configs: every detector and feature validates its ``config`` against a pydantic model.

A misspelt or mistyped setting in a task YAML is a ``file:line:col`` error from ``taskmon validate``;
a saved detector.json whose config no longer validates is a ModelFileError naming the file and the
setting; ``taskmon plugins --config NAME`` lists the settings; the monitor skips a detector only when a
modality it *needs* is missing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import pytest
from toy_monitoring import WeightDetector, toy_task, toy_trial

from taskmon.cli import main
from taskmon.cli.schema import task_schema
from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, FrameContext, Score
from taskmon.detectors.discovery import build_detectors, check_configs, detector_class, installed_detectors
from taskmon.errors import ConfigError, ModelFileError, PluginError, TaskModelError
from taskmon.features.cache import FeatureCache, feature_classes
from taskmon.monitor.offline import monitor_trial
from taskmon.task import load_task
from taskmon.task.loading import bundled_tasks_dir

REPO = Path(__file__).resolve().parents[1]
DETECTORS = {d.name: d.detector_class for d in installed_detectors() if d.detector_class is not None}
FEATURES = feature_classes()


def bookshelf_copy(tmp_path: Path, config_line: str) -> tuple[Path, int, int]:
    """The bundled bookshelf task with ``config_line`` under its motion_expectation entry (detectors[1]);
    the line and column of the first key of that config."""
    lines = (bundled_tasks_dir() / "bookshelf_place.yaml").read_text().splitlines()
    at = lines.index("  - type: motion_expectation") + 1
    lines.insert(at, config_line)
    path = tmp_path / "bookshelf_place.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path, at + 1, config_line.index("{") + 2


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "taskmon", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=300)


def test_misspelt_setting_is_a_positioned_error_from_validate(tmp_path: Path) -> None:
    path, line, column = bookshelf_copy(tmp_path, "    config: {windw: 5}")
    result = run_cli("validate", str(path))
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    expected = (f"{path}:{line}:{column}: detectors[1].config.windw: unknown setting of detector "
                f"'motion_expectation' (known: bins, whole_image,")
    assert expected in result.stderr
    assert "window" in result.stderr  # the known settings are listed


def test_wrong_type_is_a_positioned_error_from_validate(tmp_path: Path) -> None:
    path, line, _ = bookshelf_copy(tmp_path, "    config: {window: many}")
    result = run_cli("validate", str(path))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    column = len("    config: {window: ") + 1  # a bad value points at the value
    assert f"{path}:{line}:{column}: detectors[1].config.window: Input should be a valid integer" in result.stderr
    assert '(got "many")' in result.stderr


def test_every_problem_is_listed_and_fit_stops_before_work(tmp_path: Path) -> None:
    path, line, _ = bookshelf_copy(tmp_path, "    config: {windw: 5, bins: -1}")
    task = load_task(path)
    problems = check_configs(task)
    assert [(p.field, p.line) for p in problems] == [("detectors[1].config.bins", line),
                                                     ("detectors[1].config.windw", line)]
    assert "greater than or equal to 1" in problems[0].message
    with pytest.raises(TaskModelError) as info:
        build_detectors(task)
    assert len(info.value.problems) == 2 and not isinstance(info.value, ConfigError)
    # taskmon fit fails on the config before it looks at the (missing) data folder
    assert main(["fit", "--task", str(path), "--trials", str(tmp_path / "no_data"), "--out",
                 str(tmp_path / "models")]) == 1
    assert not (tmp_path / "models").exists()


def test_feature_settings_are_checked_too(tmp_path: Path) -> None:
    text = (bundled_tasks_dir() / "bookshelf_place.yaml").read_text()
    path = tmp_path / "t.yaml"
    line = "  flow: {method: dis, widht: 160}"
    path.write_text(text + "features:\n" + line + "\n")
    n = len(text.splitlines())
    problems = check_configs(load_task(path))
    assert len(problems) == 1
    assert str(problems[0]).startswith(f"{path}:{n + 2}:{line.index('widht') + 1}: features.flow.widht: "
                                       "unknown setting of feature 'flow' (known: method, preset,")


def test_unknown_detector_type_stays_a_plugin_error(tmp_path: Path) -> None:
    task = toy_task(detectors=[{"type": "no_such_plugin", "config": {"x": 1}}])
    assert check_configs(task) == []
    with pytest.raises(PluginError, match="no detector plugin named 'no_such_plugin'"):
        build_detectors(task)


@pytest.mark.parametrize("name", sorted(DETECTORS))
def test_shipped_detector_config_defaults_validate_and_unknown_keys_fail(name: str) -> None:
    model = DETECTORS[name].config_model
    assert model is not DetectorConfig, f"{name} declares no config model"
    defaults = model()
    assert model.model_validate(defaults.model_dump(mode="json")) == defaults  # what detector.json holds
    assert all(info.description for info in model.model_fields.values()), "every setting is described"
    with pytest.raises(ConfigError, match="unknown setting"):
        from taskmon.features.config import validate_config

        validate_config(model, {"no_such_setting": 1}, f"detector {name!r}", f"detectors.{name}.config")


@pytest.mark.parametrize("name", sorted(FEATURES))
def test_shipped_feature_config_defaults_validate_and_unknown_keys_fail(name: str) -> None:
    model = FEATURES[name].config_model
    defaults = model()
    assert model.model_validate(defaults.model_dump(mode="json")) == defaults
    with pytest.raises(ConfigError, match=f"features.{name}.no_such_setting: unknown setting of feature"):
        FeatureCache(toy_task(features={name: {"no_such_setting": 1}}), [name])


def test_config_reads_like_the_old_dict() -> None:
    config = detector_class("motion_expectation").config_model.model_validate({"window": 5})
    assert config["window"] == 5 == config.window and config.get("window", 1) == 5
    assert config.get("no_such_setting", 7) == 7 and "bins" in config and "nope" not in config
    assert dict(config)["bins"] == 10 and {**config}["window"] == 5
    with pytest.raises(KeyError):
        config["no_such_setting"]


def test_plugins_config_lists_the_settings(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plugins", "--config", "motion_expectation"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines()[2:]}
    assert rows["window"].split()[1:3] == ["integer", "15"] and "mean deviation" in rows["window"]
    assert main(["plugins", "--config", "motion_expectation", "--json"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["additionalProperties"] is False and schema["properties"]["window"]["default"] == 15
    assert main(["plugins", "--config", "flow"]) == 0  # features too
    assert "finest_scale" in capsys.readouterr().out
    assert main(["plugins", "--config", "nope"]) == 1
    assert "no detector or feature plugin named 'nope'" in capsys.readouterr().err


def test_plugins_table_shows_needed_and_optional_modalities(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plugins"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[4:6] == ["modalities", "optional"]  # after name, version, package, kind
    hmm = next(line.split() for line in lines if line.startswith("hmm "))
    assert hmm[4:7] == ["detector", "wrench,gripper,joints", "video"]  # the package is two words


def test_saved_config_with_a_wrong_type_is_a_model_file_error(tmp_path: Path) -> None:
    task = load_task("bookshelf_place")
    detector = build_detectors(task, only=["expectations"])[0]
    folder = tmp_path / "expectations"
    detector.save(folder)
    meta = json.loads((folder / "detector.json").read_text())
    assert meta["config"] == {"check_order": True, "check_durations": True, "joint_names": []}
    assert type(detector).load(folder, task).config == detector.config
    meta["config"]["check_order"] = "sometimes"
    (folder / "detector.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match=r"detector\.json: config\.check_order: Input should be a valid boolean"):
        type(detector).load(folder, task)


def test_instances_do_not_overwrite_the_class_modalities() -> None:
    task = load_task("bookshelf_place")
    for detector in build_detectors(task):
        assert "modalities" not in vars(detector), detector.name
        assert set(detector.needed_modalities()) <= set(type(detector).modalities) | set(
            type(detector).optional_modalities)


class OptionalWrenchDetector(Detector):
    """Needs the gripper; reads the wrench when it is there."""

    name: ClassVar[str] = "toy_optional_wrench"
    modalities: ClassVar[tuple[str, ...]] = ("gripper",)
    optional_modalities: ClassVar[tuple[str, ...]] = ("wrench",)

    def score_frame(self, context: FrameContext) -> Score:
        wrench = context.observation.wrench
        return Score(0.5 if wrench is None else 0.0)


def test_detector_with_an_optional_modality_still_scores_when_it_is_missing() -> None:
    task = toy_task()
    nominal = [toy_trial(f"n{i}", seed=i) for i in range(8)]
    weight = WeightDetector(task, instance_name="weight")
    weight.fit(nominal)
    weight.calibrate(nominal, target_fpr=0.0)
    optional = OptionalWrenchDetector(task, instance_name="optional")
    report = monitor_trial(task, [weight, optional], toy_trial(nan_frames=[3, 4, 50]))
    assert report.health.nan_readings == {"wrench": 3}
    for frame in (3, 4, 50):
        assert report.scores.detectors["weight"][frame] is None  # needs the wrench: skipped
        assert report.scores.detectors["optional"][frame] is not None  # only reads it when present
    assert report.scores.detectors["optional"][5] is not None


def test_committed_task_schema_is_the_generated_one() -> None:
    committed = json.loads((REPO / "taskmon" / "schemas" / "task.schema.json").read_text())
    shipped = {name: cls for name, cls in DETECTORS.items() if cls.__module__.startswith("taskmon_plugins.")}
    generated = task_schema(shipped, {n: c for n, c in FEATURES.items() if c.__module__.startswith("taskmon_plugins.")})
    assert committed == generated, "regenerate it: taskmon schema --out taskmon/schemas/task.schema.json"
    variants = committed["$defs"]["DetectorSpec"]["oneOf"]
    motion = next(v for v in variants if v["properties"]["type"].get("const") == "motion_expectation")
    ref = motion["properties"]["config"]["$ref"].rsplit("/", 1)[-1]
    assert "window" in committed["$defs"][ref]["properties"]
    assert committed["$defs"][ref]["additionalProperties"] is False
