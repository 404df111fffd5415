"""The runtime monitor: observations, action tracking, fusion, reports.

``Monitor`` and ``monitor_trial`` are imported lazily: the detector contract
imports :mod:`taskmon.monitor.observation`, and the monitor imports the
contract.
"""

from __future__ import annotations

from typing import Any

_LAZY = {
    "Monitor": "taskmon.monitor.monitor",
    "FrameVerdict": "taskmon.monitor.monitor",
    "monitor_trial": "taskmon.monitor.offline",
    "FusionConfig": "taskmon.monitor.fusion",
    "fuse": "taskmon.monitor.fusion",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'taskmon.monitor' has no attribute {name!r}")
