"""``taskmon simulate``: write simulated trials with injected failures and exact ground truth."""

from __future__ import annotations

import argparse
import json
import logging

from taskmon.errors import TaskmonError

log = logging.getLogger(__name__)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"image size {text} is too small (at least 16x16)")
    return w, h


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "simulate", help="simulate trials of a task with injected failures",
        description="Simulate N executions of a task (bookshelf_place, handover_r2h, handover_h2r, "
                    "armbench_pick_place with the bundled mobile manipulator; tabletop_bin_place with the bundled "
                    "fixed arm and its tripod camera), writing native trial folders with video, joints, "
                    "wrench, gripper, camera poses, actions, object boxes and labels (outcome and anomalous frame "
                    "ranges), plus split.json (train/val: nominal only; test: nominal and failures). "
                    "The same seed gives the same output.")
    p.add_argument("--task", required=True, help="task YAML file or bundled task name")
    p.add_argument("--trials", type=int, required=True, metavar="N", help="number of trials")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder; an existing non-empty folder is refused unless --force")
    p.add_argument("--force", action="store_true", help="replace an existing DIR whole (no old file remains)")
    p.add_argument("--failure-rate", type=float, default=0.5, metavar="R",
                   help="fraction of trials with a failure, the failure modes taking turns (default 0.5)")
    p.add_argument("--size", type=_size, default=None, metavar="WxH",
                   help="image size (default: the task camera's, 320x240 for the bundled tasks)")
    p.add_argument("--fps", type=float, default=None, metavar="F", help="video frame rate (default: the camera's, 30)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: 2, or 1 on a single core)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def run(args: argparse.Namespace) -> int:
    from taskmon.simulator import simulate_dataset

    if args.fps is not None and args.fps <= 0:
        raise TaskmonError(f"--fps must be positive, got {args.fps}")
    log.debug("simulating %d trials of %s (seed %d, failure rate %g, size %s, fps %s, workers %s) into %s",
              args.trials, args.task, args.seed, args.failure_rate, args.size or "the camera's",
              args.fps or "the camera's", args.workers or "default", args.out)
    summary = simulate_dataset(args.task, args.trials, args.seed, args.out, failure_rate=args.failure_rate,
                               size=args.size, fps=args.fps, workers=args.workers,
                               progress=not args.json and getattr(args, "verbosity", 0) >= 0, force=args.force)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        outcomes = ", ".join(f"{k}: {v}" for k, v in sorted(summary["outcomes"].items()))
        split = ", ".join(f"{k} {v}" for k, v in summary["split"].items())
        print(f"wrote {summary['trials']} trials ({summary['frames']} frames) to {summary['out']}")
        print(f"  outcomes: {outcomes}")
        print(f"  split.json: {split}")
    return 0
