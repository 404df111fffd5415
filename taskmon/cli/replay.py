"""``taskmon replay TRIAL_OR_BAG --topics MAPPING.yaml``: publish a recorded trial on ROS 2 topics (DDS).

Argument parsing and signals only; the publisher is :class:`taskmon.ros2.replay.Replayer`.
"""

from __future__ import annotations

import argparse
import signal
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("replay", help="publish a recorded trial or bag on ROS 2 topics (DDS), at recorded speed",
                       description="Publish a trial (video, joints, wrench, gripper, action id, object boxes, camera "
                       "pose) on the topics of a topic mapping, at its recorded speed, so `taskmon live` can be "
                       "tried without a robot. A bag is read with --bag-mapping first. Needs the 'ros2' extra "
                       "(cyclonedds).")
    p.add_argument("source", metavar="TRIAL_OR_BAG", type=Path, help="a trial folder, or a bag with --bag-mapping")
    p.add_argument("--topics", required=True, metavar="MAPPING",
                   help="topic mapping to publish on (bundled: taskmon_trial, taskmon_trial_sensors)")
    p.add_argument("--bag-mapping", default=None, metavar="MAPPING",
                   help="with a bag: the mapping that reads it (as for import-bag, e.g. birl_baxter)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1.0: recorded speed)")
    p.add_argument("--loop", action="store_true", help="start again at the end, until stopped")
    p.add_argument("--domain", type=int, default=None, help="DDS domain id (default: ROS_DOMAIN_ID, else 0)")
    p.add_argument("--wait", type=float, default=10.0, metavar="SECONDS",
                   help="wait this long for subscribers before publishing (default 10)")
    return p


def run(args: argparse.Namespace) -> int:
    from taskmon.ros2.dds import require_cyclonedds
    from taskmon.ros2.replay import Replayer, load_source
    from taskmon.trial.mapping import load_mapping

    require_cyclonedds()
    mapping = load_mapping(args.topics)
    trial = load_source(args.source, args.bag_mapping)
    replayer = Replayer(trial, mapping, domain=args.domain, rate=args.rate, loop=args.loop, wait_s=args.wait)
    previous = {sig: signal.signal(sig, lambda *_: replayer.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        sent = replayer.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(f"replay: {trial.name}: {sent} messages on {len(replayer.writers)} topics "
          f"({trial.n_frames} frames, {trial.duration:.1f} s at rate {args.rate:g})")
    return 0
