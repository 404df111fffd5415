"""Simulated trials and datasets: the Python API behind ``taskmon simulate``.

Determinism: trial ``i`` of a dataset with seed ``s`` draws everything from
``numpy.random.default_rng(SeedSequence([s, i]))``, so a trial does not
depend on how many others are simulated, in which order, or in how many
processes; the same seed gives identical arrays and identical frames.

Which trials fail is decided for the whole dataset (a fraction
``failure_rate`` of the trials, the failure modes taking turns, positions
shuffled with the seed) so every dataset mixes nominal trials with every
simulated failure mode. ``split.json``: train and val hold nominal trials
only (anomaly detection trains on nominal data), test holds the rest of the
nominal trials and every failure.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from taskmon.atomic import atomic_folder, output_lock
from taskmon.errors import TaskmonError
from taskmon.robot.camera import intrinsics_matrix
from taskmon.robot.model import RobotModel
from taskmon.simulator import bookshelf, handover, pick_place, tabletop
from taskmon.simulator.episode import Episode, render_episode
from taskmon.task.loading import load_task, task_path
from taskmon.task.model import TaskModel
from taskmon.trial.native import write_trial
from taskmon.trial.trial import Trial

Planner = Callable[..., Episode]

#: task name -> (planner, simulated failure modes)
SCENARIOS: dict[str, tuple[Planner, tuple[str, ...]]] = {
    "bookshelf_place": (bookshelf.plan, bookshelf.FAILURES),
    "handover_r2h": (handover.plan_r2h, handover.R2H_FAILURES),
    "handover_h2r": (handover.plan_h2r, handover.H2R_FAILURES),
    "armbench_pick_place": (pick_place.plan, pick_place.FAILURES),
    "tabletop_bin_place": (tabletop.plan, tabletop.FAILURES),
}
#: task name -> the bundled robot its scenario is planned for (``bundled:mobile_manipulator`` when not listed)
SCENARIO_ROBOTS: dict[str, str] = {"tabletop_bin_place": "bundled:fixed_arm"}
DEFAULT_ROBOT = "bundled:mobile_manipulator"

_ROBOTS: dict[str, RobotModel] = {}


_TASKS: dict[str, TaskModel] = {}


def _task(task: TaskModel | str | Path) -> TaskModel:
    """The task model; a worker process parses each task file once, not once per trial."""
    if isinstance(task, TaskModel):
        return task
    key = str(task)
    if key not in _TASKS:
        _TASKS[key] = load_task(task)
    return _TASKS[key]


def scenario_of(task: TaskModel) -> tuple[Planner, tuple[str, ...]]:
    if task.task not in SCENARIOS:
        raise TaskmonError(f"task {task.task!r}: the simulator has no scenario for it "
                           f"(simulated tasks: {', '.join(sorted(SCENARIOS))})")
    return SCENARIOS[task.task]


def simulated_failures(task: TaskModel | str | Path) -> list[str]:
    """Failure modes of the task that the simulator can produce (in the YAML's order)."""
    task = _task(task)
    _, known = scenario_of(task)
    return [m.name for m in task.failure_modes if m.name in known]


def _robot(task: TaskModel) -> RobotModel:
    """The bundled robot the task's scenario is planned for (its arm is planned in closed form)."""
    spec = task.robot.urdf
    wanted = SCENARIO_ROBOTS.get(task.task, DEFAULT_ROBOT)
    if spec != wanted:
        raise TaskmonError(f"robot.urdf: the simulator's {task.task} scenario is planned for the bundled robot "
                           f"{wanted!r}, not {spec!r}")
    if spec not in _ROBOTS:
        path = task_path(task)
        _ROBOTS[spec] = RobotModel.load(spec, path.parent if path else None)
    return _ROBOTS[spec]


def trial_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def simulate_trial(task: TaskModel | str | Path, rng: np.random.Generator | int = 0, failure: str | None = None,
                   size: tuple[int, int] | None = None, fps: float | None = None, name: str = "trial",
                   video: bool = True, keep_frames: bool | None = None) -> Trial:
    """One simulated trial in memory, frames included (``video`` False: no images are drawn, which is
    much faster; every other array is identical to the one with video). ``keep_frames=False`` is
    the older spelling of ``video=False``.

    ``failure`` is None (nominal) or a failure mode name of the task that the
    simulator produces (:func:`simulated_failures`); ``size`` is (width,
    height), default the task camera's; ``fps`` defaults to the camera's.
    """
    if keep_frames is not None:
        video = video and keep_frames
    trial, _ = _simulate(task, rng, failure, size, fps, name, keep_frames=True, render=video)
    return trial


def _simulate(task: TaskModel | str | Path, rng: np.random.Generator | int, failure: str | None,
              size: tuple[int, int] | None, fps: float | None, name: str,
              keep_frames: bool = True, render: bool = True) -> tuple[Trial, np.ndarray | None]:
    task = _task(task)
    planner, known = scenario_of(task)
    if failure is not None and failure != "nominal":
        if failure not in known:
            raise TaskmonError(f"failure {failure!r}: the {task.task} simulator produces {', '.join(known)}")
        if task.failure_mode_by_name(failure) is None:
            raise TaskmonError(f"failure {failure!r} is not a failure mode of task {task.task!r} "
                               f"(its failure modes: {', '.join(m.name for m in task.failure_modes)})")
    else:
        failure = None
    camera = task.robot.camera
    if camera is None:
        raise TaskmonError(f"task {task.task!r}: robot.camera is required to simulate video")
    width, height = size or (camera.width, camera.height)
    if width < 16 or height < 16:
        raise TaskmonError(f"image size {width}x{height} is too small (at least 16x16)")
    fps = float(fps or camera.fps)
    K = intrinsics_matrix(task, width, height)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(int(rng))
    robot = _robot(task)
    episode = planner(robot, gen, failure, K, width, height)
    for action, _, _ in episode.actions:
        if task.action_by_name(action) is None:
            raise TaskmonError(f"task {task.task!r} has no action {action!r}, which the simulator's scenario "
                               f"needs (actions: {', '.join(a.name for a in task.actions)})")
    for human, _, _ in episode.human_actions or []:
        if human not in {h.name for h in task.human_actions}:
            raise TaskmonError(f"task {task.task!r} has no human action {human!r} (human_actions)")
    return render_episode(episode, task, robot, K, width, height, fps, gen, name, keep_frames, render)


def plan_outcomes(task: TaskModel, n: int, seed: int, failure_rate: float) -> list[str | None]:
    """Failure mode (or None) of each of ``n`` trials: failures take turns, positions shuffled by the seed."""
    if not 0.0 <= failure_rate <= 1.0:
        raise TaskmonError(f"--failure-rate must be between 0 and 1, got {failure_rate}")
    modes = simulated_failures(task)
    n_fail = int(round(failure_rate * n)) if modes else 0
    outcomes: list[str | None] = [modes[i % len(modes)] for i in range(n_fail)] + [None] * (n - n_fail)
    order = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED])).permutation(n)
    return [outcomes[i] for i in order]


#: shares of the nominal trials that make_split puts in train and val
TRAIN_SHARE, VAL_SHARE = 0.6, 0.15
#: fraction of simulated trials with a failure unless asked otherwise
DEFAULT_FAILURE_RATE = 0.5


def make_split(names: list[str], outcomes: list[str | None], seed: int) -> dict[str, list[str]]:
    """train/val: nominal only (about 60 % / 15 % of the nominal trials); test: the other nominal and all failures."""
    nominal = [n for n, o in zip(names, outcomes) if o is None]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5B17]))
    nominal = [nominal[i] for i in rng.permutation(len(nominal))]
    n_train = int(round(TRAIN_SHARE * len(nominal)))
    n_val = int(round(VAL_SHARE * len(nominal)))
    train, val = sorted(nominal[:n_train]), sorted(nominal[n_train:n_train + n_val])
    test = sorted(set(names) - set(train) - set(val))
    return {"train": train, "val": val, "test": test}


def _write_one(job: tuple) -> tuple[str, str, int]:
    task_ref, index, seed, failure, size, fps, out = job
    task = _task(task_ref)
    name = f"trial_{index:04d}"
    trial, frames = _simulate(task, trial_rng(seed, index), failure, size, fps, name, keep_frames=False)
    write_trial(trial, Path(out) / name, video_fps=fps or (task.robot.camera.fps if task.robot.camera else 30.0),
                frames=frames)
    return name, trial.labels.outcome_name or "nominal", trial.n_frames


def simulate_dataset(task: TaskModel | str | Path, n: int, seed: int, out: str | Path,
                     failure_rate: float = DEFAULT_FAILURE_RATE,
                     size: tuple[int, int] | None = None, fps: float | None = None, workers: int | None = None,
                     progress: bool = False, force: bool = False) -> dict:
    """Write ``n`` trial folders and ``split.json`` under ``out``; returns a summary (outcome counts, frames).

    ``out`` is written whole under a temporary name and renamed into place
    when every trial is written, while holding ``out``'s lock
    (:func:`taskmon.atomic.output_lock`: a second run into the same folder
    is refused). An existing non-empty ``out`` is refused unless ``force``,
    which replaces it whole.
    """
    task_model = _task(task)
    scenario_of(task_model)
    if n < 1:
        raise TaskmonError(f"--trials must be at least 1, got {n}")
    out = Path(out)
    outcomes = plan_outcomes(task_model, n, seed, failure_rate)
    with output_lock(out, f"taskmon simulate --task {task_model.task} --trials {n} --seed {seed}"):
        with atomic_folder(out, replace=force) as tmp:
            results, split = _write_dataset(task_model, outcomes, seed, tmp, size, fps, workers, progress)
    counts: dict[str, int] = {}
    for _, outcome, _ in results:
        counts[outcome] = counts.get(outcome, 0) + 1
    return {"trials": n, "frames": int(sum(r[2] for r in results)), "outcomes": counts,
            "split": {k: len(v) for k, v in split.items()}, "out": str(out)}


def _write_dataset(task_model: TaskModel, outcomes: list[str | None], seed: int, out: Path,
                   size: tuple[int, int] | None, fps: float | None, workers: int | None,
                   progress: bool) -> tuple[list[tuple[str, str, int]], dict[str, list[str]]]:
    n = len(outcomes)
    source = task_path(task_model)
    task_ref: TaskModel | str = str(source) if source is not None else task_model
    jobs = [(task_ref, i, seed, outcomes[i], size, fps, str(out)) for i in range(n)]
    workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    results: list[tuple[str, str, int]] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="trial", desc=f"simulate {task_model.task}")
    if workers > 1 and n > 1:
        import multiprocessing as mp

        ctx = mp.get_context("fork") if hasattr(os, "fork") else mp.get_context()
        with ctx.Pool(workers) as pool:
            for r in pool.imap(_write_one, jobs):
                results.append(r)
                if bar:
                    bar.update()
    else:
        for job in jobs:
            results.append(_write_one(job))
            if bar:
                bar.update()
    if bar:
        bar.close()
    names = [r[0] for r in results]
    split = make_split(names, outcomes, seed)
    (out / "split.json").write_text(json.dumps(split, indent=1))
    return results, split
