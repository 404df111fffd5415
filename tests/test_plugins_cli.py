"""``taskmon plugins`` lists installed detectors; the third-party example satisfies the contract."""

from __future__ import annotations

import importlib.util
import json
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

import taskmon.detectors.discovery as discovery
from taskmon.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "third_party_plugin"


def test_lists_the_shipped_expectations_plugin(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    line = next(row for row in out.splitlines() if row.startswith("expectations "))
    assert " 1 " in line and "taskmon 0.1" in line and line.endswith("ok")
    assert out.splitlines()[0].split()[:3] == ["name", "version", "package"]


def test_json_output(capsys):
    assert main(["plugins", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["expectations"]["version"] == "1"
    assert rows["expectations"]["error"] is None
    assert "wrench" in rows["expectations"]["modalities"]
    assert set(rows["expectations"]) == {"name", "version", "package", "modalities", "features", "error"}


def test_a_broken_plugin_is_listed_with_its_error_and_the_others_still_load(monkeypatch, capsys):
    real = list(entry_points(group=discovery.DETECTOR_GROUP))
    broken = EntryPoint(name="broken", value="no_such_module_xyz:Detector", group=discovery.DETECTOR_GROUP)
    not_a_detector = EntryPoint(name="wrong", value="json:dumps", group=discovery.DETECTOR_GROUP)
    monkeypatch.setattr(discovery, "entry_points", lambda group: real + [broken, not_a_detector])
    assert main(["plugins", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert "ModuleNotFoundError" in rows["broken"]["error"]
    assert "not a taskmon Detector" in rows["wrong"]["error"]
    assert rows["expectations"]["error"] is None
    assert main(["plugins"]) == 0
    captured = capsys.readouterr()
    assert "ERROR ModuleNotFoundError" in captured.out and "do not load" in captured.err


def test_third_party_example_satisfies_the_contract():
    spec = importlib.util.spec_from_file_location("example_contract_test", EXAMPLE / "test_force_zscore.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.test_contract()
