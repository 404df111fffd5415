"""Find detector plugins through the ``taskmon.detectors`` entry-point group.

Core never imports a plugin by name: the shipped plugins are found exactly
as a third-party one is. A plugin that fails to import is reported, with
its error, instead of breaking the others (:mod:`taskmon.registry`, the
same for features and action predictors).
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib.metadata import entry_points
from typing import Any

from taskmon.detectors.contract import Detector
from taskmon.errors import PluginError
from taskmon.registry import InstalledPlugin, load_plugins, plugin_class
from taskmon.task.model import DetectorSpec, TaskModel

DETECTOR_GROUP = "taskmon.detectors"


class InstalledDetector(InstalledPlugin):
    """An entry point of ``taskmon.detectors`` (:class:`~taskmon.registry.InstalledPlugin`)."""

    @property
    def detector_class(self) -> type[Detector] | None:
        """The same as ``plugin_class`` (the name ``taskmon fit`` reads)."""
        return self.plugin_class


def installed_detectors() -> list[InstalledDetector]:
    """Every entry point in the group, loaded (or with the reason it does not load)."""
    return [InstalledDetector(p.name, p.target, p.distribution, p.distribution_version, p.plugin_class, p.error)
            for p in load_plugins(entry_points(group=DETECTOR_GROUP), Detector)]


def detector_class(name: str, extra: Mapping[str, type[Detector]] | None = None) -> type[Detector]:
    """The detector class registered under ``name``."""
    return plugin_class(installed_detectors(), name, "detector plugin", extra)


def build_detector(task: TaskModel, spec: DetectorSpec,
                   extra: Mapping[str, type[Detector]] | None = None) -> Detector:
    cls = detector_class(spec.type, extra)
    try:
        return cls(task, spec.config, instance_name=spec.instance_name)
    except (TypeError, ValueError, KeyError) as exc:
        raise PluginError(f"detector {spec.instance_name!r} ({spec.type}): bad config {spec.config!r}: {exc}") from None


def build_detectors(task: TaskModel, extra: Mapping[str, type[Detector]] | None = None,
                    only: list[str] | None = None) -> list[Detector]:
    """Instantiate the task's configured detectors (optionally only some of them, by instance name)."""
    specs = [s for s in task.detectors if only is None or s.instance_name in only]
    return [build_detector(task, s, extra) for s in specs]


def describe(entry: InstalledPlugin) -> dict[str, Any]:
    """The row of ``taskmon plugins --json`` for one detector."""
    cls = entry.plugin_class
    return {
        "name": entry.name,
        "version": entry.version,
        "package": entry.package,
        "modalities": list(cls.modalities) if cls else [],
        "features": list(cls.features) if cls else [],
        "error": entry.error,
    }
