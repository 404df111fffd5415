"""Train the video classifier outside ``taskmon fit``, on one process or many under ``torchrun``.

    torchrun --nproc_per_node 2 -m taskmon_plugins.video.train \\
        --task tasks/armbench_pick_place.yaml --trials data/armbench --split train --out models/video

Every process loads the trials, trains on its shard (DistributedDataParallel,
gloo on CPU, nccl on GPUs) and takes the same early-stopping decisions;
process 0 writes the detector folder (detector.json + tensors.safetensors),
which ``taskmon monitor``/``eval`` load like any detector ``taskmon fit``
wrote. ``--toy N`` trains on N drawn toy trials instead (smoke tests).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m taskmon_plugins.video.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", help="task YAML or bundled task name (not needed with --toy)")
    parser.add_argument("--trials", help="dataset folder (native trials, split.json honoured with --split)")
    parser.add_argument("--split", action="append", help="split(s) of split.json to train on (repeatable)")
    parser.add_argument("--toy", type=int, default=0, help="train on this many drawn toy trials instead")
    parser.add_argument("--detector", help="instance name of the task's video_classifier detector to configure from")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key (VALUE parsed as YAML), e.g. --set epochs=1")
    parser.add_argument("--out", required=True, help="folder to write the trained detector to")
    parser.add_argument("--seed", type=int, default=None)
    return parser.parse_args(argv)


def _config(task: Any, name: str | None, overrides: Sequence[str]) -> dict[str, Any]:
    config: dict[str, Any] = {}
    specs = [s for s in task.detectors if s.type == "video_classifier" and (name is None or s.instance_name == name)]
    if specs:
        config.update(specs[0].config)
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set expects KEY=VALUE, got {item!r}")
        config[key] = yaml.safe_load(value)
    return config


def main(argv: Sequence[str] | None = None) -> int:
    from taskmon.errors import TaskmonError

    args = parse_args(argv)
    try:
        return _run(args)
    except TaskmonError as exc:
        print(f"video_classifier training: error: {exc}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    import torch.distributed as dist
    from taskmon_plugins.video.detector import VideoClassifierDetector
    from taskmon_plugins.video.training import distributed_context

    rank, world = distributed_context()
    if args.toy:
        from taskmon_plugins.video.toy import toy_dataset, toy_task

        task = toy_task()
        trials = toy_dataset(args.toy, seed=0)
    else:
        from taskmon.task.loading import load_task
        from taskmon.trial.layouts import load_trials

        if not args.task or not args.trials:
            raise SystemExit("--task and --trials are needed (or --toy N)")
        task = load_task(args.task)
        trials = []
        for split in args.split or [None]:
            trials.extend(load_trials(args.trials, split))
    config = _config(task, args.detector, args.set)
    if args.seed is not None:
        config["seed"] = args.seed
    detector = VideoClassifierDetector(task, config, instance_name=args.detector)
    detector.fit(trials)
    if rank == 0:
        out = detector.save(Path(args.out))
        result = detector.train_result
        print(json.dumps({"saved": str(out), "world_size": world, "trials": len(trials),
                          "epochs": len(result.train_loss) if result else 0,
                          "train_loss": result.train_loss if result else []}))
    if world > 1 and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
