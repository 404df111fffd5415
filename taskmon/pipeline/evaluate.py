"""Evaluation: how well the fitted detectors find the labelled failures of a set of trials.

Runs the monitor on each trial (the same code path as batch monitoring),
collects every detector's calibrated score per frame and the fused score,
and computes against the labels (:mod:`taskmon.metrics.anomaly`):
frame-level AUC-ROC and AUC-PR (scores pooled over trials, no per-trial
normalisation), trial-level precision, recall, F1 and false-positive rate at
the calibrated threshold (a trial counts as failed when any frame alarms;
for the fused score, when the monitor's verdict is a failure), and the
detection delay from the labelled onset to the first alarm.

:func:`evaluate_task` writes ``OUT/metrics.json`` (per detector and
``fused``, plus each detector's own ``evaluate(trials)`` metrics under
``evaluate``), ``OUT/scores.npz`` (per-frame scores and labels, for
re-analysis) and ROC / PR curves as SVG (no plotting library needed)::

    from taskmon.pipeline.evaluate import evaluate_task
    from taskmon.task import load_task

    evaluation = evaluate_task(load_task("bookshelf_place"), "data", "models", "eval")
    print(evaluation.metrics["fused"]["frame_auc_roc"])
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import pickle
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.atomic import output_lock, write_bytes, write_text, write_with
from taskmon.common import NOMINAL, UNMONITORED
from taskmon.detectors.contract import Detector
from taskmon.errors import TaskmonError
from taskmon.metrics.anomaly import (
    delay_summary,
    detection_delay,
    frame_metrics,
    pr_curve,
    roc_curve,
    trial_metrics,
)
from taskmon.monitor.learned import expected_calibration_error
from taskmon.monitor.offline import monitor_trial
from taskmon.pipeline.batch import trial_paths
from taskmon.pipeline.engine import SERIAL, Engine, run_trials, stage, trial_name, trial_size
from taskmon.pipeline.models import Models, load_models
from taskmon.pipeline.problems import TrialProblem
from taskmon.task.model import TaskModel
from taskmon.trial.layouts import load_trial
from taskmon.trial.trial import Trial

FUSED = "fused"
METRICS_FILE = "metrics.json"
SCORES_FILE = "scores.npz"

log = logging.getLogger(__name__)


@dataclass
class Collected:
    """Per-frame scores of every trial, as the monitor produced them."""

    names: list[str]
    trials: list[str] = field(default_factory=list)
    times: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)
    failed: list[bool] = field(default_factory=list)
    verdict_failed: list[bool] = field(default_factory=list)
    normalised: dict[str, list[np.ndarray]] = field(default_factory=dict)
    raw: dict[str, list[np.ndarray]] = field(default_factory=dict)
    failure_modes: list[str | None] = field(default_factory=list)  # the labelled outcome name of failed trials
    named: list[str] = field(default_factory=list)  # the report's verdict of each trial
    named_symbolic: list[str] = field(default_factory=list)  # what the task model's ranking alone named
    confidence: list[float] = field(default_factory=list)  # the report's confidence
    learned: bool = False  # the models have a learned identifier
    calibrated: bool = False  # the reports' confidence is calibrated
    skipped: list[TrialProblem] = field(default_factory=list)  # trials that failed to load or monitor

    def add(self, name: str, times: np.ndarray, labels: np.ndarray, failed: bool, verdict_failed: bool,
            normalised: dict[str, np.ndarray], raw: dict[str, np.ndarray], failure_mode: str | None = None,
            named: str = NOMINAL, named_symbolic: str | None = None, confidence: float = float("nan")) -> None:
        self.trials.append(name)
        self.named.append(named)
        self.named_symbolic.append(named if named_symbolic is None else named_symbolic)
        self.confidence.append(float(confidence))
        self.failure_modes.append(failure_mode if failed else None)
        self.times.append(times)
        self.labels.append(labels)
        self.failed.append(failed)
        self.verdict_failed.append(verdict_failed)
        for key in [*self.names, FUSED]:
            self.normalised.setdefault(key, []).append(normalised[key])
            self.raw.setdefault(key, []).append(raw[key])


TRIALS_FOLDER = "trials"
RUN_FILE = "run.json"
_SCORE_MAGIC = b"TASKMON-TRIAL-SCORES-1\n"


@dataclass(frozen=True)
class _EvalJob:
    """What every worker of an evaluation needs: the task, the models, where to write, the feature cache."""

    task: TaskModel
    models: Models
    scores_dir: Path | None
    cache: Any = None  # a DiskCache, or None


def collect(task: TaskModel, models: Models, paths: Sequence[Path], progress: bool = True, fail_fast: bool = False,
            *, engine: Engine = SERIAL, scores_dir: Path | None = None, resume: bool = False,
            cache: Any = None) -> tuple[Collected, Sequence[Trial]]:
    """Monitor each trial and keep its per-frame scores; returns them and the evaluated trials.

    The trials run on ``engine`` (one per worker at a time). With
    ``scores_dir`` each trial's scores go to their own file there as soon
    as they are computed (``resume``: a trial whose file is already there and
    reads back is not monitored again), and the scores are gathered from the
    files in the trials' order, so the result is the same for any engine
    and any interruption. The trials returned are loaded again when
    iterated (memory does not grow with their number). A trial that fails
    to load or monitor is skipped and listed in ``Collected.skipped``
    (``fail_fast``: raise instead).
    """
    names = [d.instance_name for d in models.detectors]
    out = Collected(names)
    items = list(enumerate(paths))
    found: dict[int, Collected] = {}
    if scores_dir is not None and resume:
        for index, path in items:
            done = read_trial_scores(scores_dir, index, path)
            if done is not None:
                found[index] = done
        if found:
            log.info(f"resuming: {len(found)} of {len(items)} trials already evaluated in {scores_dir}")
    todo = [item for item in items if item[0] not in found]
    job = _EvalJob(task, models, scores_dir, cache)
    problems: dict[int, TrialProblem] = {}
    for outcome in run_trials(_score_trial, job, todo, engine=engine, progress=progress, desc="eval",
                              fail_fast=fail_fast, name_of=trial_name, cost_of=trial_size):
        if outcome.problem is not None:
            problems[outcome.index] = outcome.problem
        elif scores_dir is None:
            found[todo[outcome.index][0]] = outcome.result
        else:
            found[todo[outcome.index][0]] = None  # on disk; read back in order below
    evaluated: list[Path] = []
    for index, path in items:
        if index in found:
            single = found[index] if found[index] is not None else read_trial_scores(scores_dir, index, path)
            if single is None:
                problems[index] = TrialProblem(str(path), "write", "its score file did not read back")
                continue
            merge_collected(out, single)
            evaluated.append(path)
    out.skipped.extend(problems[i] for i in sorted(problems))
    return out, LazyTrials(evaluated)


def merge_collected(into: Collected, single: Collected) -> None:
    """Append the trials of ``single`` to ``into`` (every per-trial list, every per-key list)."""
    for f in fields(Collected):
        if f.name in ("names", "skipped"):
            continue
        mine, theirs = getattr(into, f.name), getattr(single, f.name)
        if isinstance(mine, bool):  # a flag of the run (learned identifier, calibrated confidence)
            setattr(into, f.name, mine or theirs)
        elif isinstance(mine, list):
            mine.extend(theirs)
        elif isinstance(mine, dict):
            for key, values in theirs.items():
                mine.setdefault(key, []).extend(values)


class LazyTrials(Sequence):
    """Trials loaded when read, one at a time (a detector's ``evaluate(trials)`` over thousands of trials)."""

    def __init__(self, paths: Sequence[Path]) -> None:
        self.paths = list(paths)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, slice):
            return LazyTrials(self.paths[index])
        return load_trial(self.paths[index])

    def __iter__(self) -> Iterator[Trial]:
        for path in self.paths:
            yield load_trial(path)


def _score_file(scores_dir: Path, index: int, path: Path) -> Path:
    return scores_dir / f"{index:06d}_{Path(path).name}.scores"


def _score_trial(job: _EvalJob, item: tuple[int, Path]) -> Collected | str:
    """One trial of an evaluation (in a worker): load, monitor, and write its score file."""
    index, path = item
    trial = stage("load", lambda: load_trial(path))
    single = Collected([d.instance_name for d in job.models.detectors])

    def monitored() -> None:
        if job.cache is None:
            _collect_one(job.task, job.models, trial, single)
            return
        from taskmon.features.store import FeatureStore, shared_features

        with shared_features(FeatureStore(budget_mb=0, disk=job.cache)):
            _collect_one(job.task, job.models, trial, single)

    stage("monitor", monitored)
    if job.scores_dir is None:
        return single
    payload = pickle.dumps({"path": str(path), "scores": single}, protocol=pickle.HIGHEST_PROTOCOL)
    data = _SCORE_MAGIC + hashlib.blake2b(payload, digest_size=32).digest() + payload
    target = _score_file(job.scores_dir, index, path)
    stage("write", lambda: write_bytes(target, data))
    return target.name


def read_trial_scores(scores_dir: Path | None, index: int, path: Path) -> Collected | None:
    """A trial's scores written by an earlier (or this) run; None when absent, damaged or of another trial."""
    if scores_dir is None:
        return None
    try:
        data = _score_file(scores_dir, index, path).read_bytes()
    except OSError:
        return None
    head = len(_SCORE_MAGIC) + 32
    payload = data[head:]
    if not data.startswith(_SCORE_MAGIC) or hashlib.blake2b(payload, digest_size=32).digest() != \
            data[len(_SCORE_MAGIC):head]:
        return None
    try:
        record = pickle.loads(payload)
    except Exception:  # noqa: BLE001 - a file that does not read back is computed again
        return None
    if not isinstance(record, dict) or record.get("path") != str(path) or not isinstance(record.get("scores"),
                                                                                         Collected):
        return None
    return record["scores"]


def _prepare_scores_dir(out: Path, models: Models, models_dir: Path, paths: Sequence[Path], resume: bool) -> Path:
    """``OUT/trials``: kept with ``resume`` when it is of the same models and trials, else emptied."""
    folder = out / TRIALS_FOLDER
    models_file = Path(models_dir) / "models.json"
    run = {"models": hashlib.blake2b(models_file.read_bytes() if models_file.exists() else b"",
                                     digest_size=16).hexdigest(),
           "detectors": [d.instance_name for d in models.detectors], "trials": [str(p) for p in paths]}
    earlier = None
    if (folder / RUN_FILE).exists():
        try:
            earlier = json.loads((folder / RUN_FILE).read_text())
        except (OSError, ValueError):
            earlier = None
    if resume and earlier is not None and earlier != run:
        raise TaskmonError(f"{folder}: --resume: the scores there are of other models or trials; evaluate into "
                           f"a new --out, or run without --resume to start over")
    if not resume or earlier is None:
        if folder.is_dir():
            for old in folder.glob("*.scores"):
                old.unlink(missing_ok=True)
        write_text(folder / RUN_FILE, json.dumps(run, indent=1))
    return folder


def _collect_one(task: TaskModel, models: Models, trial: Trial, out: Collected) -> bool:
    names = out.names
    if trial.actions is None and models.action_predictor is not None:
        from taskmon.tracking.predictor import fill_missing_timeline

        fill_missing_timeline(trial, models.action_predictor)
    n = trial.n_frames
    norm = {k: np.full(n, np.nan) for k in [*names, FUSED]}
    raw = {k: np.full(n, np.nan) for k in [*names, FUSED]}

    def on_frame(verdict: Any, norm: dict = norm, raw: dict = raw, n: int = n) -> None:
        i = int(verdict.index)
        if not 0 <= i < n:
            return
        norm[FUSED][i] = verdict.fused
        raw[FUSED][i] = verdict.fused
        for name, score in verdict.scores.items():
            if name in norm and score is not None:
                norm[name][i] = score.normalised
                raw[name][i] = score.value

    log.debug("evaluating %s", trial.name)
    report = monitor_trial(task, models.detectors, trial, expected_durations=models.expected_durations,
                           identification=models.identification,
                           on_frame=on_frame)
    labels = trial.labels.frame_mask(n)
    is_nominal = trial.labels.is_nominal
    failed = bool(labels.any()) if is_nominal is None else not is_nominal
    if failed and not labels.any():
        labels = np.ones(n, dtype=bool)  # a failed trial without frame ranges: every frame counts
    mode = trial.labels.outcome_name or (f"outcome {trial.labels.outcome}" if trial.labels.outcome else None)
    out.add(trial.name, trial.frame_times.copy(), labels, failed, report.verdict not in (NOMINAL, UNMONITORED),
            norm, raw, failure_mode=mode or "unnamed failure", named=report.verdict,
            named_symbolic=symbolic_verdict(report), confidence=report.confidence)
    out.learned = out.learned or models.identification is not None and models.identification.identifier is not None
    out.calibrated = out.calibrated or report.confidence_calibrated
    return True


def compute_metrics(data: Collected) -> dict[str, dict[str, Any]]:
    """Per detector and fused: frame AUCs (calibrated and raw scores), trial-level metrics, delays."""
    result: dict[str, dict[str, Any]] = {}
    labels = np.concatenate(data.labels) if data.labels else np.zeros(0, bool)
    for key in [*data.names, FUSED]:
        norm = np.concatenate(data.normalised[key]) if data.labels else np.zeros(0)
        raw = np.concatenate(data.raw[key]) if data.labels else np.zeros(0)
        entry: dict[str, Any] = frame_metrics(labels, norm)
        raw_m = frame_metrics(labels, raw)
        entry["frame_auc_roc_raw"], entry["frame_auc_pr_raw"] = raw_m["frame_auc_roc"], raw_m["frame_auc_pr"]
        alarms = [np.nan_to_num(s, nan=-np.inf) >= 1.0 for s in data.normalised[key]]
        predicted = data.verdict_failed if key == FUSED else [bool(a.any()) for a in alarms]
        entry.update(trial_metrics(data.failed, predicted).to_json())
        entry.update(delay_summary([detection_delay(t, lab, a) for t, lab, a in zip(data.times, data.labels,
                                                                                    alarms)]))
        entry["frames_scored"] = int(np.isfinite(norm).sum())
        entry["per_failure_mode"] = per_failure_mode(data, labels, norm)
        result[key] = entry
    result[FUSED]["identification"] = {"symbolic": identification(data, data.named_symbolic)}
    if data.learned:
        result[FUSED]["identification"]["learned"] = identification(data, data.named)
    result[FUSED]["confidence"] = confidence_metrics(data)
    return result


def symbolic_verdict(report: Any) -> str:
    """The trial verdict the task model's ranking alone gave (the report's, unless a learned identifier named it)."""
    action = next((a for a in report.actions if a.name == report.failed_action and a.verdict == report.verdict), None)
    if action is not None and action.symbolic_verdict:
        return str(action.symbolic_verdict)
    return str(report.verdict)


def confidence_metrics(data: Collected) -> dict[str, Any]:
    """Expected calibration error of the reports' confidence (verdict right = the labelled outcome)."""
    conf, right = [], []
    for c, failed, truth, named in zip(data.confidence, data.failed, data.failure_modes, data.named):
        if not np.isfinite(c) or named == UNMONITORED:
            continue
        conf.append(c)
        right.append(named == (truth or "unnamed failure") if failed else named == NOMINAL)
    return {"calibrated": data.calibrated, "trials": len(conf), "right": int(sum(right)),
            "mean_confidence": float(np.mean(conf)) if conf else float("nan"),
            "expected_calibration_error": expected_calibration_error(conf, right)}


def identification(data: Collected, named_as: Sequence[str] | None = None) -> dict[str, Any]:
    """How often the named failure mode is the labelled one, over the failed trials the monitor detected.

    ``accuracy`` over detected failed trials; ``per_mode`` recall of each
    labelled mode (right / detected trials of that mode); ``confusion``:
    labelled mode -> named mode -> trials. Missed failures are left out
    (detection is measured by the trial metrics); ``unmonitored`` trials are
    counted apart.
    """
    confusion: dict[str, dict[str, int]] = {}
    right = detected = unmonitored = 0
    names = data.named if named_as is None else named_as
    for failed, flagged, truth, named in zip(data.failed, data.verdict_failed, data.failure_modes, names):
        if not failed:
            continue
        unmonitored += int(named == UNMONITORED)
        if not flagged:
            continue
        truth = truth or "unnamed failure"
        detected += 1
        right += int(named == truth)
        row = confusion.setdefault(truth, {})
        row[named] = row.get(named, 0) + 1
    per_mode = {mode: {"recall": row.get(mode, 0) / sum(row.values()), "trials": sum(row.values())}
                for mode, row in sorted(confusion.items())}
    return {"accuracy": right / detected if detected else float("nan"), "detected_failed_trials": detected,
            "named_right": right, "unmonitored_failed_trials": unmonitored, "per_mode": per_mode,
            "confusion": {k: dict(sorted(v.items())) for k, v in sorted(confusion.items())}}


def per_failure_mode(data: Collected, labels: np.ndarray, scores: np.ndarray) -> dict[str, dict[str, Any]]:
    """Frame AUCs of each failure mode: its trials' anomalous frames against every normal frame.

    One number per mode shows which failures a detector sees and which it
    misses (a failure by missing motion scores differently from a fall);
    normal frames of all trials, failed ones included, are the negatives, as
    in the pooled metric.
    """
    mode_of_frame = np.concatenate([np.full(len(lab), m or "", dtype=object)
                                    for lab, m in zip(data.labels, data.failure_modes)]) if data.labels else \
        np.zeros(0, dtype=object)
    out: dict[str, dict[str, Any]] = {}
    for mode in sorted({m for m in data.failure_modes if m}):
        chosen = ~labels | (mode_of_frame == mode)
        positives = labels & chosen
        if not positives.any():
            continue
        entry: dict[str, Any] = frame_metrics(labels[chosen], scores[chosen])
        entry["trials"] = sum(m == mode for m in data.failure_modes)
        entry["anomalous_frames"] = int(positives.sum())
        out[mode] = entry
    return out


def _svg_curves(curves: dict[str, tuple[np.ndarray, np.ndarray]], title: str, xlabel: str, ylabel: str,
                path: Path, diagonal: bool) -> None:
    """A plain SVG line chart (x and y in [0, 1])."""
    w, h, m = 520, 420, 50
    colours = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#000000"]
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h + 20 * len(curves)}" '
             f'font-family="sans-serif" font-size="12">',
             f'<rect x="{m}" y="{m // 2}" width="{w - 2 * m}" height="{h - 2 * m}" fill="none" stroke="#444"/>',
             f'<text x="{w / 2}" y="16" text-anchor="middle">{title}</text>',
             f'<text x="{w / 2}" y="{h - 12}" text-anchor="middle">{xlabel}</text>',
             f'<text x="14" y="{h / 2}" transform="rotate(-90 14 {h / 2})" text-anchor="middle">{ylabel}</text>']

    def xy(x: float, y: float) -> str:
        return f"{m + x * (w - 2 * m):.1f},{m // 2 + (1 - y) * (h - 2 * m):.1f}"

    if diagonal:
        parts.append(f'<polyline points="{xy(0, 0)} {xy(1, 1)}" stroke="#aaa" stroke-dasharray="4" fill="none"/>')
    for k in range(0, 11, 2):
        parts.append(f'<text x="{m + k / 10 * (w - 2 * m):.0f}" y="{h - m // 2 - 8}" '
                     f'text-anchor="middle">{k / 10:.1f}</text>')
        parts.append(f'<text x="{m - 6}" y="{m // 2 + (1 - k / 10) * (h - 2 * m) + 4:.0f}" '
                     f'text-anchor="end">{k / 10:.1f}</text>')
    for i, (name, (x, y)) in enumerate(curves.items()):
        colour = colours[i % len(colours)]
        step = max(1, len(x) // 800)
        pts = " ".join(xy(float(a), float(b)) for a, b in zip(x[::step], y[::step]))
        parts.append(f'<polyline points="{pts}" stroke="{colour}" stroke-width="1.5" fill="none"/>')
        parts.append(f'<text x="{m}" y="{h + 14 + 20 * i}" fill="{colour}">{name}</text>')
    parts.append("</svg>")
    write_text(path, "\n".join(parts))


def write_plots(data: Collected, metrics: dict[str, dict[str, Any]], out: Path) -> list[str]:
    """ROC and precision-recall curves of every score as ``out/roc.svg`` and ``out/pr.svg``; the names written."""
    labels = np.concatenate(data.labels)
    roc, pr = {}, {}
    if labels.any() and not labels.all():
        for key in [*data.names, FUSED]:
            scores = np.concatenate(data.normalised[key])
            if not np.isfinite(scores).any():
                continue
            fpr, tpr, _ = roc_curve(labels, scores)
            precision, recall, _ = pr_curve(labels, scores)
            roc[f"{key} (AUC {metrics[key]['frame_auc_roc']:.3f})"] = (fpr, tpr)
            pr[f"{key} (AP {metrics[key]['frame_auc_pr']:.3f})"] = (recall, precision)
    written = []
    if roc:
        _svg_curves(roc, "ROC, frame level", "false-positive rate", "true-positive rate", out / "roc.svg", True)
        _svg_curves(pr, "Precision-recall, frame level", "recall", "precision", out / "pr.svg", False)
        written = ["roc.svg", "pr.svg"]
    return written


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value



@dataclass
class Evaluation:
    """What :func:`evaluate_task` computed and wrote."""

    metrics: dict[str, dict[str, Any]]  # per detector instance and "fused"
    summary: dict[str, Any]  # metrics.json as written (counts, split, plots, then the metrics)
    out: Path
    split: str | None
    n_trials: int
    failed: list[TrialProblem] = field(default_factory=list)  # trials skipped: they failed to load or monitor

    @property
    def metrics_path(self) -> Path:
        return self.out / METRICS_FILE


def evaluate_task(task: TaskModel, trials_dir: str | Path, models_dir: str | Path, out: str | Path, *,
                  split: str | None = None, detectors: Sequence[str] | None = None,
                  progress: bool = True, fail_fast: bool = False, engine: Engine = SERIAL, resume: bool = False,
                  cache: str | Path | bool | None = None) -> Evaluation:
    """Monitor the labelled trials of ``trials_dir`` with the fitted models and write the metrics to ``out``.

    ``split``: the split of split.json to evaluate (default: ``test`` when
    the dataset has a split.json, else every trial). ``detectors``: only
    these fitted detectors. ``engine``: where the trials run
    (:mod:`taskmon.pipeline.engine`; the metrics do not depend on it).
    Each trial's scores are written to ``OUT/trials/`` as it finishes and
    the metrics are computed from those files; ``resume`` keeps the files
    of an interrupted run of the same models and trials. ``cache``: the
    disk feature cache (:func:`taskmon.features.disk.open_cache`: None the
    default location, ``False`` none).
    """
    trials_dir, out = Path(trials_dir), Path(out)
    models = load_models(models_dir, task, only=detectors or None)
    if not models.detectors:
        raise TaskmonError(f"{models_dir}: no fitted detectors to evaluate")
    if split is None and (trials_dir / "split.json").exists():
        split = "test"
    paths = trial_paths([trials_dir], split)
    if not paths:
        raise TaskmonError(f"{trials_dir}: no trials found" + (f" in split {split!r}" if split else ""))
    from taskmon.features.disk import open_cache

    disk = open_cache(cache)
    with output_lock(out, "taskmon eval"):
        scores_dir = _prepare_scores_dir(out, models, Path(models_dir), paths, resume)
        data, trials = collect(task, models, paths, progress=progress, fail_fast=fail_fast, engine=engine,
                               scores_dir=scores_dir, resume=resume, cache=disk)
        return _evaluate(task, trials_dir, models, paths, out, split, data, trials)


def _evaluate(task: TaskModel, trials_dir: Path, models: Models, paths: Sequence[Path], out: Path,
              split: str | None, data: Collected, trials: Sequence[Trial]) -> Evaluation:
    if not data.trials:
        raise TaskmonError(f"{trials_dir}: none of the {len(paths)} trials could be evaluated: "
                           + "; ".join(p.line() for p in data.skipped[:3]))
    metrics = compute_metrics(data)
    for detector in models.detectors:
        try:
            extra = detector.evaluate(trials)
        except Exception as exc:  # noqa: BLE001 - one detector's extra metrics must not sink the evaluation
            extra = {"error": f"{type(exc).__name__}: {exc}"}
            log.debug("%s: evaluate() failed: %s", detector.instance_name, extra["error"])
        if extra:
            metrics[detector.instance_name]["evaluate"] = extra
    out.mkdir(parents=True, exist_ok=True)
    plots = write_plots(data, metrics, out)
    summary = {"format": "taskmon-eval", "task": task.task, "trials": str(trials_dir), "split": split,
               "n_trials": len(data.trials), "n_failed_trials": int(sum(data.failed)),
               "n_frames": int(sum(len(lab) for lab in data.labels)),
               "n_anomalous_frames": int(sum(int(lab.sum()) for lab in data.labels)),
               "detectors": list(data.names), "plots": plots,
               "failed_trials": [p.to_json() for p in data.skipped], **metrics}
    write_text(out / METRICS_FILE, json.dumps(_json_safe(summary), indent=1))
    arrays: dict[str, np.ndarray] = {"labels": np.concatenate(data.labels), "trial_names": np.array(data.trials),
                                     "trial_index": np.concatenate([np.full(len(lab), i) for i, lab in
                                                                    enumerate(data.labels)])}
    for key in [*data.names, FUSED]:
        arrays[f"normalised/{key}"] = np.concatenate(data.normalised[key])
        arrays[f"raw/{key}"] = np.concatenate(data.raw[key])
    write_with(out / SCORES_FILE, lambda tmp: np.savez_compressed(tmp, **arrays))
    log.debug("wrote %s and %s", out / METRICS_FILE, out / SCORES_FILE)
    return Evaluation(metrics=metrics, summary=summary, out=out, split=split, n_trials=len(data.trials),
                      failed=list(data.skipped))


def observable_modes(task: TaskModel, detectors: Sequence[Detector]) -> set[str]:
    """Failure modes whose signatures name something these detectors can report (``signature_names``)."""
    names: set[str] = set()
    for detector in detectors:
        try:
            names |= set(detector.signature_names())
        except Exception:  # noqa: BLE001 - a plugin's listing must not stop the demo
            names.add(detector.instance_name)
    return {m.name for m in task.failure_modes if names.intersection(m.signatures)}
