"""``taskmon cache info`` and ``taskmon cache clear``: the feature cache on disk (:mod:`taskmon.features.disk`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from taskmon.features.disk import CACHE_DIR_ENV, CACHE_MAX_MB_ENV, DiskCache


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("cache", help="show or empty the feature cache on disk",
                       description="The shared features (optical flow, body projection, registration) fit and eval "
                                   "computed, kept on disk between runs and shared by every detector. Location: "
                                   f"--cache-dir, else ${CACHE_DIR_ENV}, else the user's cache folder; size bound: "
                                   f"${CACHE_MAX_MB_ENV} (MB, default 10240), least recently used entries go first.")
    p.add_argument("action", choices=("info", "clear"), help="info: where it is and how big; clear: delete it")
    p.add_argument("--cache-dir", type=Path, default=None, metavar="DIR", help="the cache folder (default: as above)")
    return p


def _mb(n: int) -> str:
    return f"{n / (1024 * 1024):.1f} MB"


def run(args: argparse.Namespace) -> int:
    cache = DiskCache(args.cache_dir)
    if args.action == "clear":
        removed = cache.clear()
        print(f"removed {removed} entr{'y' if removed == 1 else 'ies'} from {cache.root}")
        return 0
    info = cache.info()
    print(f"location  {info.location}")
    print(f"entries   {info.entries}")
    print(f"size      {_mb(info.bytes)} of {_mb(info.max_bytes)}")
    return 0
