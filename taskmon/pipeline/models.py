"""The models folder: what ``taskmon fit`` writes and ``taskmon monitor`` / ``eval`` read.

::

    MODELS_DIR/models.json     {"format": "taskmon-models", "format_version": 2, "task": <task name>,
                                "detectors": [{"name": <instance>, "type": <plugin>, "dir": "detectors/<instance>"}],
                                "action_predictor": null | {"type": <entry point>, "dir": "action_predictor"},
                                "expected_durations_s": {"<action id>": <seconds>, ...},
                                "fit": {<statistics: trials used, seconds per detector, ...>}}
    MODELS_DIR/detectors/<instance>/detector.json + tensors.safetensors   (Detector.save)
    MODELS_DIR/action_predictor/...                                        (ActionPredictor.save)

A folder taskmon did not write, or wrote for another task, is refused with
a :class:`ModelFileError` that says why, rather than loading whatever is
there: detectors are code plus learned numbers, and the wrong numbers fail
silently.

``expected_durations_s`` holds the learned nominal duration of each action
(:func:`taskmon.tracking.durations.expected_durations` over the nominal
training trials); :func:`load_models` gives them to every detector
(``Detector.expected_durations``) and to the action tracker, so action
progress is the same while fitting and monitoring. Format version 1 kept
them inside the ``fit`` statistics; such a folder is refused with a
:class:`ModelFileError` that asks to refit.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taskmon.atomic import write_text
from taskmon.detectors.contract import Detector
from taskmon.detectors.discovery import detector_class
from taskmon.errors import ModelFileError
from taskmon.monitor.learned import Identification
from taskmon.pipeline.identify import read_identification
from taskmon.task.model import TaskModel

MODELS_FORMAT = "taskmon-models"
MODELS_FORMAT_VERSION = 2
MODELS_FILE = "models.json"
#: The top-level field of models.json with the learned action durations.
DURATIONS_FIELD = "expected_durations_s"

log = logging.getLogger(__name__)


@dataclass
class Models:
    """Loaded models of one task."""

    folder: Path
    task: str
    detectors: list[Detector]
    action_predictor: Any | None = None
    fit: dict[str, Any] = field(default_factory=dict)
    #: Learned nominal duration per action id (models.json's ``expected_durations_s``), for action progress.
    expected_durations: dict[int, float] = field(default_factory=dict)
    #: The learned identifier and confidence calibration (identification.json), when fit wrote them.
    identification: Identification | None = None


def _inside(folder: Path, relative: str, what: str) -> Path:
    path = (folder / relative).resolve()
    if not isinstance(relative, str) or Path(relative).is_absolute() or folder.resolve() not in path.parents:
        raise ModelFileError(f"{folder / MODELS_FILE}: {what} dir {relative!r} must be a folder inside the models dir")
    return path


def prepare_models_dir(folder: str | Path) -> Path:
    """Create the folder, refusing a non-empty one taskmon did not write (before any long fitting)."""
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise ModelFileError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    if (out / MODELS_FILE).exists():
        _check_replaceable(out)
    elif any(out.iterdir()):
        raise ModelFileError(f"{out}: not empty and not a taskmon models dir; choose an empty or new folder")
    return out


def _older_version(data: Any) -> int | None:
    """The format_version of a models.json an older taskmon wrote, else None."""
    if not isinstance(data, dict) or data.get("format") != MODELS_FORMAT:
        return None
    version = data.get("format_version")
    if isinstance(version, int) and not isinstance(version, bool) and version < MODELS_FORMAT_VERSION:
        return version
    return None


def _check_replaceable(folder: Path) -> None:
    """A models dir may be (re)written when taskmon wrote it, by this version or an older one."""
    try:
        older = _older_version(json.loads((folder / MODELS_FILE).read_text(encoding="utf-8")))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        older = None
    if older is None:
        read_models_json(folder)  # raises for anything taskmon did not write
    else:
        log.debug("%s: replacing models of format_version %d", folder / MODELS_FILE, older)


def write_models(folder: str | Path, task: TaskModel, detectors: Sequence[Detector],
                 fit: Mapping[str, Any] | None = None,
                 action_predictor: Mapping[str, Any] | None = None,
                 expected_durations: Mapping[int, float] | None = None) -> Path:
    """Save every detector and write ``models.json``; returns its path (call
    :func:`prepare_models_dir` first to refuse a foreign folder before fitting).

    ``action_predictor`` is the entry returned by
    :func:`taskmon.tracking.predictor.fit_action_predictor` (which saved the
    predictor under ``folder/action_predictor``), or None.
    ``expected_durations`` (seconds per action id) lands in the top-level
    ``expected_durations_s`` field.
    """
    out = Path(folder)
    existing = out / MODELS_FILE
    out.mkdir(parents=True, exist_ok=True)
    if existing.exists():
        _check_replaceable(out)  # refuse to overwrite a foreign folder's file
    entries = []
    for detector in detectors:
        relative = f"detectors/{detector.instance_name}"
        detector.save(out / relative)
        entries.append({"name": detector.instance_name, "type": detector.name, "dir": relative})
    predictor_entry = None
    if action_predictor:
        predictor_entry = {"type": str(action_predictor["type"]), "dir": str(action_predictor["dir"])}
    durations = {str(int(k)): float(v) for k, v in sorted((expected_durations or {}).items())}
    data = {"format": MODELS_FORMAT, "format_version": MODELS_FORMAT_VERSION, "task": task.task,
            "detectors": entries, "action_predictor": predictor_entry, DURATIONS_FIELD: durations,
            "fit": dict(fit or {})}
    write_text(existing, json.dumps(data, indent=1, default=str))
    log.debug("wrote %s (%d detectors)", existing, len(entries))
    return existing


def read_models_json(folder: str | Path) -> dict[str, Any]:
    """Read and check ``models.json``; refuse anything taskmon did not write."""
    folder = Path(folder)
    path = folder / MODELS_FILE
    if not folder.is_dir():
        raise ModelFileError(f"{folder}: no such models dir (run `taskmon fit` first)")
    if not path.exists():
        raise ModelFileError(f"{path}: missing; {folder} is not a models dir written by `taskmon fit`")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != MODELS_FORMAT:
        raise ModelFileError(f"{path}: not a taskmon models file (refusing to load a foreign folder)")
    version = data.get("format_version")
    if _older_version(data) is not None:
        raise ModelFileError(f"{path}: written by an older taskmon (models format_version {version}, this taskmon "
                             f"reads {MODELS_FORMAT_VERSION}); refit the models with `taskmon fit --task TASK "
                             f"--trials DIR --out {folder} --force`")
    if version != MODELS_FORMAT_VERSION:
        raise ModelFileError(f"{path}: unsupported format_version {data.get('format_version')!r} "
                             f"(this taskmon reads {MODELS_FORMAT_VERSION})")
    detectors = data.get("detectors")
    if not isinstance(detectors, list):
        raise ModelFileError(f"{path}: 'detectors' must be a list")
    for i, entry in enumerate(detectors):
        if not isinstance(entry, dict) or not all(isinstance(entry.get(k), str) for k in ("name", "type", "dir")):
            raise ModelFileError(f"{path}: detectors[{i}] needs string 'name', 'type' and 'dir'")
        _inside(folder, entry["dir"], f"detectors[{i}]")
    predictor = data.get("action_predictor")
    if predictor is not None and (not isinstance(predictor, dict) or not isinstance(predictor.get("type"), str)
                                  or not isinstance(predictor.get("dir"), str)):
        raise ModelFileError(f"{path}: 'action_predictor' must be null or {{\"type\": ..., \"dir\": ...}}")
    if not isinstance(data.get("task"), str):
        raise ModelFileError(f"{path}: 'task' must name the task the models were fitted for")
    read_durations(data, path)
    return data


def read_durations(data: Mapping[str, Any], path: Path) -> dict[int, float]:
    """The ``expected_durations_s`` field of a models.json: {action id: seconds}, or a ModelFileError."""
    raw = data.get(DURATIONS_FIELD)
    if not isinstance(raw, dict):
        raise ModelFileError(f"{path}: '{DURATIONS_FIELD}' must be an object of action id to seconds, "
                             f"got {type(raw).__name__}")
    durations: dict[int, float] = {}
    for key, value in raw.items():
        try:
            action_id = int(key)
        except (TypeError, ValueError):
            raise ModelFileError(f"{path}: '{DURATIONS_FIELD}' key {key!r} must be an action id (an integer)") \
                from None
        if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
            raise ModelFileError(f"{path}: '{DURATIONS_FIELD}'[{key!r}] must be seconds (a number >= 0), "
                                 f"got {value!r}")
        durations[action_id] = float(value)
    return durations


def load_models(folder: str | Path, task: TaskModel, only: Sequence[str] | None = None,
                extra: Mapping[str, type[Detector]] | None = None) -> Models:
    """Load the detectors (and action predictor) fitted for ``task``.

    Every loaded detector gets the learned action durations
    (``detector.expected_durations``), as it had them while fitting.
    """
    folder = Path(folder)
    data = read_models_json(folder)
    if data["task"] != task.task:
        raise ModelFileError(f"{folder / MODELS_FILE}: models were fitted for task {data['task']!r}, "
                             f"not {task.task!r}")
    durations = read_durations(data, folder / MODELS_FILE)
    detectors: list[Detector] = []
    names = [e["name"] for e in data["detectors"]]
    if only:
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ModelFileError(f"{folder / MODELS_FILE}: no fitted detector named {unknown[0]!r} "
                                 f"(fitted: {', '.join(names) or 'none'})")
    for entry in data["detectors"]:
        if only and entry["name"] not in only:
            continue
        cls = detector_class(entry["type"], extra)
        detector = cls.load(_inside(folder, entry["dir"], entry["name"]), task)
        detector.instance_name = entry["name"]
        detector.expected_durations = dict(durations)
        detectors.append(detector)
        log.debug("loaded detector %s (%s) from %s", entry["name"], entry["type"], folder / entry["dir"])
    predictor = None
    if data.get("action_predictor"):
        from taskmon.tracking.predictor import load_action_predictor

        _inside(folder, data["action_predictor"]["dir"], "action_predictor")
        predictor = load_action_predictor(folder, data["action_predictor"], task)
    return Models(folder=folder, task=data["task"], detectors=detectors, action_predictor=predictor,
                  fit=dict(data.get("fit") or {}), expected_durations=durations,
                  identification=read_identification(folder))
