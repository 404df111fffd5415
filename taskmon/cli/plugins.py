"""``taskmon plugins``: the detector plugins installed, with versions, inputs and load errors.

``taskmon plugins --config NAME`` prints the settings of one detector's (or feature's) ``config``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from taskmon.detectors.discovery import (
    config_schema,
    config_table,
    describe,
    installed_detectors,
    optional_modalities,
)
from taskmon.errors import PluginError
from taskmon.features.cache import Feature, feature_classes


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("plugins", help="list installed detector plugins",
                       description="List the detector plugins found in the 'taskmon.detectors' entry-point group: "
                       "name, version, package, the modalities they need and those they use when present, the "
                       "features they read, and why a plugin does not load. A plugin that does not load is listed "
                       "with its error and does not stop the others. With --config NAME, print the settings of "
                       "that detector's (or feature's) config: in the task YAML.")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table (with --config: JSON Schema)")
    p.add_argument("--config", metavar="NAME", help="print the config settings of this detector (or feature)")
    return p


def run(args: argparse.Namespace) -> int:
    if args.config:
        return _print_config(args.config, args.json)
    entries = installed_detectors()
    rows = [describe(entry) for entry in entries]
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(render_table([{**row, "optional_modalities": optional_modalities(entry)}
                            for row, entry in zip(rows, entries)]))
    broken = [r for r in rows if r["error"]]
    if broken and not args.json:
        print(f"{len(broken)} plugin(s) do not load (see status); fix or uninstall them", file=sys.stderr)
    return 0


def _plugin_class(name: str) -> Any:
    detectors = {d.name: d for d in installed_detectors()}
    if name in detectors:
        entry = detectors[name]
        if entry.detector_class is None:
            raise PluginError(f"detector plugin {name!r} ({entry.target}) does not load: {entry.error}")
        return entry.detector_class
    features: dict[str, type[Feature]] = feature_classes()
    if name in features:
        return features[name]
    raise PluginError(f"no detector or feature plugin named {name!r} is installed (detectors: "
                      f"{', '.join(sorted(detectors)) or 'none'}; features: {', '.join(sorted(features)) or 'none'})")


def _print_config(name: str, as_json: bool) -> int:
    cls = _plugin_class(name)
    if as_json:
        print(json.dumps(config_schema(cls), indent=1))
        return 0
    rows = config_table(cls)
    kind = "feature" if isinstance(cls, type) and issubclass(cls, Feature) else "detector"
    if not rows:
        print(f"{kind} {name!r} has no settings")
        return 0
    print(f"settings of {kind} {name!r} (config: in the task YAML)")
    print(render_config_table(rows))
    return 0


def render_config_table(rows: list[dict[str, Any]]) -> str:
    headers = ("setting", "type", "default", "description")
    table = [headers] + [(r["setting"], r["type"], json.dumps(r["default"]), r["description"]) for r in rows]
    widths = [max(len(str(row[i])) for row in table) for i in range(len(headers) - 1)]
    return "\n".join("  ".join([str(c).ljust(w) for c, w in zip(row[:-1], widths)] + [str(row[-1])]).rstrip()
                     for row in table)


def render_table(rows: list[dict]) -> str:
    if not rows:
        return "no detector plugins installed (entry-point group 'taskmon.detectors')"
    headers = ("name", "version", "package", "modalities", "optional", "features", "status")
    table = [headers]
    for r in rows:
        table.append((r["name"], r["version"] or "-", r["package"] or "-", ",".join(r["modalities"]) or "-",
                      ",".join(r.get("optional_modalities") or []) or "-",
                      ",".join(r["features"]) or "-", "ok" if not r["error"] else f"ERROR {r['error']}"))
    widths = [max(len(str(row[i])) for row in table[:]) for i in range(len(headers) - 1)]
    lines = []
    for row in table:
        cells = [str(c).ljust(w) for c, w in zip(row[:-1], widths)] + [str(row[-1])]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)
