"""One way to discover, validate and report plugins of every kind.

Detectors (``taskmon.detectors``), features (``taskmon.features``) and
action predictors (``taskmon.action_predictors``) are all entry-point
plugins and all go through :func:`load_plugins`: each entry point is loaded
and checked to be a subclass of its kind's base class; one that fails is
kept in the list with the reason (it never stops the others), and asking
for it by name with :func:`plugin_class` raises a
:class:`~taskmon.errors.PluginError` that carries the reason.

This module is at the bottom layer: each kind's module passes its own group's
entry points and base class in.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint
from typing import Any

from taskmon.errors import PluginError


@dataclass(frozen=True)
class InstalledPlugin:
    """One entry point of a plugin group: the class it names, or why it does not load."""

    name: str
    target: str  # module:attribute
    distribution: str | None
    distribution_version: str | None
    plugin_class: type | None
    error: str | None = None

    @property
    def version(self) -> str | None:
        """The class's ``version`` attribute (features have none)."""
        version = getattr(self.plugin_class, "version", None)
        return None if version is None else str(version)

    @property
    def package(self) -> str | None:
        """``distribution version`` of the package that declares the entry point."""
        return f"{self.distribution} {self.distribution_version}" if self.distribution else None


def load_plugins(entries: Iterable[EntryPoint], base: type) -> list[InstalledPlugin]:
    """Every entry point, sorted by name, loaded and checked to be a subclass of ``base``.

    >>> broken = EntryPoint(name="broken", value="no_such_module_xyz:Detector", group="taskmon.detectors")
    >>> [(p.name, p.plugin_class, p.error) for p in load_plugins([broken], object)]
    [('broken', None, "ModuleNotFoundError: No module named 'no_such_module_xyz'")]
    """
    found = []
    for ep in sorted(entries, key=lambda e: e.name):
        dist = getattr(ep, "dist", None)
        name, version = (dist.name, dist.version) if dist is not None else (None, None)
        try:
            cls = ep.load()
            if not (isinstance(cls, type) and issubclass(cls, base)):
                raise TypeError(f"{ep.value} is not a taskmon {base.__name__} subclass")
        except Exception as exc:  # noqa: BLE001 - report, do not crash
            found.append(InstalledPlugin(ep.name, ep.value, name, version, None, f"{type(exc).__name__}: {exc}"))
        else:
            found.append(InstalledPlugin(ep.name, ep.value, name, version, cls))
    return found


def plugin_class(installed: Iterable[InstalledPlugin], name: str, kind: str,
                 extra: Mapping[str, type] | None = None) -> type:
    """The class registered under ``name`` (``extra`` first); PluginError naming why when there is none.

    ``kind`` is how the error calls the plugin ("detector plugin", "feature", "action predictor").
    """
    if extra and name in extra:
        return extra[name]
    by_name = {p.name: p for p in installed}
    if name not in by_name:
        known = ", ".join(sorted(by_name)) or "none"
        raise PluginError(f"no {kind} named {name!r} is installed (installed: {known})")
    entry = by_name[name]
    if entry.plugin_class is None:
        raise PluginError(f"{kind} {name!r} ({entry.target}) does not load: {entry.error}")
    return entry.plugin_class


def loaded_classes(installed: Iterable[InstalledPlugin]) -> dict[str, Any]:
    """Name -> class of the plugins that load (broken ones are in ``installed`` with their error)."""
    return {p.name: p.plugin_class for p in installed if p.plugin_class is not None}
