"""``taskmon plugins``: the detector plugins installed, with versions, inputs and load errors."""

from __future__ import annotations

import argparse
import json
import sys

from taskmon.detectors.discovery import describe, installed_detectors


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("plugins", help="list installed detector plugins",
                       description="List the detector plugins found in the 'taskmon.detectors' entry-point group: "
                       "name, version, package, modalities and features they read, and why a plugin does not "
                       "load. A plugin that does not load is listed with its error and does not stop the others.")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    return p


def run(args: argparse.Namespace) -> int:
    rows = [describe(entry) for entry in installed_detectors()]
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(render_table(rows))
    broken = [r for r in rows if r["error"]]
    if broken and not args.json:
        print(f"{len(broken)} plugin(s) do not load (see status); fix or uninstall them", file=sys.stderr)
    return 0


def render_table(rows: list[dict]) -> str:
    if not rows:
        return "no detector plugins installed (entry-point group 'taskmon.detectors')"
    headers = ("name", "version", "package", "modalities", "features", "status")
    table = [headers]
    for r in rows:
        table.append((r["name"], r["version"] or "-", r["package"] or "-", ",".join(r["modalities"]) or "-",
                      ",".join(r["features"]) or "-", "ok" if not r["error"] else f"ERROR {r['error']}"))
    widths = [max(len(str(row[i])) for row in table[:]) for i in range(len(headers) - 1)]
    lines = []
    for row in table:
        cells = [str(c).ljust(w) for c, w in zip(row[:-1], widths)] + [str(row[-1])]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)
