"""FINO-Net / FAILURE dataset clips: one GIF (or video) per trial, no sensors.

The fixture clips are named ``{task}_{s|f}.gif`` (success / failure), about
10 fps. The full dataset names trials by number and lists their labels in
``annotation.zip`` (``{task}_annotation.txt`` with ``name,label`` rows, 1 =
failure). The label comes from that annotation when a zip beside the clip
has a row for it (the clip named ``<name>.gif`` in a folder named after the
task, or ``{task}_{name}.gif``), else from the ``_s``/``_f`` suffix. Outcome
0 is success, 1 failure (the failure_baxter task's one failure mode). A clip
named after a FAILURE task gets ``task: failure_baxter``; any other GIF or
video loads the same way without a task.

Frame times: the GIF's per-frame delay is not exposed by OpenCV, so frames
are 0.1 s apart (the dataset's rate) unless ``fps`` is given.
"""

from __future__ import annotations

import csv
import io
import re
import zipfile
from pathlib import Path

import numpy as np

from taskmon.errors import TrialError
from taskmon.trial.layout import Layout, register_layout
from taskmon.trial.trial import FrameSource, Labels, Trial

FPS = 10.0
CLIP_SUFFIXES = (".gif", ".mp4", ".avi")
TASKS = ("place", "pour", "push", "put_in", "put_on")


def is_clip(path: Path) -> bool:
    path = Path(path)
    return path.is_file() and path.suffix.lower() in CLIP_SUFFIXES and not (
        path.parent.name == "videos" and (path.parent.parent / "annotations").is_dir())  # ARMBench's


def _annotation_label(path: Path) -> tuple[int, str] | None:
    archive = path.parent / "annotation.zip"
    if not archive.exists():
        archive = path.parent.parent / "annotation.zip"
    if not archive.exists():
        return None
    stem = path.stem
    if path.parent.name in TASKS:
        task, name = path.parent.name, stem
    else:
        match = re.fullmatch(r"(" + "|".join(sorted(TASKS, key=len, reverse=True)) + r")_(\d+)", stem)
        if not match:
            return None
        task, name = match.group(1), match.group(2)
    try:
        with zipfile.ZipFile(archive) as zf:
            member = f"{task}_annotation.txt"
            if member not in zf.namelist():
                return None
            text = zf.read(member).decode("utf-8")
    except (zipfile.BadZipFile, OSError, UnicodeDecodeError) as exc:
        raise TrialError(f"{archive}: cannot read the annotation archive ({exc})") from None
    for i, row in enumerate(csv.reader(io.StringIO(text))):
        if i == 0 or len(row) < 2:
            continue
        if row[0].strip() == name:
            try:
                return int(row[1]), f"{archive}:{member}"
            except ValueError:
                raise TrialError(f"{archive}: {member} row {i + 1}: label {row[1]!r} is not 0 or 1") from None
    return None


def load_clip(path: str | Path, fps: float = FPS) -> Trial:
    """A clip as a Trial with video only; labels from annotation.zip or the _s/_f suffix."""
    path = Path(path)
    frames = FrameSource.from_video(path)
    if len(frames) == 0:
        raise TrialError(f"{path}: the clip has no frames")
    found = _annotation_label(path)
    labels = Labels()
    if found is not None:
        labels = Labels(outcome=found[0], outcome_name="failure" if found[0] else "success",
                        extra={"label_source": found[1]})
    elif path.stem.endswith("_s"):
        labels = Labels(outcome=0, outcome_name="success")
    elif path.stem.endswith("_f"):
        labels = Labels(outcome=1, outcome_name="failure")
    times = np.arange(len(frames), dtype=np.float64) / fps
    failure = path.parent.name in TASKS or any(path.stem.startswith(t + "_") for t in TASKS)
    return Trial(name=path.stem, frame_times=times, frames=frames, labels=labels,
                 task="failure_baxter" if failure else None, robot="baxter" if failure else None, path=path)


register_layout(Layout("clip", is_clip, load_clip))
