"""Find detector plugins through the ``taskmon.detectors`` entry-point group.

Core never imports a plugin by name: the shipped plugins are found exactly
as a third-party one is. A plugin that fails to import is reported, with
its error, instead of breaking the others (:mod:`taskmon.registry`, the
same for features and action predictors).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from importlib.metadata import entry_points
from typing import Any

from taskmon.detectors.contract import Detector
from taskmon.errors import ConfigError, PluginError, Problem, TaskModelError
from taskmon.features.cache import Feature, feature_classes
from taskmon.features.config import config_issues, config_rows
from taskmon.registry import InstalledPlugin, load_plugins, plugin_class
from taskmon.task.loading import field_problem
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


def check_signatures(task: TaskModel, extra: Mapping[str, type[Detector]] | None = None) -> list[Problem]:
    """Every failure-mode signature that names nothing this task can report, at its line and column.

    A signature may name what a configured detector can put on an alarm
    (:meth:`Detector.signature_names`: its instance name, the YAML
    expectations, the built-in duration and order checks, the motion
    expectation's region checks), or an installed detector plugin the task
    does not configure yet (naming it is how a failure mode points at a
    detector one may add). Anything else is a typo that would never match.
    A detector that cannot be built is left to the config check and to fit.
    """
    known: set[str] = set()
    for spec in task.detectors:
        try:
            detector = build_detector(task, spec, extra)
            known |= set(detector.signature_names())
        except Exception:  # noqa: BLE001 - a detector that cannot be built is reported elsewhere
            known.add(spec.instance_name)
    own = sorted(known)
    installed = {d.name for d in installed_detectors()} | set(extra or {})
    known |= installed
    listing = sorted(known)
    problems: list[Problem] = []
    for i, mode in enumerate(task.failure_modes):
        for j, signature in enumerate(mode.signatures):
            if signature in known:
                continue
            close = difflib.get_close_matches(signature, listing, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            problems.append(field_problem(
                task, ("failure_modes", i, "signatures", j),
                f"signature {signature!r} names no expectation, detector or check of this task ({hint}the task's: "
                f"{', '.join(own) or 'none'}; or an installed detector plugin)"))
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


def describe(entry: InstalledPlugin) -> dict[str, Any]:
    """The row of ``taskmon plugins --json`` for one detector (``modalities``: the ones it needs)."""
    cls = entry.plugin_class
    return {
        "name": entry.name,
        "version": entry.version,
        "package": entry.package,
        "modalities": list(cls.modalities) if cls else [],
        "features": list(cls.features) if cls else [],
        "error": entry.error,
    }


def optional_modalities(entry: InstalledPlugin) -> list[str]:
    """Modalities the plugin reads when present (``taskmon plugins`` shows them beside the needed ones)."""
    cls = entry.plugin_class
    return [] if cls is None else list(getattr(cls, "optional_modalities", ()))


def config_schema(cls: type[Detector] | type[Feature]) -> dict[str, Any]:
    """The JSON Schema of a detector's or feature's config model."""
    return cls.config_model.model_json_schema()


def config_table(cls: type[Detector] | type[Feature]) -> list[dict[str, Any]]:
    """The settings of a detector's or feature's config: setting, type, default, description."""
    return config_rows(cls.config_model)
