"""Flags every batch command shares: where per-trial work runs and where the feature cache is."""

from __future__ import annotations

import argparse
from pathlib import Path

from taskmon.features.disk import CACHE_DIR_ENV
from taskmon.pipeline.engine import ENGINES, Engine, engine_from


def add_batch_options(p: argparse.ArgumentParser, cache: bool = True) -> None:
    """``--workers``, ``--engine``, ``--address`` (and ``--cache-dir`` / ``--no-cache``)."""
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes for the per-trial work (default: the machine's cores; 1: no workers)")
    p.add_argument("--engine", choices=ENGINES, default="local",
                   help="local: a process pool on this machine (default); ray: a Ray cluster "
                        "(pip install 'taskmon[ray]'; see docs/scale.md)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="with --engine ray: the cluster to join (default: start a local Ray instance)")
    if cache:
        p.add_argument("--cache-dir", type=Path, default=None, metavar="DIR",
                       help=f"feature cache folder (default: ${CACHE_DIR_ENV}, else the user's cache folder, "
                            f"~/.cache/taskmon); `taskmon cache info` shows it")
        p.add_argument("--no-cache", action="store_true", help="do not read or write the feature cache")


def engine_of(args: argparse.Namespace) -> Engine:
    return engine_from(args.engine, args.workers, args.address)


def cache_of(args: argparse.Namespace) -> Path | bool | None:
    """What ``open_cache`` takes: False for --no-cache, the --cache-dir, or None (the default location)."""
    if getattr(args, "no_cache", False):
        return False
    return getattr(args, "cache_dir", None)
