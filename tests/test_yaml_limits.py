"""YAML resource limits: alias bombs and huge files are refused quickly, with a positioned error."""

from __future__ import annotations

import re
import time
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from taskmon.errors import MappingError, TaskModelError, TaskmonError
from taskmon.task.loading import MAX_ALIASES, MAX_BYTES, load_task, parse_task, yaml_limits
from taskmon.trial.bags import load_mapping, parse_mapping

TASKS = Path(__file__).resolve().parents[1] / "tasks"
BIRL_TASK = (TASKS / "birl_pick_place.yaml").read_text()
BIRL_MAPPING = (TASKS / "bag_mappings" / "birl_baxter.yaml").read_text()
POSITIONED = re.compile(r"^(?P<file>[^:]+):(?P<line>\d+):(?P<col>\d+): too many YAML aliases")


def bomb(levels: int = 9, width: int = 9) -> str:
    """The billion laughs: level i is a list of ``width`` aliases of level i - 1 (width ** levels leaves)."""
    lines = ['a0: &a0 ["lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def test_defaults_and_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TASKMON_YAML_MAX_ALIASES", raising=False)
    monkeypatch.delenv("TASKMON_YAML_MAX_BYTES", raising=False)
    assert yaml_limits() == yaml_limits(MAX_ALIASES, MAX_BYTES) and (MAX_ALIASES, MAX_BYTES) == (10_000, 5_000_000)
    monkeypatch.setenv("TASKMON_YAML_MAX_ALIASES", "12")
    monkeypatch.setenv("TASKMON_YAML_MAX_BYTES", "3000")
    assert yaml_limits().max_aliases == 12 and yaml_limits().max_bytes == 3000
    assert yaml_limits(max_aliases=7).max_aliases == 7  # a parameter wins over the environment
    monkeypatch.setenv("TASKMON_YAML_MAX_BYTES", "lots")
    with pytest.raises(TaskmonError, match="TASKMON_YAML_MAX_BYTES: expected a positive whole number"):
        yaml_limits()


@pytest.mark.parametrize("parse, error", [(parse_task, TaskModelError), (parse_mapping, MappingError)])
def test_alias_bomb_fails_fast_in_small_memory(parse, error) -> None:  # type: ignore[no-untyped-def]
    tracemalloc.start()
    start = time.perf_counter()
    try:
        with pytest.raises(error) as err:
            parse(bomb(), file="bomb.yaml")
        elapsed = time.perf_counter() - start
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    message = str(err.value)
    assert elapsed < 1.0 and peak < 20_000_000, (elapsed, peak)
    match = POSITIONED.match(message)
    assert match and match["file"] == "bomb.yaml" and "\n" not in message, message
    # levels 1-3 expand to 18 + 171 + 1548 alias uses; the 6th alias of level 4 (1549 each) passes 10,000
    assert (int(match["line"]), int(match["col"])) == (5, 35)


def test_alias_limit_is_exact_and_configurable(monkeypatch: pytest.MonkeyPatch) -> None:
    # Level 2 of width 3: a1 holds 3 aliases of a0 (size 2 each); a2 holds 3 of a1 (size 1 + 3 * 2 = 7).
    text = bomb(levels=3, width=3)
    uses = 3 * 2 + 3 * 7
    with pytest.raises(TaskModelError, match="too many YAML aliases"):
        parse_task(text, file="t.yaml", max_aliases=uses - 1)
    with pytest.raises(TaskModelError) as err:  # under the limit the file composes, and fails validation
        parse_task(text, file="t.yaml", max_aliases=uses)
    assert "too many YAML aliases" not in str(err.value) and "unknown key 'a0'" in str(err.value)
    monkeypatch.setenv("TASKMON_YAML_MAX_ALIASES", str(uses - 1))
    with pytest.raises(TaskModelError, match="too many YAML aliases"):
        parse_task(text, file="t.yaml")


def test_aliases_a_user_writes_still_load() -> None:
    """Anchors and aliases in a real task: far below the limit, the same task as without them."""
    quiet = "approach_gripper_open\n        signal: gripper\n        below: 0.25"
    assert quiet in BIRL_TASK
    text = BIRL_TASK.replace("        below: 0.25\n        when: at_end", "        below: &open 0.25\n        when: at_end", 1)
    text = text.replace(quiet, quiet.replace("below: 0.25", "below: *open"), 1)
    assert "*open" in text and "&open" in text
    assert parse_task(text, file="t.yaml") == parse_task(BIRL_TASK, file="t.yaml")


def test_recursive_alias_is_refused_with_a_position() -> None:
    with pytest.raises(TaskModelError) as err:
        parse_task("task: &t [1, *t]\n", file="r.yaml")
    assert str(err.value).startswith("r.yaml:1:14: recursive YAML alias *t")


@settings(max_examples=40, deadline=None, derandomize=True)
@given(levels=st.integers(2, 12), width=st.integers(2, 12), limit=st.integers(1, 5000))
def test_nested_aliases_against_any_limit(levels: int, width: int, limit: int) -> None:
    """The expansion is refused exactly when it exceeds the limit, and always within a second."""
    sizes = [2]  # a0: the list and its scalar
    for _ in range(1, levels):
        sizes.append(1 + width * sizes[-1])
    uses = sum(width * sizes[i - 1] for i in range(1, levels))
    start = time.perf_counter()
    with pytest.raises(TaskModelError) as err:
        parse_task(bomb(levels, width), file="b.yaml", max_aliases=limit)
    assert time.perf_counter() - start < 1.0
    refused = "too many YAML aliases" in str(err.value)
    assert refused == (uses > limit)
    if refused:
        assert POSITIONED.match(str(err.value))


def test_file_size_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    big = tmp_path / "big.yaml"
    with open(big, "w") as handle:  # 50 MB: refused before it is parsed (or even read whole)
        handle.write(BIRL_TASK)
        handle.write("# padding\n" * 5_000_000)
    start = time.perf_counter()
    with pytest.raises(TaskModelError) as err:
        load_task(big)
    assert time.perf_counter() - start < 1.0
    assert str(err.value) == (f"{big}: the file has 5000001 bytes or more, more than the limit of 5000000 "
                              f"(set TASKMON_YAML_MAX_BYTES to allow more)")
    small = tmp_path / "task.yaml"
    small.write_text(BIRL_TASK)
    assert load_task(small).task == parse_task(BIRL_TASK).task
    with pytest.raises(TaskModelError, match="more than the limit of 100"):
        load_task(small, max_bytes=100)
    monkeypatch.setenv("TASKMON_YAML_MAX_BYTES", "100")
    with pytest.raises(TaskModelError, match="more than the limit of 100"):
        load_task(small)
    with pytest.raises(TaskModelError, match="more than the limit of 100"):
        parse_task(BIRL_TASK, file="t.yaml")


def test_mapping_limits(tmp_path: Path) -> None:
    path = tmp_path / "mapping.yaml"
    path.write_text(BIRL_MAPPING)
    assert load_mapping(path).sections()
    with pytest.raises(MappingError, match="more than the limit of 50"):
        load_mapping(path, max_bytes=50)
    path.write_text(bomb())
    with pytest.raises(MappingError) as err:
        load_mapping(path)
    assert POSITIONED.match(str(err.value)) and str(err.value).startswith(f"{path}:5:35:")
