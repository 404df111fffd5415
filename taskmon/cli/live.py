"""``taskmon live --task T --models M --topics MAPPING.yaml --out DIR``: monitor a robot over ROS 2 (DDS).

Argument parsing and signals only; the node is :class:`taskmon.ros2.live.LiveNode`.
SIGINT / SIGTERM stop it after writing the open execution's report.
"""

from __future__ import annotations

import argparse
import logging
import signal
from pathlib import Path

from taskmon.detectors.discovery import require_valid_configs
from taskmon.errors import TaskmonError
from taskmon.monitor.monitor import DEFAULT_MAX_DETECTOR_MS, DEFAULT_STALE_AFTER_S

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("live", help="monitor a running robot over ROS 2 topics (DDS) and publish verdicts",
                       description="Subscribe to the topics of a topic mapping (the import-bag format) over DDS, "
                       "monitor each task execution, publish /taskmon/diagnostics (DiagnosticArray) and "
                       "/taskmon/verdict (String, JSON) and write OUT/execution_NNNN/report.json and report.html. "
                       "Needs the 'ros2' extra (cyclonedds). Stop with Ctrl-C or SIGTERM: the open execution's "
                       "report is written first.")
    p.add_argument("--task", required=True, help="task YAML file or bundled task name")
    p.add_argument("--models", required=True, type=Path, metavar="MODELS_DIR", help="written by `taskmon fit`")
    p.add_argument("--topics", required=True, metavar="MAPPING",
                   help="topic mapping YAML, or a bundled one (taskmon_trial, taskmon_trial_sensors)")
    p.add_argument("--out", required=True, type=Path, metavar="OUT", help="folder for the execution reports")
    p.add_argument("--detectors", default=None, metavar="A,B", help="only these fitted detectors")
    p.add_argument("--domain", type=int, default=None, help="DDS domain id (default: ROS_DOMAIN_ID, else 0)")
    p.add_argument("--stale-after", type=float, default=DEFAULT_STALE_AFTER_S, metavar="SECONDS",
                   help="a reading older than this makes a frame stale, and a topic silent this long is reported "
                        f"(default {DEFAULT_STALE_AFTER_S:g})")
    p.add_argument("--sync-wait", type=float, default=0.1, metavar="SECONDS",
                   help="longest wait of a frame for the other topics' readings (default 0.1)")
    p.add_argument("--queue", type=int, default=32, metavar="FRAMES",
                   help="frames queued for the monitor; past it the oldest are dropped and counted (default 32)")
    p.add_argument("--reliable", action="store_true",
                   help="reliable subscriptions (default best effort, which also hears best-effort publishers "
                        "such as cameras)")
    p.add_argument("--max-detector-ms", type=float, default=DEFAULT_MAX_DETECTOR_MS,
                   help=f"per-frame time budget of a detector (0: none; default {DEFAULT_MAX_DETECTOR_MS:g})")
    p.add_argument("--no-html", action="store_true", help="do not write report.html")
    return p


def run(args: argparse.Namespace) -> int:
    from taskmon.pipeline.models import load_models
    from taskmon.ros2.dds import require_cyclonedds
    from taskmon.task import load_task
    from taskmon.trial.mapping import load_mapping

    require_cyclonedds()
    if args.queue < 1:
        raise TaskmonError(f"--queue: expected at least 1 frame, got {args.queue}")
    if not args.stale_after > 0 or not args.sync_wait >= 0:
        raise TaskmonError("--stale-after must be positive and --sync-wait not negative")
    task = load_task(args.task)
    require_valid_configs(task)
    mapping = load_mapping(args.topics)
    only = [n.strip() for n in args.detectors.split(",") if n.strip()] if args.detectors else None
    models = load_models(args.models, task, only=only)
    if not models.detectors:
        raise TaskmonError(f"{args.models}: no fitted detectors to run")
    from taskmon.ros2.live import LiveNode

    node = LiveNode(task, models, mapping, args.out, domain=args.domain, stale_after_s=args.stale_after,
                    sync_wait_s=args.sync_wait, queue=args.queue, reliable=args.reliable, html=not args.no_html,
                    max_detector_ms=args.max_detector_ms or None)
    previous = {sig: signal.signal(sig, lambda *_: node.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
    log.info("live: task %s, %d topics (%s), domain %d; Ctrl-C to stop", task.task, len(node.types),
             ", ".join(node.types), node.participant.domain)
    try:
        reports = node.spin()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(f"live: {node.summary()}")
    for path in reports:
        print(f"  {path}")
    return 0
