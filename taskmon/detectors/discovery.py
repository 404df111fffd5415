"""Find detector plugins through the ``taskmon.detectors`` entry-point group.

Core never imports a plugin by name: the shipped plugins are found exactly
as a third-party one is. A plugin that fails to import is reported, with
its error, instead of breaking the others.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

from taskmon.detectors.contract import Detector
from taskmon.errors import ConfigError, PluginError, Problem, TaskModelError
from taskmon.features.cache import Feature, feature_classes
from taskmon.features.config import config_issues, config_rows
from taskmon.task.loading import field_problem
from taskmon.task.model import DetectorSpec, TaskModel

DETECTOR_GROUP = "taskmon.detectors"


@dataclass(frozen=True)
class InstalledDetector:
    name: str
    target: str  # module:attribute
    distribution: str | None
    distribution_version: str | None
    detector_class: type[Detector] | None
    error: str | None = None

    @property
    def version(self) -> str | None:
        return None if self.detector_class is None else self.detector_class.version


def installed_detectors() -> list[InstalledDetector]:
    """Every entry point in the group, loaded (or with the reason it does not load)."""
    found = []
    for ep in sorted(entry_points(group=DETECTOR_GROUP), key=lambda e: e.name):
        dist = getattr(ep, "dist", None)
        try:
            cls = ep.load()
            if not (isinstance(cls, type) and issubclass(cls, Detector)):
                raise TypeError(f"{ep.value} is not a taskmon Detector subclass")
            found.append(InstalledDetector(ep.name, ep.value, dist.name if dist else None,
                                           dist.version if dist else None, cls))
        except Exception as exc:  # noqa: BLE001 - report, do not crash
            found.append(InstalledDetector(ep.name, ep.value, dist.name if dist else None,
                                           dist.version if dist else None, None, f"{type(exc).__name__}: {exc}"))
    return found


def detector_class(name: str, extra: Mapping[str, type[Detector]] | None = None) -> type[Detector]:
    """The detector class registered under ``name``."""
    if extra and name in extra:
        return extra[name]
    installed = {d.name: d for d in installed_detectors()}
    if name not in installed:
        known = ", ".join(sorted(installed)) or "none"
        raise PluginError(f"no detector plugin named {name!r} is installed (installed: {known})")
    entry = installed[name]
    if entry.detector_class is None:
        raise PluginError(f"detector plugin {name!r} ({entry.target}) does not load: {entry.error}")
    return entry.detector_class


def check_configs(task: TaskModel, extra: Mapping[str, type[Detector]] | None = None,
                  feature_types: Mapping[str, type[Feature]] | None = None) -> list[Problem]:
    """Every problem of the task's ``detectors[i].config`` and ``features.<name>`` against the plugins'
    config models, at the line and column of the task YAML (when the task was loaded from a file).

    A detector ``type`` that is not installed is not a config problem: building it fails as before.
    """
    problems: list[Problem] = []
    for i, spec in enumerate(task.detectors):
        try:
            cls = detector_class(spec.type, extra)
        except PluginError:
            continue
        for issue in config_issues(cls.config_model, spec.config, f"detector {spec.type!r}"):
            problems.append(field_problem(task, ("detectors", i, "config", *issue.loc), issue.message, issue.at_key))
    if task.features:
        classes = feature_classes() if feature_types is None else feature_types
        for name, settings in task.features.items():
            if name not in classes:
                continue
            for issue in config_issues(classes[name].config_model, settings, f"feature {name!r}"):
                problems.append(field_problem(task, ("features", name, *issue.loc), issue.message, issue.at_key))
    return problems


def require_valid_configs(task: TaskModel, extra: Mapping[str, type[Detector]] | None = None) -> None:
    """Raise one :class:`TaskModelError` listing every config problem of the task (see :func:`check_configs`).

    The CLI commands that load a task with detectors call this before any long work.
    """
    problems = check_configs(task, extra)
    if problems:
        raise TaskModelError("", problems)


def build_detector(task: TaskModel, spec: DetectorSpec,
                   extra: Mapping[str, type[Detector]] | None = None) -> Detector:
    cls = detector_class(spec.type, extra)
    try:
        return cls(task, spec.config, instance_name=spec.instance_name)
    except ConfigError as exc:
        index = next((i for i, s in enumerate(task.detectors) if s is spec), None)
        if index is None:
            raise
        problems = [p for p in check_configs(task, extra) if p.field and p.field.startswith(f"detectors[{index}]")]
        raise TaskModelError("", problems or exc.problems) from None
    except (TypeError, ValueError, KeyError) as exc:
        raise PluginError(f"detector {spec.instance_name!r} ({spec.type}): bad config {spec.config!r}: {exc}") from None


def build_detectors(task: TaskModel, extra: Mapping[str, type[Detector]] | None = None,
                    only: list[str] | None = None) -> list[Detector]:
    """Instantiate the task's configured detectors (optionally only some of them, by instance name).

    Every config problem of the task is raised first, at once, as a positioned :class:`TaskModelError`.
    """
    require_valid_configs(task, extra)
    specs = [s for s in task.detectors if only is None or s.instance_name in only]
    return [build_detector(task, s, extra) for s in specs]


def describe(entry: InstalledDetector) -> dict[str, Any]:
    """What ``taskmon plugins --json`` lists of a plugin (``modalities``: the ones it needs)."""
    cls = entry.detector_class
    return {
        "name": entry.name,
        "version": entry.version,
        "package": f"{entry.distribution} {entry.distribution_version}" if entry.distribution else None,
        "modalities": list(cls.modalities) if cls else [],
        "features": list(cls.features) if cls else [],
        "error": entry.error,
    }


def optional_modalities(entry: InstalledDetector) -> list[str]:
    """Modalities the plugin reads when present (``taskmon plugins`` shows them beside the needed ones)."""
    return [] if entry.detector_class is None else list(entry.detector_class.optional_modalities)


def config_schema(cls: type[Detector] | type[Feature]) -> dict[str, Any]:
    """The JSON Schema of a detector's or feature's config model."""
    return cls.config_model.model_json_schema()


def config_table(cls: type[Detector] | type[Feature]) -> list[dict[str, Any]]:
    """The settings of a detector's or feature's config: setting, type, default, description."""
    return config_rows(cls.config_model)
