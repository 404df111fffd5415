"""Learn, at fit time, how to name failures and how far to trust a verdict (``identification.json``).

After the detectors are fitted and calibrated, the labelled trials of the
training and validation splits are monitored with them:

- each labelled failure trial gives one example for the learned identifier:
  the evidence of the failed action its labels point to (the first one that
  ends after the labelled onset; the first failed action when the labels give
  no onset or none ends after it) and its labelled failure mode. An alarm
  before the failure (a motion anomaly in the approach of a trial whose book
  falls in the retract) is not what the mode looks like
  (:func:`taskmon.monitor.learned.fit_identifier`); with fewer than two modes
  labelled there is nothing to learn and the symbolic ranking names every mode;
- every trial of the validation split gives one (raw confidence, verdict
  right?) pair for the confidence calibration
  (:func:`taskmon.monitor.learned.fit_confidence`). The validation trials
  also set the thresholds, so the calibration sees nominal trials a little
  quieter than new ones: ``taskmon eval`` reports the expected calibration
  error on the test split, which is the honest figure.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from taskmon.atomic import write_text
from taskmon.common import NOMINAL, UNMONITORED
from taskmon.detectors.contract import Detector
from taskmon.errors import ModelFileError
from taskmon.monitor.learned import Identification, fit_confidence, fit_identifier
from taskmon.monitor.monitor import Monitor
from taskmon.monitor.offline import run_monitor
from taskmon.task.model import TaskModel
from taskmon.tracking.timeline import tracker_for
from taskmon.trial.trial import Trial

IDENTIFICATION_FILE = "identification.json"

log = logging.getLogger(__name__)


def truth_of(trial: Trial) -> str | None:
    """The labelled outcome: 'nominal', a failure mode's name, or None when unlabelled."""
    if trial.labels.is_nominal is None:
        return None
    return NOMINAL if trial.labels.is_nominal else trial.labels.outcome_name


def _monitor(task: TaskModel, detectors: Sequence[Detector], trial: Trial, durations: Mapping[int, float],
             identification: Identification | None) -> tuple[Any, Monitor]:
    monitor = Monitor(task, detectors, tracker_for(task, trial, durations), trial_name=trial.name,
                      identification=identification)
    return run_monitor(monitor, trial), monitor


def _labelled_evidence(trial: Trial, monitor: Monitor) -> dict[str, float]:
    """The evidence of the failed action the trial's labels point to (see the module docstring)."""
    mask = trial.labels.frame_mask(trial.n_frames) if trial.n_frames else None
    if mask is not None and mask.any():
        onset = float(trial.frame_times[int(mask.argmax())])
        for (_, features), (_, end) in zip(monitor.failed_evidence, monitor.failed_spans):
            if end > onset:
                return features
    return monitor.failed_evidence[0][1]


def learn_identification(task: TaskModel, detectors: Sequence[Detector], labelled: Sequence[Trial],
                         held_out: Sequence[Trial], durations: Mapping[int, float]) -> tuple[Identification,
                                                                                             dict[str, Any]]:
    """The learned identifier (from labelled failures) and confidence calibration (from ``held_out``)."""
    modes = {m.name for m in task.failure_modes}
    samples: list[tuple[dict[str, float], str]] = []
    failures = [t for t in labelled if truth_of(t) in modes]
    for trial in failures:
        _, monitor = _monitor(task, detectors, trial, durations, None)
        if monitor.failed_evidence:
            samples.append((_labelled_evidence(trial, monitor), str(truth_of(trial))))
    identifier = fit_identifier(samples)
    identification = Identification(identifier=identifier)
    raw: list[float] = []
    right: list[bool] = []
    for trial in held_out:
        truth = truth_of(trial)
        if truth is None:
            continue
        report, _ = _monitor(task, detectors, trial, durations, identification)
        if report.verdict == UNMONITORED:
            continue
        raw.append(report.confidence)
        right.append(report.verdict == truth)
    if len(raw) >= 2:
        identification.confidence = fit_confidence(raw, right)
    summary = {"labelled_failures": len(failures), "identifier_examples": len(samples),
               "identifier_modes": identifier.examples if identifier else {},
               "confidence_trials": len(raw), "confidence_right": int(sum(right))}
    log.info("identification: %d labelled failure trials -> %s; confidence calibrated on %d trials",
             len(failures), "a learned identifier" if identifier else "symbolic ranking only", len(raw))
    return identification, summary


def write_identification(folder: str | Path, identification: Identification) -> Path:
    path = Path(folder) / IDENTIFICATION_FILE
    write_text(path, json.dumps(identification.to_json(), indent=1))
    return path


def read_identification(folder: str | Path) -> Identification | None:
    """The models folder's identification.json, or None when fit wrote none (older models)."""
    path = Path(folder) / IDENTIFICATION_FILE
    if not path.exists():
        return None
    try:
        return Identification.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ModelFileError(f"{path}: cannot read the learned identification: {exc}") from None
