"""The batch layer: per-trial work of fit, calibration, monitor and eval on worker processes or a Ray cluster.

Every batch command hands its per-trial work to :func:`run_trials`: a
function of ``(shared, item)`` that is the same whatever runs it, the
shared inputs (the task, the fitted models) sent to each worker once, and
the items (trial paths). It yields one :class:`Outcome` per item as the
items finish, in any order (callers that need the serial order sort by
``index``; the results are those of a serial run):

- ``Engine("local", workers=1)``: in this process, one trial after the other;
- ``Engine("local", workers=N)``: a pool of N worker processes on this
  machine (default: its cores);
- ``Engine("ray", address=...)``: tasks on a Ray cluster (``pip install
  'taskmon[ray]'``); without an address, a local Ray instance.

A trial whose work raises becomes a :class:`~taskmon.pipeline.problems.TrialProblem`
(logged as one warning line, the batch goes on); with ``fail_fast`` the
first error stops the batch and is raised. The progress bar counts
finished trials, whichever worker finished them. Ctrl-C stops the workers.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taskmon.errors import TaskmonError
from taskmon.pipeline.problems import TrialProblem, reason_of

log = logging.getLogger(__name__)

ENGINES = ("local", "ray")


class StageError(Exception):
    """An error of one stage of a trial's work (``load``, ``monitor``, ``write``), carried to the parent."""

    def __init__(self, stage: str, reason: str) -> None:
        super().__init__(stage, reason)
        self.stage = stage
        self.reason = reason


def stage(name: str, work: Callable[[], Any]) -> Any:
    """Run ``work()``; an error becomes a :class:`StageError` naming the stage (a TaskmonError keeps its text)."""
    try:
        return work()
    except (KeyboardInterrupt, StageError):
        raise
    except Exception as exc:  # noqa: BLE001 - the batch reports it and goes on
        raise StageError(name, reason_of(exc)) from exc


def default_workers() -> int:
    """The machine's cores (those this process may use)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Engine:
    """Where per-trial work runs: ``local`` (``workers`` processes; 1: in this process) or ``ray``."""

    kind: str = "local"
    workers: int | None = None  # None: the machine's cores (local), the cluster's CPUs (ray)
    address: str | None = None  # ray: the cluster to join (None: start a local instance)

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise TaskmonError(f"--engine: unknown engine {self.kind!r} (known: {', '.join(ENGINES)})")
        if self.workers is not None and self.workers < 1:
            raise TaskmonError(f"--workers: expected a number of worker processes >= 1, got {self.workers}")
        if self.address is not None and self.kind != "ray":
            raise TaskmonError("--address: only with --engine ray")

    @property
    def local_workers(self) -> int:
        return self.workers if self.workers is not None else default_workers()

    def describe(self) -> str:
        if self.kind == "ray":
            return f"ray ({self.address or 'local instance'})"
        n = self.local_workers
        return f"{n} worker process{'es' if n != 1 else ''}" if n > 1 else "this process"


SERIAL = Engine("local", workers=1)


@dataclass
class Outcome:
    """One item's end: its index in the input, the item, and either the result or the problem."""

    index: int
    item: Any
    result: Any = None
    problem: TrialProblem | None = None


def engine_from(kind: str | None = None, workers: int | None = None, address: str | None = None) -> Engine:
    """The engine a command line asks for (``--engine``, ``--workers``, ``--address``)."""
    return Engine(kind or "local", workers, address)


def run_trials(work: Callable[[Any, Any], Any], shared: Any, items: Sequence[Any], *,
               engine: Engine = SERIAL, progress: bool = False, desc: str = "trials",
               fail_fast: bool = False, name_of: Callable[[Any], str] = str,
               cost_of: Callable[[Any], float] | None = None) -> Iterator[Outcome]:
    """``work(shared, item)`` for every item on ``engine``; one :class:`Outcome` per item as it finishes.

    ``work`` must be a module-level function (it is sent to the workers by
    name); an error in it becomes the outcome's ``problem`` (a
    :class:`StageError` gives the stage, anything else counts as ``monitor``),
    or is raised with ``fail_fast``. ``name_of(item)`` names the trial in a
    problem. With ``cost_of`` (e.g. :func:`trial_size`) a pool or a cluster
    takes the costliest items first, so that the batch does not end with one
    long trial on one worker while the others wait; a serial run keeps the
    input order. Either way each outcome's ``index`` is the item's place in
    ``items``.
    """
    from tqdm import tqdm

    items = list(items)
    bar = tqdm(total=len(items), desc=desc, unit="trial", disable=not progress or not items, file=sys.stderr)
    try:
        if engine.kind == "ray":
            outcomes = _run_ray(work, shared, items, engine, fail_fast, name_of, _order(items, cost_of))
        elif engine.local_workers <= 1 or len(items) <= 1:
            outcomes = _run_serial(work, shared, items, fail_fast, name_of)
        else:
            outcomes = _run_pool(work, shared, items, min(engine.local_workers, len(items)), fail_fast, name_of,
                                 _order(items, cost_of))
        for outcome in outcomes:
            if outcome.problem is not None:
                log.warning(outcome.problem.line())
            bar.update(1)
            yield outcome
    finally:
        bar.close()


def _order(items: list[Any], cost_of: Callable[[Any], float] | None) -> list[int]:
    """The indices of ``items`` in the order a pool submits them: costliest first (stable), else as given."""
    if cost_of is None:
        return list(range(len(items)))
    costs = [float(cost_of(item)) for item in items]
    return sorted(range(len(items)), key=lambda i: -costs[i])


def trial_size(item: Any) -> int:
    """Bytes of a trial item's files (a trial folder, or the first path in a tuple item): its cost estimate.

    The frames dominate what a trial costs to replay, and their video file
    dominates its folder. A path that cannot be read counts 0 (it fails in
    its worker, with its own problem line).
    """
    path = next((p for p in (item if isinstance(item, tuple) else (item,)) if isinstance(p, (str, Path))), None)
    if path is None:
        return 0
    total = 0
    try:
        for entry in Path(path).rglob("*"):
            try:
                if entry.is_file():
                    total += entry.stat().st_size
            except OSError:
                continue
    except OSError:
        return 0
    return total


def _call(work: Callable[[Any, Any], Any], shared: Any, item: Any, fail_fast: bool,
          name: str) -> tuple[Any, TrialProblem | None]:
    try:
        return work(shared, item), None
    except KeyboardInterrupt:
        raise
    except StageError as exc:
        if fail_fast:
            raise (exc.__cause__ or exc) from None  # the trial's own error, as a serial run raises it
        return None, TrialProblem(name, exc.stage, exc.reason)
    except Exception as exc:  # noqa: BLE001 - one bad trial must not stop the batch
        if fail_fast:
            raise
        return None, TrialProblem(name, "monitor", reason_of(exc))


def _run_serial(work: Callable[[Any, Any], Any], shared: Any, items: list[Any], fail_fast: bool,
                name_of: Callable[[Any], str]) -> Iterator[Outcome]:
    for index, item in enumerate(items):
        result, problem = _call(work, shared, item, fail_fast, name_of(item))
        yield Outcome(index, item, result, problem)


# -- local process pool ---------------------------------------------------------------------------------
_WORKER_SHARED: dict[str, Any] = {}


def _die_with_parent() -> None:
    """Linux: a worker gets SIGTERM when the run that started it dies (a killed run leaves no orphans)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - without it a worker ends with its trial
        pass


def _worker_start(shared: Any) -> None:
    """In each worker: keep the shared inputs, leave Ctrl-C to the parent, one thread per worker."""
    _WORKER_SHARED["shared"] = shared
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    # torch: one thread, which also keeps a forked worker out of the parent's OpenMP pool (not fork-safe).
    # Not cv2.setNumThreads: reconfiguring OpenCV's pool joins threads that exist only in the parent (a hang).
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            torch.set_num_threads(1)
        except Exception:  # noqa: BLE001 - threads are a speed matter only
            pass


def _worker_call(work: Callable[[Any, Any], Any], item: Any, fail_fast: bool,
                 name: str) -> tuple[Any, TrialProblem | None]:
    return _call(work, _WORKER_SHARED["shared"], item, fail_fast, name)


def _run_pool(work: Callable[[Any, Any], Any], shared: Any, items: list[Any], workers: int, fail_fast: bool,
              name_of: Callable[[Any], str], order: list[int]) -> Iterator[Outcome]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # fork: the workers inherit the loaded models and plugins instead of unpickling them; elsewhere spawn
    ctx = mp.get_context("fork") if hasattr(os, "fork") else mp.get_context()
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_start, initargs=(shared,))
    pending: dict[Any, int] = {}
    queue = iter((i, items[i]) for i in order)
    try:
        # a bounded window of submitted trials: memory does not grow with the number of trials
        for _ in range(workers * 2):
            _submit(pool, pending, queue, work, fail_fast, name_of)
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for future in done:
                index = pending.pop(future)
                result, problem = future.result()
                _submit(pool, pending, queue, work, fail_fast, name_of)
                yield Outcome(index, items[index], result, problem)
    except BaseException:  # an error with fail_fast, Ctrl-C, or the consumer stopped: stop the workers
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        raise
    pool.shutdown(wait=True)


def _submit(pool: Any, pending: dict[Any, int], queue: Iterator[tuple[int, Any]], work: Callable[[Any, Any], Any],
            fail_fast: bool, name_of: Callable[[Any], str]) -> None:
    nxt = next(queue, None)
    if nxt is not None:
        index, item = nxt
        pending[pool.submit(_worker_call, work, item, fail_fast, name_of(item))] = index


# -- Ray -----------------------------------------------------------------------------------------------
def _ray() -> Any:
    try:
        import ray
    except ModuleNotFoundError:
        raise TaskmonError("--engine ray needs the ray package: pip install 'taskmon[ray]'") from None
    return ray


def _run_ray(work: Callable[[Any, Any], Any], shared: Any, items: list[Any], engine: Engine, fail_fast: bool,
             name_of: Callable[[Any], str], order: list[int]) -> Iterator[Outcome]:
    ray = _ray()
    started = False
    if not ray.is_initialized():
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if engine.address:
            options["address"] = engine.address
        elif engine.workers:
            options["num_cpus"] = engine.workers
        try:
            ray.init(**options)
        except Exception as exc:  # noqa: BLE001 - one line, not Ray's traceback
            where = engine.address or "a local instance"
            raise TaskmonError(f"--engine ray: cannot start or join Ray at {where}: {reason_of(exc)}") from None
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_call)
        shared_ref = ray.put(shared)
        window = max(2, int(ray.cluster_resources().get("CPU", 1)) * 2)
        pending: dict[Any, int] = {}
        queue = iter((i, items[i]) for i in order)

        def submit() -> None:
            nxt = next(queue, None)
            if nxt is not None:
                index, item = nxt
                pending[remote.remote(work, shared_ref, item, fail_fast, name_of(item))] = index

        for _ in range(window):
            submit()
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                try:
                    result, problem = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = getattr(exc, "cause", None) or exc  # the trial's own error, not Ray's wrapper
                    if fail_fast:
                        raise cause from None
                    result, problem = None, TrialProblem(name_of(items[index]), "monitor", reason_of(cause))
                submit()
                yield Outcome(index, items[index], result, problem)
    finally:
        if started:
            ray.shutdown()


def trial_name(item: Any) -> str:
    """The name of a trial item in a problem line: its path."""
    return str(item[1] if isinstance(item, tuple) else Path(item))
