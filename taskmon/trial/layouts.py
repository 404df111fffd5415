"""Recognise a recording's layout and load it into a :class:`Trial`.

Each dataset layout (native, Bookshelf, ARMBench, FINO-Net clips) registers
a detector function and a loader here; :func:`load_trial` tries them in
order. Folders of trials are listed by :func:`find_trials`, honouring a
``split.json`` written by the simulator (``{"train": [...], "val": [...],
"test": [...]}``).
"""

from __future__ import annotations

import json
from pathlib import Path

import taskmon.trial.loaders  # noqa: F401  (the loaders of other datasets register their layouts)
from taskmon.errors import TrialError
from taskmon.trial.layout import LAYOUTS, Layout, register_layout  # noqa: F401  (re-exported)
from taskmon.trial.trial import Trial


def layout_of(path: str | Path) -> Layout | None:
    for layout in LAYOUTS:
        if layout.recognise(Path(path)):
            return layout
    return None


def load_trial(path: str | Path) -> Trial:
    """Load one trial in any supported layout."""
    path = Path(path)
    if not path.exists():
        raise TrialError(f"{path}: no such trial (file or folder does not exist)")
    layout = layout_of(path)
    if layout is None:
        known = ", ".join(layout.name for layout in LAYOUTS)
        raise TrialError(f"{path}: not a trial in any known layout ({known}); a native trial needs "
                         f"head_cam_ts.npy")
    return layout.load(path)


def read_split(folder: str | Path) -> dict[str, list[str]] | None:
    path = Path(folder) / "split.json"
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise TrialError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not all(isinstance(v, list) for v in data.values()):
        raise TrialError(f"{path}: expected {{\"train\": [trial names], \"val\": [...], \"test\": [...]}}")
    return {str(k): [str(n) for n in v] for k, v in data.items()}


def find_trials(folder: str | Path, split: str | None = None) -> list[Path]:
    """Trial paths in a dataset folder (or the folder itself when it is one trial).

    With ``split`` (train, val, test) only the trials named in ``split.json``.
    """
    folder = Path(folder)
    if not folder.exists():
        raise TrialError(f"{folder}: no such folder")
    if layout_of(folder) is not None:
        return [folder]
    splits = read_split(folder)
    if split is not None:
        if splits is None:
            raise TrialError(f"{folder}: asked for the {split!r} split but there is no split.json")
        if split not in splits:
            raise TrialError(f"{folder / 'split.json'}: has no {split!r} split (has {sorted(splits)})")
        paths = [folder / name for name in splits[split]]
        missing = [p for p in paths if not p.exists()]
        if missing:
            raise TrialError(f"{folder / 'split.json'}: names trials that do not exist: "
                             f"{', '.join(p.name for p in missing[:5])}")
        return paths
    found = sorted(p for p in folder.iterdir() if layout_of(p) is not None)
    if not found and (folder / "videos").is_dir():  # a dataset root such as ARMBench's: videos/<id>.mp4
        found = sorted(p for p in (folder / "videos").iterdir() if layout_of(p) is not None)
    if not found:
        raise TrialError(f"{folder}: contains no trials in a known layout")
    return found


def load_trials(folder: str | Path, split: str | None = None) -> list[Trial]:
    return [load_trial(p) for p in find_trials(folder, split)]
