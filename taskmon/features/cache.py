"""Per-frame features computed at most once and shared by every detector.

Optical flow, image registration, the projected robot body and similar
quantities are expensive; several detectors need the same ones. A
:class:`Feature` computes one such quantity from the current observation
(and its own history); the :class:`FeatureCache` computes each requested
feature at most once per frame, lazily, and keeps stateful features fed
every frame so their history stays right even when no detector asked.

Features are plugins like detectors: classes registered in the
``taskmon.features`` entry-point group (or passed in directly), configured
from the task YAML's ``features:`` section.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from importlib.metadata import entry_points
from typing import Any, ClassVar

from taskmon.errors import PluginError
from taskmon.features.config import FeatureConfig, validate_config
from taskmon.features.store import FeatureStore, active_store, feature_key
from taskmon.observation import Observation
from taskmon.registry import InstalledPlugin, load_plugins, loaded_classes, plugin_class
from taskmon.task.model import TaskModel

FEATURE_GROUP = "taskmon.features"


class Feature(ABC):
    """One shared per-frame quantity.

    ``requires`` names other features this one reads through the cache
    (registration needs flow, for instance). ``stateful`` features keep
    history between frames (flow needs the previous frame) and are fed
    every frame.
    """

    name: ClassVar[str]
    requires: ClassVar[tuple[str, ...]] = ()
    stateful: ClassVar[bool] = False
    #: The settings of the task YAML's ``features.<name>`` (``extra="forbid"``: a misspelt key is an error).
    config_model: ClassVar[type[FeatureConfig]] = FeatureConfig

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | FeatureConfig | None = None) -> None:
        self.task = task
        name = getattr(self, "name", type(self).__name__)
        self.config = validate_config(self.config_model, config, f"feature {name!r}", f"features.{name}")

    def reset(self) -> None:
        """Forget history: a new trial starts."""

    @abstractmethod
    def compute(self, observation: Observation, cache: FeatureCache) -> Any:
        """The feature's value for this observation."""


def installed_features() -> list[InstalledPlugin]:
    """Every entry point of ``taskmon.features``, loaded (or with the reason it does not load)."""
    return load_plugins(entry_points(group=FEATURE_GROUP), Feature)


def feature_classes() -> dict[str, type[Feature]]:
    """Feature classes installed through entry points that load (:func:`installed_features` lists the others)."""
    return loaded_classes(installed_features())


def feature_class(name: str, extra: Mapping[str, type[Feature]] | None = None) -> type[Feature]:
    """The feature class registered under ``name``; PluginError with the reason when it does not load."""
    return plugin_class(installed_features(), name, "feature", extra)


class FeatureCache:
    """Computes each needed feature at most once per frame."""

    def __init__(self, task: TaskModel, needed: Iterable[str] = (),
                 classes: Mapping[str, type[Feature]] | None = None, store: FeatureStore | None = None) -> None:
        self.task = task
        self._classes = dict(classes) if classes is not None else None
        self._installed: list[InstalledPlugin] | None = None
        self._features: dict[str, Feature] = {}
        self._values: dict[str, Any] = {}
        self._observation: Observation | None = None
        self.compute_counts: dict[str, int] = {}
        self.compute_seconds: dict[str, float] = {}
        #: Values kept between passes over a recorded trial (:mod:`taskmon.features.store`): the one given,
        #: else the active :func:`~taskmon.features.store.shared_features` block's, else none.
        self.store = store if store is not None else active_store()
        self._trial_key: str | None = None
        self._stored: dict[str, dict[int, Any] | None] = {}  # per feature: served values of this trial
        self._recorded: dict[str, dict[int, Any]] = {}  # per feature: values computed in this pass
        for name in needed:
            self._instance(name)

    def _instance(self, name: str) -> Feature:
        if name in self._features:
            return self._features[name]
        if self._classes is None:
            self._installed = installed_features()
            self._classes = loaded_classes(self._installed)
        cls = self._classes.get(name)
        if cls is None:
            if self._installed is not None:  # says why: not installed, or installed but broken
                plugin_class(self._installed, name, "feature")
            known = ", ".join(sorted(self._classes)) or "none installed"
            raise PluginError(f"unknown feature {name!r} (installed features: {known})")
        feature = cls(self.task, self.task.features.get(name, {}))
        self._features[name] = feature
        for dependency in cls.requires:
            self._instance(dependency)
        return feature

    def on_disk(self, trial_key: str) -> bool:
        """Every feature of this cache, dependencies included, is in the disk cache for the trial ``trial_key``
        (:func:`~taskmon.features.store.trial_key`): a pass over it would compute nothing."""
        if self.store is None or not self._features:
            return False
        return all(self.store.on_disk((trial_key, feature_key(f))) for f in self._features.values())

    @property
    def names(self) -> list[str]:
        return list(self._features)

    def reset(self, trial_key: str | None = None) -> None:
        """A new trial starts. ``trial_key`` (:func:`~taskmon.features.store.trial_key`) names a recorded
        trial whose feature values may be shared with other passes through the store; None for a stream."""
        self.finish_trial()
        for feature in self._features.values():
            feature.reset()
        self._values.clear()
        self._observation = None
        self._trial_key = trial_key if self.store is not None else None
        self._stored.clear()
        self._recorded.clear()

    def finish_trial(self, n_frames: int | None = None) -> None:
        """The pass over the trial ended: keep what it computed in the store (complete when every frame was)."""
        if self.store is None or self._trial_key is None:
            return
        for name, values in self._recorded.items():
            feature = self._features.get(name)
            if feature is None or not values:
                continue
            complete = n_frames is not None and len(values) == n_frames and set(values) == set(range(n_frames))
            self.store.put((self._trial_key, feature_key(feature)), values, complete)
        self._recorded.clear()

    def _served(self, name: str) -> dict[int, Any] | None:
        """Stored values of feature ``name`` for this trial, looked up once per trial."""
        if self.store is None or self._trial_key is None:
            return None
        if name not in self._stored:
            feature = self._instance(name)
            self._stored[name] = self.store.lookup((self._trial_key, feature_key(feature)), feature.stateful)
        return self._stored[name]

    def begin_frame(self, observation: Observation) -> None:
        self._values.clear()
        self._observation = observation

    def get(self, name: str) -> Any:
        """The feature's value for the current frame, computed on first use."""
        if name in self._values:
            return self._values[name]
        if self._observation is None:
            raise RuntimeError("FeatureCache.get called outside a frame (call begin_frame first)")
        feature = self._instance(name)
        index = int(self._observation.index)
        served = self._served(name)
        if served is not None and index in served:
            self.store.hits += 1  # type: ignore[union-attr]
            self._values[name] = served[index]
            return served[index]
        start = time.perf_counter()
        value = feature.compute(self._observation, self)
        self.compute_seconds[name] = self.compute_seconds.get(name, 0.0) + time.perf_counter() - start
        self.compute_counts[name] = self.compute_counts.get(name, 0) + 1
        self._values[name] = value
        if self._trial_key is not None:
            self._recorded.setdefault(name, {})[index] = value
        return value

    def has(self, name: str) -> bool:
        return name in self._values

    def end_frame(self) -> None:
        """Feed stateful features that nobody asked for this frame, so their history stays right."""
        for name, feature in list(self._features.items()):
            if feature.stateful and name not in self._values and self._served(name) is None:
                try:
                    self.get(name)
                except Exception:  # noqa: BLE001 - failures surface when a detector asks
                    self._values[name] = None
        self._observation = None
