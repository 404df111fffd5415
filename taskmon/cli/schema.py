"""``taskmon schema``: print the JSON Schema of task YAMLs (or of reports).

The task schema embeds the config schema of every installed detector and feature plugin: each item
of ``detectors`` is one of the plugins' shapes, chosen by its ``type`` (so an editor running the
yaml-language-server completes the keys of ``config:``), and ``features.<name>`` is that feature's
settings. taskmon/schemas/task.schema.json is this schema for the shipped plugins.
"""

from __future__ import annotations

import argparse
import copy
import json
from collections.abc import Mapping
from typing import Any

from taskmon.detectors.contract import Detector
from taskmon.detectors.discovery import installed_detectors
from taskmon.features.cache import Feature, feature_classes
from taskmon.task.model import TaskModel


def task_schema(detectors: Mapping[str, type[Detector]] | None = None,
                features: Mapping[str, type[Feature]] | None = None) -> dict:
    """The task YAML's JSON Schema with the plugins' config schemas (default: the installed plugins)."""
    if detectors is None:
        detectors = {d.name: d.detector_class for d in installed_detectors() if d.detector_class is not None}
    if features is None:
        features = feature_classes()
    schema = TaskModel.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "taskmon task model"
    defs: dict[str, Any] = schema.setdefault("$defs", {})

    def embed(model: Any) -> dict[str, str]:
        sub = model.model_json_schema()
        for name, definition in sub.pop("$defs", {}).items():
            if name in defs and defs[name] != definition:
                raise ValueError(f"two plugin config models define {name!r} differently")
            defs[name] = definition
        title = model.__name__
        if title in defs and defs[title] != sub:
            raise ValueError(f"two plugin config models are named {title!r}")
        defs[title] = sub
        return {"$ref": f"#/$defs/{title}"}

    spec = defs["DetectorSpec"]
    variants = []
    for name in sorted(detectors):
        variant = copy.deepcopy(spec)
        variant["title"] = f"DetectorSpec[{name}]"
        variant["properties"]["type"] = {**spec["properties"]["type"], "const": name}
        variant["properties"]["config"] = {**embed(detectors[name].config_model),
                                           "description": f"Settings of detector {name!r}."}
        variant["required"] = sorted(set(spec.get("required", [])) | {"type"})
        variants.append(variant)
    if variants:
        other = copy.deepcopy(spec)
        other["title"] = "DetectorSpec[other plugin]"
        other["properties"]["type"] = {**spec["properties"]["type"], "not": {"enum": sorted(detectors)}}
        defs["DetectorSpec"] = {"description": spec.get("description", ""), "oneOf": variants + [other]}
    if features:
        props = schema["properties"]["features"]
        props["properties"] = {name: {**embed(cls.config_model), "description": f"Settings of feature {name!r}."}
                               for name, cls in sorted(features.items())}
    return schema


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("schema", help="print the JSON Schema of task YAMLs",
                       description="Print the JSON Schema of task YAMLs (for editors; with the config settings of "
                       "the installed detector and feature plugins) or of report.json.")
    p.add_argument("--of", choices=["task", "report"], default="task", help="which schema (default: task)")
    p.add_argument("--out", help="write to this file instead of standard output")
    return p


def run(args: argparse.Namespace) -> int:
    if args.of == "report":
        from taskmon.report.model import Report  # built with the monitor

        schema = Report.model_json_schema()
    else:
        schema = task_schema()
    text = json.dumps(schema, indent=2)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    else:
        print(text)
    return 0
