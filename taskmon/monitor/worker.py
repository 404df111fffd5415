"""Step a monitor on its own thread, fed by a bounded queue, so callbacks and behaviour-tree ticks never wait.

:class:`MonitorWorker` takes items (observations, or whatever its ``step``
function takes) with :meth:`~MonitorWorker.submit`, which never blocks: when
the queue is full the **oldest** item is dropped and counted, so the monitor
always works on the most recent inputs and its lag stays bounded. A thread
takes items in order and calls ``step(item)``; its results reach
``on_result`` and :attr:`~MonitorWorker.latest`. The live node
(:mod:`taskmon.ros2.live`) and the asynchronous py_trees guard
(:class:`taskmon.tracking.guard.MonitorGuard` given a worker) use it.

``lag_s`` is how long the last item waited in the queue (wall time, measured
with ``time.monotonic``; the monitor itself never reads the wall clock).
An exception in ``step`` is passed to ``on_error`` and counted; the worker
keeps going.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any


class MonitorWorker:
    """A bounded queue and a thread calling ``step`` on each item (see the module docstring)."""

    def __init__(self, step: Callable[[Any], Any], maxsize: int = 64, *,
                 on_result: Callable[[Any, Any], None] | None = None,
                 on_error: Callable[[Any, BaseException], None] | None = None,
                 name: str = "taskmon-monitor") -> None:
        if maxsize < 1:
            raise ValueError("MonitorWorker: maxsize must be at least 1")
        self.step = step
        self.maxsize = int(maxsize)
        self.on_result = on_result
        self.on_error = on_error
        self._queue: deque[tuple[Any, float]] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self._busy = False
        self.dropped = 0
        self.done = 0
        self.errors = 0
        self.lag_s = 0.0
        self.max_lag_s = 0.0
        self.latest: Any = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, item: Any) -> bool:
        """Queue ``item``; never blocks. Returns False when an older item had to be dropped for it."""
        with self._cond:
            if self._closed:
                raise RuntimeError("MonitorWorker: submit after close")
            kept = True
            while len(self._queue) >= self.maxsize:
                self._queue.popleft()
                self.dropped += 1
                kept = False
            self._queue.append((item, time.monotonic()))
            self._cond.notify()
            return kept

    @property
    def pending(self) -> int:
        with self._cond:
            return len(self._queue) + (1 if self._busy else 0)

    def drain(self, timeout_s: float | None = None) -> bool:
        """Wait until every queued item was stepped; False on timeout."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while self._queue or self._busy:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(left if left is not None else 0.1)
        return True

    def call(self, function: Callable[[], Any], timeout_s: float | None = None) -> Any:
        """Run ``function`` on the worker thread after the queued items (e.g. finishing a report); its result."""
        box: dict[str, Any] = {}
        done = threading.Event()

        def task(_: Any) -> None:
            try:
                box["value"] = function()
            except BaseException as exc:  # noqa: BLE001 - handed back to the caller
                box["error"] = exc
            finally:
                done.set()

        with self._cond:
            if self._closed:
                raise RuntimeError("MonitorWorker: call after close")
            self._queue.append((_Call(task), time.monotonic()))  # a call is never dropped for being old
            self._cond.notify()
        if not done.wait(timeout_s):
            raise TimeoutError("MonitorWorker.call: the worker did not get to the call in time")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def close(self, timeout_s: float | None = 5.0) -> None:
        """Step what is queued, then stop the thread."""
        self.drain(timeout_s)
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closed:
                    self._cond.wait()
                if not self._queue and self._closed:
                    return
                item, queued_at = self._queue.popleft()
                self._busy = True
            try:
                if isinstance(item, _Call):
                    item.function(None)
                    continue
                self.lag_s = time.monotonic() - queued_at
                self.max_lag_s = max(self.max_lag_s, self.lag_s)
                try:
                    result = self.step(item)
                    self.latest = result
                    self.done += 1
                    if self.on_result is not None:
                        self.on_result(item, result)
                except Exception as exc:  # noqa: BLE001 - the worker must keep going
                    self.errors += 1
                    if self.on_error is not None:
                        try:
                            self.on_error(item, exc)
                        except Exception:  # noqa: BLE001
                            pass
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


class _Call:
    """A function queued with :meth:`MonitorWorker.call`."""

    def __init__(self, function: Callable[[Any], None]) -> None:
        self.function = function
