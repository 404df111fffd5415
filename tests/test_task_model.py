"""Task YAML validation: positions of errors, cross-checks, the validate and schema commands."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from taskmon.cli import main
from taskmon.errors import TaskModelError
from taskmon.task import load_task, parse_task
from taskmon.task.graph import order_violations

TASKS = Path(__file__).resolve().parents[1] / "tasks"
OWN_TASKS = ("birl_pick_place", "vt_grasp", "failure_baxter")

VALID = """\
schema_version: 1
task: tiny
robot:
  name: r
  urdf: bundled:mobile_manipulator
  camera:
    frame: head_camera_optical  # a frame of the bundled URDF (validate checks it)
    width: 64
    height: 48
    intrinsics: {fx: 50, fy: 50, cx: 32, cy: 24}
modalities: [video, gripper]
actions:
  - id: 0
    name: reach
    rois:
      - {name: table, box: [0, 0, 32, 24]}
    expectations:
      - {name: open, signal: gripper, below: 0}
  - id: 1
    name: grab
failure_modes:
  - name: missed
    class_id: 1
    actions: [grab]
    description: the grasp missed
"""


def problems_of(text: str) -> list:
    with pytest.raises(TaskModelError) as info:
        parse_task(text, file="t.yaml")
    return info.value.problems


def test_valid_task_parses() -> None:
    task = parse_task(VALID, file="t.yaml")
    assert [a.name for a in task.actions] == ["reach", "grab"]
    assert task.outcome_names() == {0: "nominal", 1: "missed"}


def test_misspelt_key_two_levels_deep_reports_its_line_and_column() -> None:
    text = VALID.replace("    intrinsics:", "    intrinsic:")
    problems = problems_of(text)
    unknown = [p for p in problems if "unknown key 'intrinsic'" in p.message]
    assert len(unknown) == 1
    p = unknown[0]
    assert (p.file, p.line, p.column) == ("t.yaml", 10, 5)
    assert p.field == "robot.camera.intrinsic"
    assert str(p).startswith("t.yaml:10:5: robot.camera.intrinsic: unknown key")
    # the missing key it was meant to be is reported too
    assert any(q.field == "robot.camera.intrinsics" and "missing" in q.message for q in problems)


def test_misspelt_key_in_a_list_item() -> None:
    text = VALID.replace("      - {name: open, signal: gripper, below: 0}", "      - {name: open, signal: gripper, bellow: 0}")
    problems = problems_of(text)
    p = next(p for p in problems if "bellow" in p.message)
    assert (p.line, p.column) == (18, 39)
    assert p.field == "actions[0].expectations[0].bellow"


def test_wrong_type_names_expected_and_got() -> None:
    problems = problems_of(VALID.replace("width: 64", "width: wide"))
    p = next(p for p in problems if p.field == "robot.camera.width")
    assert p.line == 8 and "integer" in p.message and '"wide"' in p.message


def test_duplicate_key_is_an_error() -> None:
    problems = problems_of(VALID.replace("task: tiny\n", "task: tiny\ntask: tiny2\n"))
    assert any("duplicate key 'task'" in p.message and p.line == 3 for p in problems)


def test_yaml_syntax_error_has_a_position() -> None:
    problems = problems_of(VALID.replace("modalities: [video, gripper]", "modalities: [video, gripper"))
    assert len(problems) == 1 and "not valid YAML" in problems[0].message and problems[0].line is not None


@pytest.mark.parametrize("edit, field, words", [
    (("    name: grab", "    name: reach"), "actions[1].name", "duplicate name"),
    (("  - id: 1", "  - id: 0"), "actions[1].id", "duplicate id"),
    (("    actions: [grab]", "    actions: [grob]"), "failure_modes[0].actions[0]", "unknown action 'grob'"),
    (("box: [0, 0, 32, 24]", "box: [0, 0, 80, 24]"), "actions[0].rois[0].box", "outside the 64x48 image"),
    (("    name: grab", "    name: grab\n    duration: {min: 5, max: 2}"), "actions[1].duration.min", "must not exceed"),
])
def test_cross_checks(edit: tuple[str, str], field: str, words: str) -> None:
    text = VALID.replace(*edit)
    assert text != VALID
    problems = problems_of(text)
    hit = [p for p in problems if p.field == field and words in p.message]
    assert hit, [str(p) for p in problems]
    assert hit[0].line is not None


def test_unreachable_action_is_reported() -> None:
    text = VALID + "action_graph:\n  start: [grab]\n  edges: [[grab, grab]]\n"
    problems = problems_of(text)
    assert any("['reach'] cannot be reached" in p.message for p in problems)


def test_signal_needs_its_modality() -> None:
    problems = problems_of(VALID.replace("signal: gripper", "signal: wrench.fz"))
    assert any("needs the 'wrench' modality" in p.message for p in problems)


@pytest.mark.parametrize("name", OWN_TASKS)
def test_bundled_task_validates(name: str) -> None:
    path = TASKS / f"{name}.yaml"
    assert path.read_text().startswith("# yaml-language-server: $schema=../taskmon/schemas/task.schema.json")
    task = load_task(path)
    assert task.task == name
    assert any(d.type == "expectations" for d in task.detectors)
    assert load_task(name).task == name  # bundled by name too


def test_birl_graph_loops_through_idle() -> None:
    task = load_task("birl_pick_place")
    assert [a.id for a in task.actions] == [0, 1, 2, 5, 3, 4]
    names = {a.id: a.name for a in task.actions}
    observed = [names[i] for i in (0, 1, 2, 5, 3, 4, 0)]
    assert order_violations(task, observed) == []
    assert order_violations(task, [names[i] for i in (0, 1, 5, 2)]) != []


def test_validate_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.yaml"
    good.write_text(VALID)
    bad = tmp_path / "bad.yaml"
    bad.write_text(VALID.replace("    intrinsics:", "    intrinsic:"))
    assert main(["validate", str(good)]) == 0
    assert main(["validate", *(str(TASKS / f"{n}.yaml") for n in OWN_TASKS)]) == 0
    capsys.readouterr()
    assert main(["validate", str(good), str(bad)]) == 1
    err = capsys.readouterr().err
    assert f"{bad}:10:5: robot.camera.intrinsic: unknown key" in err
    assert main(["validate", str(tmp_path / "missing.yaml")]) == 1


def test_schema_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["title"] == "taskmon task model"
    assert "actions" in schema["properties"]
    assert schema["additionalProperties"] is False
