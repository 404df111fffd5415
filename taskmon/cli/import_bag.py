"""``taskmon import-bag BAG --mapping MAPPING.yaml --out TRIAL_DIR``: a ROS bag to a native trial."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from taskmon.atomic import output_lock, refuse_non_empty
from taskmon.trial.bags import import_bag, load_mapping
from taskmon.trial.native import write_trial


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("import-bag", help="convert a ROS 1 or ROS 2 bag into a native trial folder",
                       description="Convert a ROS 1 (.bag) or ROS 2 (folder, .db3, .mcap) bag into a native trial, "
                       "guided by a topic mapping YAML. Needs the 'bags' extra (rosbags).")
    p.add_argument("bag", metavar="BAG", help="the bag file (ROS 1) or bag folder (ROS 2)")
    p.add_argument("--mapping", required=True, metavar="MAPPING",
                   help="mapping YAML, or a bundled mapping name (birl_baxter)")
    p.add_argument("--out", required=True, metavar="TRIAL_DIR",
                   help="trial folder to write; an existing non-empty folder is refused unless --force")
    p.add_argument("--force", action="store_true",
                   help="replace an existing TRIAL_DIR whole (no file of the old trial remains)")
    p.add_argument("--outcome", type=int, default=None, metavar="INT",
                   help="write labels/<trial>.json with this outcome (0 nominal, else a failure mode's class_id); "
                   "a bag does not know whether its trial failed")
    p.add_argument("--task", default=None, help="task name for task_info.json (default: the mapping's task)")
    return p


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    with output_lock(out, f"taskmon import-bag {args.bag}"):
        refuse_non_empty(out, args.force)  # before the bag is read, which may take long
        mapping = load_mapping(args.mapping)
        result = import_bag(args.bag, mapping, outcome=args.outcome, task=args.task)
        trial = result.trial
        trial.name = out.name
        source = json.dumps({"bag": str(Path(args.bag).resolve()), "mapping": str(args.mapping),
                             "time_origin": result.time_origin, "topics": result.topics, "notes": result.notes},
                            indent=1)
        write_trial(trial, out, replace=args.force, extra_files={"source.json": source})
    rate = f"{trial.fps:.1f} Hz" if trial.n_frames > 1 else "one frame"
    video = "with video" if trial.has_video else "without video"
    print(f"{out}: {trial.n_frames} frames at {rate} over {trial.duration:.1f} s, {video}; "
          f"streams: {', '.join(trial.streams) or 'none'}")
    for note in result.notes:
        print(f"  note: {note}")
    return 0
