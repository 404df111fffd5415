"""Action predictors: robot-action timelines for recordings that have none.

Many recordings carry no action timeline (ARMBench, FINO-Net, a bag without
the behaviour tree's state): without one the monitor cannot frame its
scores by action, samplers cannot sample per action and ROIs cannot be
cropped. An :class:`ActionPredictor` learns from a few trials that do have
a timeline and labels the others frame by frame, with a confidence per
frame. Trials it labelled are marked ``actions_predicted = True`` so the
report can say that the boundaries are a model's guess, not the robot's.

Predictors are plugins found through the ``taskmon.action_predictors``
entry-point group, saved like detectors (a JSON file plus safetensors, never
pickle). Core never imports a predictor by name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from taskmon.errors import ModelFileError, PluginError, TrialError
from taskmon.registry import InstalledPlugin, load_plugins, plugin_class
from taskmon.saved_models import (
    LearnedState,
    check_type_and_version,
    read_marked_json,
    read_marked_tensors,
    write_marked,
)
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial, action_segments

PREDICTOR_GROUP = "taskmon.action_predictors"
FORMAT = "taskmon-action-predictor"
FORMAT_VERSION = 1
CONFIG_FILE = "predictor.json"


class ActionPredictor(LearnedState, ABC):
    """Labels each frame of a trial with a robot action id and a confidence in [0, 1].

    Subclasses implement :meth:`fit` and :meth:`predict`; learned arrays go
    through :meth:`state_tensors` / :meth:`load_state_tensors`, small state
    through :meth:`extra_state` / :meth:`load_extra_state`.
    """

    #: Entry-point name (the ``type`` in models.json's ``action_predictor``).
    name: ClassVar[str] = "action_predictor"
    version: ClassVar[str] = "1"

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        self.task = task
        self.config: dict[str, Any] = {**self.default_config(), **dict(config or {})}
        self.fitted = False

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {}

    @abstractmethod
    def fit(self, trials: Sequence[Trial]) -> None:
        """Learn from trials that have a recorded timeline (``trial.actions``)."""

    @abstractmethod
    def predict(self, trial: Trial) -> tuple[np.ndarray, np.ndarray]:
        """(actions (M,) int action ids of the task, confidence (M,) float in [0, 1])."""

    # -- persistence --------------------------------------------------------------
    def save(self, folder: str | Path) -> Path:
        """Write ``folder/predictor.json`` and ``folder/tensors.safetensors``."""
        meta = {"format_version": FORMAT_VERSION, "type": self.name, "version": self.version,
                "task": self.task.task, "config": self.config, "fitted": self.fitted, "state": self.extra_state()}
        return write_marked(folder, CONFIG_FILE, FORMAT, meta, self.state_tensors())

    @classmethod
    def load(cls, folder: str | Path, task: TaskModel) -> ActionPredictor:
        """Load a predictor saved by :meth:`save`; refuse files taskmon did not write."""
        folder = Path(folder)
        meta = read_predictor_meta(folder)
        check_type_and_version(meta, folder / CONFIG_FILE, cls.name, cls.version, "action predictor")
        predictor = cls(task, meta.get("config") or {})
        predictor.fitted = bool(meta.get("fitted", True))
        predictor.load_state_tensors(read_marked_tensors(folder, FORMAT))
        predictor.load_extra_state(meta.get("state") or {})
        return predictor


def read_predictor_meta(folder: Path) -> dict[str, Any]:
    return read_marked_json(Path(folder) / CONFIG_FILE, FORMAT, FORMAT_VERSION, "action-predictor")


# -- discovery ------------------------------------------------------------------------
def installed_action_predictors() -> list[InstalledPlugin]:
    """Every entry point of ``taskmon.action_predictors``, loaded (or with the reason it does not load)."""
    return load_plugins(entry_points(group=PREDICTOR_GROUP), ActionPredictor)


def action_predictor_class(name: str,
                           extra: Mapping[str, type[ActionPredictor]] | None = None) -> type[ActionPredictor]:
    """The predictor class registered under ``name`` (``extra`` first, then entry points)."""
    return plugin_class(installed_action_predictors(), name, "action predictor", extra)


# -- how fit and monitor use a predictor ------------------------------------------------
def trials_with_timeline(trials: Sequence[Trial]) -> list[Trial]:
    """Trials whose action timeline was recorded (not predicted): what a predictor learns from."""
    return [t for t in trials if t.actions is not None and not t.actions_predicted]


def fit_action_predictor(task: TaskModel, trials: Sequence[Trial], type_name: str, folder: str | Path,
                         config: Mapping[str, Any] | None = None,
                         extra: Mapping[str, type[ActionPredictor]] | None = None) -> dict[str, Any]:
    """Train a predictor on the trials with a timeline and save it; returns models.json's entry.

    ``taskmon fit`` calls this when some trials lack a timeline (or when
    asked to), with ``folder = MODELS_DIR/action_predictor``, and stores the
    returned ``{"type": ..., "dir": "action_predictor"}`` under
    ``"action_predictor"`` in models.json.
    """
    labelled = trials_with_timeline(trials)
    if not labelled:
        raise TrialError("cannot train an action predictor: no trial has a recorded action timeline "
                         "(robot_actions.npy)")
    predictor = action_predictor_class(type_name, extra)(task, config)
    predictor.fit(labelled)
    predictor.fitted = True
    predictor.save(folder)
    return {"type": type_name, "dir": Path(folder).name, "trials": len(labelled)}


def load_action_predictor(models_dir: str | Path, entry: Mapping[str, Any] | None, task: TaskModel,
                          extra: Mapping[str, type[ActionPredictor]] | None = None) -> ActionPredictor | None:
    """The predictor named by models.json's ``action_predictor`` entry (None when the entry is null)."""
    if not entry:
        return None
    if "type" not in entry or "dir" not in entry:
        raise ModelFileError(f"{Path(models_dir) / 'models.json'}: action_predictor needs 'type' and 'dir', "
                             f"got {dict(entry)!r}")
    cls = action_predictor_class(str(entry["type"]), extra)
    return cls.load(Path(models_dir) / str(entry["dir"]), task)


def fill_missing_timeline(trial: Trial, predictor: ActionPredictor | None) -> bool:
    """Give a trial without a recorded timeline the predictor's one; True when it did.

    Sets ``trial.actions``, ``trial.actions_predicted = True`` and
    ``trial.action_confidence``. A recorded timeline is never overwritten.
    """
    if trial.actions is not None or predictor is None:
        return False
    actions, confidence = predictor.predict(trial)
    actions = np.asarray(actions, dtype=np.int64).reshape(-1)
    confidence = np.clip(np.asarray(confidence, dtype=np.float64).reshape(-1), 0.0, 1.0)
    if len(actions) != trial.n_frames or len(confidence) != trial.n_frames:
        raise PluginError(f"action predictor {predictor.name!r} returned {len(actions)} actions and "
                          f"{len(confidence)} confidences for trial {trial.name!r} of {trial.n_frames} frames")
    known = {a.id for a in predictor.task.actions}
    bad = sorted(set(np.unique(actions).tolist()) - known)
    if bad:
        raise PluginError(f"action predictor {predictor.name!r} returned action ids {bad} that task "
                          f"{predictor.task.task!r} does not define")
    trial.actions = actions
    trial.actions_predicted = True
    trial.action_confidence = confidence
    return True


def predicted_segments(trial: Trial) -> list[tuple[int, int, int, float]]:
    """(action id, first frame, last frame, mean confidence) per predicted action run.

    What the report's ``ActionReport.predicted.confidence`` shows. For a
    recorded timeline the confidence is 1.
    """
    if trial.actions is None:
        return []
    conf = trial.action_confidence if trial.actions_predicted and trial.action_confidence is not None else None
    return [(a, s, e, 1.0 if conf is None else float(np.mean(conf[s:e + 1])))
            for a, s, e in action_segments(trial.actions)]

