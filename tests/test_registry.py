"""One registry behaviour: detectors, features and action predictors report a broken plugin the same way."""

from __future__ import annotations

import json
from importlib.metadata import EntryPoint, entry_points

import pytest

import taskmon.detectors.discovery as discovery
import taskmon.features.cache as cache
import taskmon.tracking.predictor as predictor
from taskmon.cli import main
from taskmon.errors import PluginError
from taskmon.task.loading import load_task

#: (module whose entry_points is patched, group, listing function, lookup by name, a plugin that loads)
KINDS = {
    "detectors": (discovery, discovery.DETECTOR_GROUP, discovery.installed_detectors, discovery.detector_class,
                  "expectations", "Detector"),
    "features": (cache, cache.FEATURE_GROUP, cache.installed_features, cache.feature_class, "flow", "Feature"),
    "action_predictors": (predictor, predictor.PREDICTOR_GROUP, predictor.installed_action_predictors,
                          predictor.action_predictor_class, "segmentation", "ActionPredictor"),
}


def _with_broken(monkeypatch, module, group: str) -> None:
    real = list(entry_points(group=group))
    broken = EntryPoint(name="broken", value="no_such_module_xyz:Plugin", group=group)
    wrong = EntryPoint(name="wrong", value="json:dumps", group=group)
    monkeypatch.setattr(module, "entry_points", lambda group: real + [broken, wrong])


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_broken_plugin_of_each_kind_is_listed_with_its_reason_and_the_others_load(monkeypatch, kind):
    module, group, installed, lookup, good, base = KINDS[kind]
    _with_broken(monkeypatch, module, group)
    entries = {e.name: e for e in installed()}
    assert entries["broken"].plugin_class is None
    assert entries["broken"].error == "ModuleNotFoundError: No module named 'no_such_module_xyz'"
    assert entries["wrong"].plugin_class is None
    assert entries["wrong"].error == f"TypeError: json:dumps is not a taskmon {base} subclass"
    assert entries[good].error is None and entries[good].plugin_class is lookup(good)
    with pytest.raises(PluginError, match="'broken' \\(no_such_module_xyz:Plugin\\) does not load: "
                                          "ModuleNotFoundError"):
        lookup("broken")
    with pytest.raises(PluginError, match="is not a taskmon"):
        lookup("wrong")
    with pytest.raises(PluginError, match="named 'nope' is installed \\(installed: .*broken"):
        lookup("nope")


def test_the_feature_cache_says_why_a_feature_does_not_load(monkeypatch):
    _with_broken(monkeypatch, cache, cache.FEATURE_GROUP)
    task = load_task("bookshelf_place")
    with pytest.raises(PluginError, match="feature 'broken' .* does not load: ModuleNotFoundError"):
        cache.FeatureCache(task, ["broken"])
    assert "broken" not in cache.feature_classes()
    assert cache.FeatureCache(task, ["flow"]).names == ["flow"]
    with pytest.raises(PluginError, match="unknown feature 'nope'"):  # explicit classes: the old message
        cache.FeatureCache(task, ["nope"], classes={"flow": cache.feature_class("flow")})


def test_loading_a_models_folder_names_the_broken_predictor(monkeypatch, tmp_path):
    _with_broken(monkeypatch, predictor, predictor.PREDICTOR_GROUP)
    with pytest.raises(PluginError, match="action predictor 'broken' .* does not load"):
        predictor.load_action_predictor(tmp_path, {"type": "broken", "dir": "p"}, load_task("bookshelf_place"))


def test_taskmon_plugins_lists_every_kind_with_the_broken_ones(monkeypatch, capsys):
    for module, group, *_ in KINDS.values():
        _with_broken(monkeypatch, module, group)
    assert main(["plugins"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].split() == ["name", "version", "package", "kind", "modalities", "optional", "features", "status"]
    start = lines[0].index("kind")  # the table's kind column
    broken = sorted(line[start:].split()[0] for line in lines if line.startswith("broken "))
    assert broken == ["action_predictor", "detector", "feature"]
    assert all("ERROR ModuleNotFoundError: No module named 'no_such_module_xyz'" in line
               for line in lines if line.startswith("broken "))
    assert sum("ERROR TypeError: json:dumps is not a taskmon" in line for line in lines) == 3
    assert any(line.startswith("flow ") and line.endswith("ok") for line in lines)
    assert "6 plugin(s) do not load" in captured.err

    assert main(["plugins", "--json", "--kind", "all"]) == 0
    by_kind = json.loads(capsys.readouterr().out)
    assert set(by_kind) == {"detectors", "features", "action_predictors"}
    for rows in by_kind.values():
        errors = {r["name"]: r["error"] for r in rows}
        assert "ModuleNotFoundError" in errors["broken"] and "subclass" in errors["wrong"]
        assert all(set(r) == {"name", "version", "package", "modalities", "features", "error"} for r in rows)
    features = {r["name"]: r for r in by_kind["features"]}
    assert features["registration"]["features"] == ["flow", "body"]  # what it requires

    assert main(["plugins", "--json", "--kind", "features"]) == 0
    assert {r["name"] for r in json.loads(capsys.readouterr().out)} == set(features)
