"""Feature values kept between passes over the same trial, so shared features are computed once.

``taskmon fit`` replays each training trial several times: once per
detector that learns from it, and again to calibrate each one. Optical
flow, the projected robot body and the registration depend only on the
trial, not on the detector asking, so within one fit run they need to be
computed once. A :class:`FeatureStore` keeps, per trial and feature, the
value of every frame a pass computed; the next pass over the same trial
(any detector, any :class:`~taskmon.features.cache.FeatureCache`) is served
from it instead of computing again.

Rules that keep a served value the value a fresh computation would give:

- keys are the trial's content (name, folder, frame times, frame count and
  image size) and the feature's name, configuration and version, never an
  object's identity;
- a *stateful* feature (one with history, such as flow) is served only when
  the store holds it for every frame of the trial: serving some frames and
  computing others would compute from a stale history;
- the store is bounded (``budget_mb``, default ``TASKMON_FEATURE_STORE_MB``
  or 2048); past it the least recently used trials go first, and a trial
  that does not fit is simply computed again next time;
- with a ``disk`` cache (:mod:`taskmon.features.disk`) every complete
  trial's values are also written to disk, and a value not in memory is
  looked up there: later runs, other processes and other detectors get it
  without computing. Trial keys then include a digest of the trial's files
  and feature keys the feature's code version.

The store is active inside :func:`shared_features` (the fit pipeline opens
one for the whole run); outside it every pass computes its own features, as
the streaming monitor must.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
from collections import OrderedDict
from collections.abc import Iterator
from typing import Any

import numpy as np

from taskmon.features.disk import DiskCache, code_version, trial_digest

StoreKey = tuple[str, str]  # (trial key, feature key)


def nbytes(value: Any, _depth: int = 0) -> int:
    """Approximate memory of a feature value (arrays counted exactly, containers and objects roughly)."""
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    if _depth > 4 or value is None or isinstance(value, (int, float, bool, str)):
        return 16
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return 64 + sum(nbytes(getattr(value, f.name), _depth + 1) for f in dataclasses.fields(value))
    if isinstance(value, (list, tuple, set)):
        return 56 + sum(nbytes(v, _depth + 1) for v in value)
    if isinstance(value, dict):
        return 64 + sum(nbytes(v, _depth + 1) for v in value.values())
    return 64 + sum(nbytes(v, _depth + 1) for v in getattr(value, "__dict__", {}).values())


def trial_key(trial: Any) -> str:
    """A key for a trial's content: name, folder (and a digest of its files), frame times, frame count and
    image size."""
    h = hashlib.blake2b(digest_size=16)
    h.update(str(getattr(trial, "name", "")).encode())
    path = getattr(trial, "path", None)
    h.update(str(path or "").encode())
    if path:
        h.update(str(trial_digest(path)).encode())
    times = getattr(trial, "frame_times", None)
    if times is not None:
        h.update(np.ascontiguousarray(times, dtype=np.float64).tobytes())
    frames = getattr(trial, "frames", None)
    h.update(str(getattr(frames, "shape", None) if frames is not None else None).encode())
    h.update(str(getattr(trial, "n_frames", 0)).encode())
    return h.hexdigest()


def feature_key(feature: Any) -> str:
    """A key for a configured feature: its name, class, version and configuration."""
    config = getattr(feature, "config", {})
    try:
        text = json.dumps(dict(config), sort_keys=True, default=str)
    except (TypeError, ValueError):
        text = repr(config)
    cls = type(feature)
    return f"{getattr(feature, 'name', cls.__name__)}|{cls.__module__}.{cls.__qualname__}|" \
           f"{code_version(cls)}|{text}"


@dataclasses.dataclass
class _Entry:
    values: dict[int, Any]
    complete: bool
    size: int


class FeatureStore:
    """Per (trial, feature), the values of the frames computed so far, within a byte budget (LRU)."""

    def __init__(self, budget_mb: float | None = None, disk: DiskCache | None = None) -> None:
        if budget_mb is None:
            budget_mb = float(os.environ.get("TASKMON_FEATURE_STORE_MB", "2048"))
        self.budget = int(budget_mb * 1024 * 1024)
        self.disk = disk
        self._entries: OrderedDict[StoreKey, _Entry] = OrderedDict()
        self.used = 0
        self.hits = 0  # frames served
        self.misses = 0  # (trial, feature) lookups that found nothing usable

    def lookup(self, key: StoreKey, stateful: bool) -> dict[int, Any] | None:
        """The stored values of a trial's feature (None when there are none a pass may use)."""
        entry = self._entries.get(key)
        if entry is None or (stateful and not entry.complete):
            values = self.disk.get(_disk_key(key)) if self.disk is not None else None
            if not isinstance(values, dict):
                self.misses += 1
                return None
            self._keep(key, values, True)
            return values
        self._entries.move_to_end(key)
        return entry.values

    def on_disk(self, key: StoreKey) -> bool:
        """The disk cache holds an entry for this trial's feature (a complete one: only those are written)."""
        return self.disk is not None and self.disk.has(_disk_key(key))

    def put(self, key: StoreKey, values: dict[int, Any], complete: bool) -> None:
        """Keep a trial's feature values (merged with what is stored); evicts the least recently used.

        A complete trial also goes to the disk cache, when there is one."""
        if not values:
            return
        if self.disk is not None and complete:
            self.disk.put(_disk_key(key), dict(values))
        self._keep(key, values, complete)

    def _keep(self, key: StoreKey, values: dict[int, Any], complete: bool) -> None:
        if self.budget <= 0:
            return
        old = self._entries.pop(key, None)
        if old is not None:
            self.used -= old.size
            values = {**old.values, **values}
            complete = complete or old.complete
        size = sum(nbytes(v) for v in values.values())
        if size > self.budget:
            return
        self._entries[key] = _Entry(values, complete, size)
        self.used += size
        while self.used > self.budget and self._entries:
            _, dropped = self._entries.popitem(last=False)
            self.used -= dropped.size

    def clear(self) -> None:
        self._entries.clear()
        self.used = 0

    def __len__(self) -> int:
        return len(self._entries)


def _disk_key(key: StoreKey) -> str:
    return f"{key[0]}|{key[1]}"


_ACTIVE: list[FeatureStore] = []


def active_store() -> FeatureStore | None:
    """The store of the innermost :func:`shared_features` block, if any."""
    return _ACTIVE[-1] if _ACTIVE else None


@contextlib.contextmanager
def shared_features(store: FeatureStore | None = None) -> Iterator[FeatureStore]:
    """Inside this block, every replay of a recorded trial shares its feature values through one store."""
    created = store is None
    store = store if store is not None else FeatureStore()
    _ACTIVE.append(store)
    try:
        yield store
    finally:
        _ACTIVE.remove(store)
        if created:
            store.clear()
