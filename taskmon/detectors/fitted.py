"""Fitted detector states kept in the disk cache, so a fit on the same trials does not train again.

Fleets refit often, mostly on the same trials plus a few. The shared
features (flow, body, registration) of a trial already come from the disk
feature cache (:mod:`taskmon.features.disk`); what a second fit still
spends is a detector's own training, which for a network (the flow
predictor) costs more than the features. A detector whose training is a
pure function of its inputs says so (:meth:`Detector.fit_is_reproducible
<taskmon.detectors.contract.Detector.fit_is_reproducible>`: fixed seeds,
fixed thread counts, no time budget cut it short); its fitted state is then written to the
same disk cache (:meth:`Detector.fitted_state`: what it saves in a models folder, and what
calibration right after ``fit`` reads besides), keyed by

- the detector's type, version, instance name and configuration,
- its code version: a digest of every source file of the package that
  defines it (a plugin family's training code lives beside the detector),
  taskmon's version,
- the task model (actions, regions, expectations: what the fit reads of it)
  and the expected action durations,
- the content of every training trial in order (:func:`taskmon.features.store.trial_key`:
  a digest of the trial's files),

and a later fit with the same key loads the state instead of training. It is
only active where a disk cache is (inside :func:`taskmon.features.store.shared_features`
with ``disk``): ``--no-cache`` trains every time. An entry that fails to
read or load is trained again, never trusted.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from taskmon.features.disk import DiskCache
from taskmon.features.store import active_store, trial_key
from taskmon.trial.trial import Trial
from taskmon.version import __version__

if TYPE_CHECKING:
    from taskmon.detectors.contract import Detector, ProgressCallback

log = logging.getLogger(__name__)

_PACKAGE_DIGESTS: dict[str, str] = {}


def package_code_version(cls: type) -> str:
    """A digest of every ``.py`` file in the folder of the module that defines ``cls``, and taskmon's version."""
    try:
        source = inspect.getsourcefile(cls)
    except TypeError:
        source = None
    folder = str(Path(source).parent) if source else f"{cls.__module__}.{cls.__qualname__}"
    found = _PACKAGE_DIGESTS.get(folder)
    if found is None:
        h = hashlib.blake2b(digest_size=16)
        if source:
            for path in sorted(Path(folder).glob("*.py")):
                h.update(path.name.encode())
                h.update(path.read_bytes())
        else:
            h.update(folder.encode())
        found = _PACKAGE_DIGESTS[folder] = f"{__version__}|{h.hexdigest()}"
    return found


def fit_key(detector: Detector, trials: Sequence[Trial]) -> str | None:
    """The disk cache key of ``detector`` fitted on ``trials``; None when a trial has no folder to digest."""
    if not trials or any(getattr(t, "path", None) is None for t in trials):
        return None
    cls = type(detector)
    h = hashlib.blake2b(digest_size=20)
    for part in (cls.name, str(cls.version), detector.instance_name, package_code_version(cls),
                 json.dumps(detector.config.model_dump(mode="json"), sort_keys=True),
                 detector.task.model_dump_json(),
                 json.dumps(sorted((int(k), float(v)) for k, v in detector.expected_durations.items()))):
        h.update(part.encode())
        h.update(b"\0")
    for trial in trials:
        h.update(trial_key(trial).encode())
    return f"fitted|{cls.name}|{h.hexdigest()}"


def _disk() -> DiskCache | None:
    store = active_store()
    return store.disk if store is not None else None


def fit_detector(detector: Detector, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> bool:
    """``detector.fit(trials)``, or its fitted state from the disk cache; True when it came from the cache."""
    disk = _disk()
    key = fit_key(detector, trials) if disk is not None and detector.fit_is_reproducible() else None
    if key is not None and disk is not None:
        entry = disk.get(key)
        if entry is not None and _restore(detector, entry, trials):
            log.debug("%s: fitted state read from the disk cache", detector.instance_name)
            if progress is not None:
                progress(1, 1)
            return True
    detector.fit(trials, progress=progress)
    if key is not None and disk is not None and detector.fit_is_reproducible():
        disk.put(key, detector.fitted_state())
    return False


def _restore(detector: Detector, entry: Any, trials: Sequence[Trial]) -> bool:
    """Load a cached fitted state into ``detector``; False (``detector`` untouched) if it does not load."""
    try:
        probe = type(detector)(detector.task, detector.config.model_dump(), instance_name=detector.instance_name)
        probe.expected_durations = dict(detector.expected_durations)
        for target in (probe, detector):  # a state that fails to load fails on the probe, never half-loaded
            target.restore_fitted_state(entry, trials)
            target.reset()
    except Exception as exc:  # noqa: BLE001 - an entry that does not load is trained again, never trusted
        log.debug("%s: cached fitted state does not load (%s: %s); training", detector.instance_name,
                  type(exc).__name__, exc)
        return False
    detector.fitted = True
    return True
