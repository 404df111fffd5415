"""``taskmon plugins``: the installed plugins (detectors, features, action predictors), with load errors.

``taskmon plugins --config NAME`` prints the settings of one detector's (or feature's) ``config``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from taskmon.detectors import discovery
from taskmon.detectors.discovery import config_schema, config_table, optional_modalities
from taskmon.errors import PluginError
from taskmon.features import cache
from taskmon.features.cache import Feature
from taskmon.registry import InstalledPlugin
from taskmon.tracking import predictor

#: --kind value -> (entry-point group, how a table row names the kind)
KINDS = {"detectors": (discovery.DETECTOR_GROUP, "detector"), "features": (cache.FEATURE_GROUP, "feature"),
         "action_predictors": (predictor.PREDICTOR_GROUP, "action_predictor")}


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("plugins", help="list installed plugins: detectors, features, action predictors",
                       description="List the plugins found in the entry-point groups 'taskmon.detectors', "
                       "'taskmon.features' and 'taskmon.action_predictors': name, version, package, kind, the "
                       "modalities they need (and those they use when present: 'optional'), the features they "
                       "read, and why a plugin does not load. A plugin that does not load is listed with its error "
                       "and does not stop the others. With --config NAME, print the settings of that detector's "
                       "(or feature's) config: in the task YAML.")
    p.add_argument("--json", action="store_true",
                   help="print a JSON list of one kind's plugins (detectors unless --kind says otherwise; "
                        "--kind all: an object with one list per kind)")
    p.add_argument("--kind", choices=[*KINDS, "all"], default=None,
                   help="only this kind (default: all in the table, detectors with --json)")
    p.add_argument("--config", metavar="NAME",
                   help="print the config settings of this detector (or feature); with --json its JSON Schema")
    return p


def feature_row(entry: InstalledPlugin) -> dict[str, Any]:
    """A feature as a row of the same shape as a detector's (``features``: the features it requires)."""
    cls = entry.plugin_class
    return {"name": entry.name, "version": entry.version, "package": entry.package, "modalities": [],
            "features": list(getattr(cls, "requires", ())) if cls else [], "error": entry.error}


def predictor_row(entry: InstalledPlugin) -> dict[str, Any]:
    return {"name": entry.name, "version": entry.version, "package": entry.package, "modalities": [],
            "features": [], "error": entry.error}


def rows_of(kind: str) -> list[dict[str, Any]]:
    """``taskmon plugins --json --kind KIND``'s rows: name, version, package, modalities, features, error.

    The listings are looked up on their modules at each call (tests replace them there).
    """
    if kind == "detectors":
        return [{**discovery.describe(entry), "optional_modalities": optional_modalities(entry)}
                for entry in discovery.installed_detectors()]
    if kind == "features":
        return [feature_row(entry) for entry in cache.installed_features()]
    return [predictor_row(entry) for entry in predictor.installed_action_predictors()]


def run(args: argparse.Namespace) -> int:
    if args.config:
        return _print_config(args.config, args.json)
    kinds = list(KINDS) if args.kind in (None, "all") else [args.kind]
    if args.json and args.kind is None:
        kinds = ["detectors"]
    by_kind = {kind: rows_of(kind) for kind in kinds}
    if args.json:  # the JSON rows keep their documented keys; optional modalities show in the table
        plain = {k: [{key: v for key, v in r.items() if key != "optional_modalities"} for r in rows]
                 for k, rows in by_kind.items()}
        print(json.dumps(plain if args.kind == "all" else plain[kinds[0]], indent=1))
    else:
        print(render_table(by_kind))
    broken = [r for rows in by_kind.values() for r in rows if r["error"]]
    if broken and not args.json:
        print(f"{len(broken)} plugin(s) do not load (see status); fix or uninstall them", file=sys.stderr)
    return 0


def render_table(by_kind: dict[str, list[dict[str, Any]]]) -> str:
    """One table, a ``kind`` column after the package; kinds without plugins say so below it."""
    headers = ("name", "version", "package", "kind", "modalities", "optional", "features", "status")
    table = [headers]
    for kind, rows in by_kind.items():
        for r in rows:
            table.append((r["name"], r["version"] or "-", r["package"] or "-", KINDS[kind][1],
                          ",".join(r["modalities"]) or "-", ",".join(r.get("optional_modalities") or []) or "-",
                          ",".join(r["features"]) or "-", "ok" if not r["error"] else f"ERROR {r['error']}"))
    empty = [f"no {kind.replace('_', ' ')} installed (entry-point group '{KINDS[kind][0]}')"
             for kind, rows in by_kind.items() if not rows]
    if len(table) == 1:
        return "\n".join(empty)
    widths = [max(len(str(row[i])) for row in table) for i in range(len(headers) - 1)]
    lines = []
    for row in table:
        cells = [str(c).ljust(w) for c, w in zip(row[:-1], widths)] + [str(row[-1])]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines + empty)


def _plugin_class(name: str) -> Any:
    detectors = {d.name: d for d in discovery.installed_detectors()}
    if name in detectors:
        entry = detectors[name]
        if entry.plugin_class is None:
            raise PluginError(f"detector plugin {name!r} ({entry.target}) does not load: {entry.error}")
        return entry.plugin_class
    features: dict[str, type[Feature]] = cache.feature_classes()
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
