"""``taskmon plugins``: the installed plugins (detectors, features, action predictors), with load errors."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from taskmon.detectors import discovery
from taskmon.features import cache
from taskmon.registry import InstalledPlugin
from taskmon.tracking import predictor

#: --kind value -> (entry-point group, how a table row names the kind)
KINDS = {"detectors": (discovery.DETECTOR_GROUP, "detector"), "features": (cache.FEATURE_GROUP, "feature"),
         "action_predictors": (predictor.PREDICTOR_GROUP, "action_predictor")}


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("plugins", help="list installed plugins: detectors, features, action predictors",
                       description="List the plugins found in the entry-point groups 'taskmon.detectors', "
                       "'taskmon.features' and 'taskmon.action_predictors': name, version, package, kind, the "
                       "modalities and features they read, and why a plugin does not load. A plugin that does "
                       "not load is listed with its error and does not stop the others.")
    p.add_argument("--json", action="store_true",
                   help="print a JSON list of one kind's plugins (detectors unless --kind says otherwise; "
                        "--kind all: an object with one list per kind)")
    p.add_argument("--kind", choices=[*KINDS, "all"], default=None,
                   help="only this kind (default: all in the table, detectors with --json)")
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
        return [discovery.describe(entry) for entry in discovery.installed_detectors()]
    if kind == "features":
        return [feature_row(entry) for entry in cache.installed_features()]
    return [predictor_row(entry) for entry in predictor.installed_action_predictors()]


def run(args: argparse.Namespace) -> int:
    kinds = list(KINDS) if args.kind in (None, "all") else [args.kind]
    if args.json and args.kind is None:
        kinds = ["detectors"]
    by_kind = {kind: rows_of(kind) for kind in kinds}
    if args.json:
        print(json.dumps(by_kind if args.kind == "all" else by_kind[kinds[0]], indent=1))
    else:
        print(render_table(by_kind))
    broken = [r for rows in by_kind.values() for r in rows if r["error"]]
    if broken and not args.json:
        print(f"{len(broken)} plugin(s) do not load (see status); fix or uninstall them", file=sys.stderr)
    return 0


def render_table(by_kind: dict[str, list[dict[str, Any]]]) -> str:
    """One table, a ``kind`` column after the package; kinds without plugins say so below it."""
    headers = ("name", "version", "package", "kind", "modalities", "features", "status")
    table = [headers]
    for kind, rows in by_kind.items():
        for r in rows:
            table.append((r["name"], r["version"] or "-", r["package"] or "-", KINDS[kind][1],
                          ",".join(r["modalities"]) or "-", ",".join(r["features"]) or "-",
                          "ok" if not r["error"] else f"ERROR {r['error']}"))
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
