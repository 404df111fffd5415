"""The :class:`Layout` of a recording on disk, and the registry of layouts taskmon can read.

Each loader of another dataset layout (:mod:`taskmon.trial.loaders`)
declares a :class:`Layout` and registers it here; :mod:`taskmon.trial.layouts`
finds and loads trials through the registry. This module sits below both,
so neither imports the other in a circle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from taskmon.trial.native import is_native_trial, read_trial
from taskmon.trial.trial import Trial


@dataclass(frozen=True)
class Layout:
    name: str
    recognise: Callable[[Path], bool]
    load: Callable[[Path], Trial]


LAYOUTS: list[Layout] = [Layout("native", is_native_trial, read_trial)]


def register_layout(layout: Layout) -> None:
    """Add a layout (third-party loaders call this too); the native one is always tried first."""
    if all(existing.name != layout.name for existing in LAYOUTS):
        LAYOUTS.append(layout)
