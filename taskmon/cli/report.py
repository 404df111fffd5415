"""``taskmon report``: render a saved report again, as HTML and (with its trial) the annotated video.

A report written by the live node, on another machine or by an older
taskmon is rendered later with::

    taskmon report OUT/trial_3/report.json --trial data/trial_3 --out rendered/trial_3

Argument parsing and printing only; the work is
:func:`taskmon.pipeline.batch.rerender`. Without ``--trial`` the page is
made from the report alone (no key frames; a video beside the report is
copied along). Problems (a trial that is not the report's, a renderer
that failed) are warnings, and the command then exits 1.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from taskmon.pipeline.batch import rerender

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("report", help="render a saved report.json again (HTML, annotated video)",
                       description="Render a saved report (report.json, or the folder holding it) into OUT: "
                                   "report.html, and with --trial the annotated video and key frames from the "
                                   "trial's frames; OUT/report.json is written too.")
    p.add_argument("report", type=Path, metavar="REPORT.json", help="a report.json, or a folder holding one")
    p.add_argument("--trial", type=Path, default=None, metavar="DIR",
                   help="the trial the report was made from (frames for the video and the key frames)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder to render into")
    p.add_argument("--no-video", action="store_true", help="do not write the annotated video")
    return p


def run(args: argparse.Namespace) -> int:
    report, problems = rerender(args.report, args.out, args.trial, video=not args.no_video)
    print(f"{report.trial}: {report.verdict}" + (f" in '{report.failed_action}'" if report.failed_action else ""))
    print(f"report in {Path(args.out) / 'report.html'}")
    for problem in problems:
        log.warning(problem)
    return 1 if problems else 0
