"""The in-memory trial: one recorded execution of a task.

Every loader (native folders, Bookshelf, ARMBench, FINO-Net, ROS bags) and
the simulator produce a :class:`Trial`. Frames are decoded lazily; sensor
streams keep their own timestamps, and per-frame views are resampled by the
rule of the Handover Failure Detection dataset: the latest reading at or
before each frame time (a frame before the first reading gets NaN).

A trial without video still has ``frame_times``: the clock the monitor ticks
on (for a ROS bag without images, the times of the action signal).
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from taskmon.errors import TrialError

if TYPE_CHECKING:
    from taskmon.task.model import TaskModel

#: Names of the well-known sensor streams.
JOINT_POSITIONS = "joint_positions"
JOINT_VELOCITIES = "joint_velocities"
JOINT_EFFORTS = "joint_efforts"
WRENCH = "wrench"
GRIPPER = "gripper"
TACTILE = "tactile"
WRENCH_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")


@dataclass
class Stream:
    """A timestamped sensor stream: ``values[i]`` was read at ``times[i]``."""

    times: np.ndarray  # (N,) float64 seconds, non-decreasing
    values: np.ndarray  # (N, D) float64
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        values = np.asarray(self.values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        self.values = values
        if len(self.times) != len(self.values):
            raise TrialError(f"stream has {len(self.times)} timestamps but {len(self.values)} readings")

    def __len__(self) -> int:
        return len(self.times)

    @property
    def rate_hz(self) -> float:
        if len(self.times) < 2:
            return float("nan")
        return float((len(self.times) - 1) / max(self.times[-1] - self.times[0], 1e-12))

    def at(self, query_times: np.ndarray) -> np.ndarray:
        """Latest reading at or before each query time; NaN before the first reading."""
        return resample_latest(self.times, self.values, query_times)


def resample_latest(times: np.ndarray, values: np.ndarray, query_times: np.ndarray) -> np.ndarray:
    """The resampling rule of HFD: for each query time the latest reading at or before it."""
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values)
    query = np.asarray(query_times, dtype=np.float64)
    idx = np.searchsorted(times, query, side="right") - 1
    out = np.empty((len(query),) + values.shape[1:], dtype=np.float64)
    valid = idx >= 0
    out[valid] = values[idx[valid]]
    out[~valid] = np.nan
    return out


class FrameSource:
    """Lazily decoded video frames (RGB uint8, H x W x 3).

    Backed by a video file, a list of image files, or an array in memory.
    Sequential access (the monitor's loop) decodes each frame once; random
    access re-seeks. ``len()`` never decodes.
    """

    def __init__(self, count: int, read: Callable[[int], np.ndarray], describe: str = "") -> None:
        self._count = count
        self._read = read
        self.describe = describe

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, index: int) -> np.ndarray:
        if index < 0:
            index += self._count
        if not 0 <= index < self._count:
            raise IndexError(f"frame {index} out of range (0..{self._count - 1}) in {self.describe}")
        return self._read(index)

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(self._count):
            yield self[i]

    @classmethod
    def from_array(cls, frames: np.ndarray, describe: str = "array") -> FrameSource:
        frames = np.asarray(frames)
        return cls(len(frames), lambda i: frames[i], describe)

    @classmethod
    def from_images(cls, paths: Sequence[Path]) -> FrameSource:
        import cv2

        paths = list(paths)

        def read(i: int) -> np.ndarray:
            image = cv2.imread(str(paths[i]), cv2.IMREAD_COLOR)
            if image is None:
                raise TrialError(f"{paths[i]}: cannot decode image")
            return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

        return cls(len(paths), read, str(paths[0].parent) if paths else "images")

    @classmethod
    def from_video(cls, path: Path, count: int | None = None) -> FrameSource:
        reader = _VideoReader(Path(path))
        n = reader.count if count is None else count
        return cls(n, reader.read, str(path))


#: every open video reader, so a forked worker can let go of the decoders it inherited
_OPEN_READERS: weakref.WeakSet[_VideoReader] = weakref.WeakSet()
#: decoders a forked child inherited: kept alive and never released there, since freeing one waits for
#: decoding threads that exist only in the parent (a hang); the child's readers reopen their videos
_INHERITED_CAPTURES: list[Any] = []


def _let_go_of_inherited_videos() -> None:
    for reader in list(_OPEN_READERS):
        if reader._capture is not None:
            _INHERITED_CAPTURES.append(reader._capture)
            reader._capture = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_let_go_of_inherited_videos)


class _VideoReader:
    """Keeps one cv2.VideoCapture open and reads forward; seeks only when asked to go back.

    Safe across ``fork``: a forked process reopens the video instead of using
    (or freeing) the parent's decoder.
    """

    def __init__(self, path: Path) -> None:
        import cv2

        self.path = path
        if not path.exists():
            raise TrialError(f"{path}: video file is missing")
        capture = cv2.VideoCapture(str(path))
        if not capture.isOpened():
            raise TrialError(f"{path}: cannot open the video (unsupported or corrupt file)")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0:  # GIFs and some containers do not report a count: count by decoding once
            count = 0
            while capture.grab():
                count += 1
            capture.release()
            capture = cv2.VideoCapture(str(path))
        self.count = count
        self._capture: Any = capture
        self._next = 0
        self._last: tuple[int, np.ndarray] | None = None
        _OPEN_READERS.add(self)

    def read(self, index: int) -> np.ndarray:
        import cv2

        if self._last is not None and self._last[0] == index:
            return self._last[1]
        if self._capture is None:  # after a fork: a decoder of this process's own
            self._capture = cv2.VideoCapture(str(self.path))
            self._next = 0
        if index != self._next:
            if index < self._next:
                self._capture.release()
                self._capture = cv2.VideoCapture(str(self.path))
                self._next = 0
            while self._next < index:
                if not self._capture.grab():
                    raise TrialError(f"{self.path}: video ends before frame {index}")
                self._next += 1
        ok, image = self._capture.read()
        if not ok:
            raise TrialError(f"{self.path}: cannot decode frame {index} (video shorter than its timestamps?)")
        self._next = index + 1
        rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        self._last = (index, rgb)
        return rgb


@dataclass
class Labels:
    """Ground truth of a trial, when known.

    ``outcome`` is 0 for nominal, otherwise a failure mode's ``class_id``.
    ``anomalies`` are inclusive frame ranges [start, end] (Bookshelf style).
    """

    outcome: int | None = None
    outcome_name: str | None = None
    anomalies: list[tuple[int, int]] = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    @property
    def is_nominal(self) -> bool | None:
        if self.outcome is None:
            return None if not self.anomalies else False
        return self.outcome == 0

    def frame_mask(self, n_frames: int) -> np.ndarray:
        """Boolean (n_frames,) mask of anomalous frames."""
        mask = np.zeros(n_frames, dtype=bool)
        for start, end in self.anomalies:
            mask[max(0, start): min(n_frames, end + 1)] = True
        return mask


@dataclass
class Trial:
    """One execution of a task, with everything recorded and its ground truth."""

    name: str
    frame_times: np.ndarray  # (M,) float64 seconds, strictly increasing
    frames: FrameSource | None = None
    streams: dict[str, Stream] = field(default_factory=dict)
    joint_names: tuple[str, ...] = ()
    actions: np.ndarray | None = None  # (M,) int action id per frame
    actions_predicted: bool = False  # True when the timeline came from a predictor
    action_confidence: np.ndarray | None = None  # (M,) when predicted
    human_actions: np.ndarray | None = None  # (M,) int
    camera_poses: np.ndarray | None = None  # (M, 4, 4) camera pose in the robot base frame
    camera_info: dict | None = None  # {"K": 3x3, "width", "height", "camera_frame"}
    object_boxes: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (M, 4) x0 y0 x1 y1, NaN if unseen
    rendered_body: FrameSource | None = None  # Bookshelf: robot body rendered per frame
    labels: Labels = field(default_factory=Labels)
    task: str | None = None
    robot: str | None = None
    path: Path | None = None
    _per_frame_cache: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.frame_times = np.asarray(self.frame_times, dtype=np.float64).reshape(-1)

    # -- sizes and clocks ---------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return len(self.frame_times)

    @property
    def duration(self) -> float:
        return float(self.frame_times[-1] - self.frame_times[0]) if self.n_frames > 1 else 0.0

    @property
    def fps(self) -> float:
        if self.n_frames < 2:
            return float("nan")
        return float((self.n_frames - 1) / max(self.duration, 1e-12))

    @property
    def has_video(self) -> bool:
        return self.frames is not None

    # -- per-frame views ------------------------------------------------------------
    def per_frame(self, stream: str) -> np.ndarray | None:
        """(M, D) view of a stream at the frame times (latest reading at or before), cached."""
        if stream not in self.streams:
            return None
        if stream not in self._per_frame_cache:
            self._per_frame_cache[stream] = self.streams[stream].at(self.frame_times)
        return self._per_frame_cache[stream]

    def joint_index(self, name: str) -> int | None:
        try:
            return self.joint_names.index(name)
        except ValueError:
            return None

    def action_segments(self) -> list[tuple[int, int, int]]:
        """(action id, first frame, last frame inclusive) for each run of equal action ids."""
        if self.actions is None or len(self.actions) == 0:
            return []
        return action_segments(self.actions)

    def frame_of_time(self, t: float) -> int:
        """Index of the latest frame at or before time t (0 before the first frame)."""
        return max(0, int(np.searchsorted(self.frame_times, t, side="right")) - 1)


def action_segments(actions: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of equal values in a per-frame action array: (id, start, end inclusive)."""
    actions = np.asarray(actions)
    if len(actions) == 0:
        return []
    change = np.flatnonzero(np.diff(actions) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change - 1, [len(actions) - 1]])
    return [(int(actions[s]), int(s), int(e)) for s, e in zip(starts, ends)]


def check_action_labels(trial: Trial, task: TaskModel, folder: str | Path | None = None) -> None:
    """Refuse per-frame robot action ids that are not actions of ``task``.

    A label outside the task's ids is a silent wrong result elsewhere: that
    stretch is never tracked as an action of the task. ``folder`` names the
    trial in the error (its ``robot_actions.npy``).

    >>> from taskmon.task import load_task
    >>> task = load_task("handover_r2h")
    >>> trial = Trial(name="t", frame_times=np.arange(3) / 10, actions=np.array([0, 1, 99]))
    >>> try:
    ...     check_action_labels(trial, task, "t")
    ... except TrialError as err:
    ...     print(err)
    t/robot_actions.npy: action id 99 at frame 2 is not an action of task 'handover_r2h' (its ids: 0, 1, 2, 3, 4)
    """
    if trial.actions is None or len(trial.actions) == 0:
        return
    known = sorted(a.id for a in task.actions)
    bad = np.flatnonzero(~np.isin(np.asarray(trial.actions), known))
    if len(bad):
        base = Path(folder) if folder is not None else Path(trial.name)
        raise TrialError(f"{base / 'robot_actions.npy'}: action id {int(trial.actions[bad[0]])} at frame "
                         f"{int(bad[0])} is not an action of task {task.task!r} "
                         f"(its ids: {', '.join(str(i) for i in known)})")
