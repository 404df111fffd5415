"""Calls into a detector that can be cut off when they stall.

A detector that hangs (a deadlock in a driver, a network read, an
accidental infinite loop) must not hang the robot's behaviour tree with
it. Python cannot interrupt a running call, so each detector's calls run on
a thread of its own (:class:`CallRunner`) and the monitor waits at most
``stall_after_s`` for the answer: past that it moves on without this
detector's opinion, and while the stalled call is still running the
detector is skipped (calling it again would run two calls into one object
at once). The stalled thread is a daemon: it ends with the process, or
when the call finally returns (its result is then discarded).

One thread hand-off costs a few tens of microseconds per call; with
``stall_after_s=None`` calls run inline on the caller's thread.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass
class _Call:
    function: Callable[..., Any]
    args: tuple[Any, ...]
    done: threading.Event = field(default_factory=threading.Event)
    result: Any = None
    error: BaseException | None = None


class Stalled(Exception):
    """The call did not return within the allowed time (it may still be running)."""


class Busy(Stalled):
    """A call that was cut off earlier is still running: this one was not made."""


class CallRunner:
    """Runs one detector's calls on its own daemon thread, waiting at most ``stall_after_s`` for each."""

    def __init__(self, name: str, stall_after_s: float | None) -> None:
        self.name = name
        self.stall_after_s = stall_after_s
        self._calls: queue.SimpleQueue[_Call | None] | None = None
        self._thread: threading.Thread | None = None
        self._pending: _Call | None = None

    @property
    def busy(self) -> bool:
        """A call that was cut off is still running."""
        return self._pending is not None and not self._pending.done.is_set()

    @staticmethod
    def _loop(calls: queue.SimpleQueue[_Call | None]) -> None:
        while True:
            call = calls.get()
            if call is None:
                return
            try:
                call.result = call.function(*call.args)
            except BaseException as exc:  # noqa: BLE001 - handed back to the caller, which isolates the plugin
                call.error = exc
            finally:
                call.done.set()

    def __call__(self, function: Callable[..., Any], *args: Any) -> Any:
        """``function(*args)`` on the runner's thread; raises what it raised, or :class:`Stalled`."""
        if self.stall_after_s is None:
            return function(*args)
        if self.busy:
            raise Busy(f"{self.name}: still busy with a call that stalled")
        if self._thread is None or self._calls is None or not self._thread.is_alive():
            self._calls = queue.SimpleQueue()  # each thread has its own queue: a stalled one takes no new calls
            self._thread = threading.Thread(target=self._loop, args=(self._calls,), name=f"taskmon-{self.name}",
                                            daemon=True)
            self._thread.start()
        call = _Call(function, args)
        self._pending = call
        self._calls.put(call)
        if not call.done.wait(self.stall_after_s):
            # the stalled thread ends once its call returns; the next call gets a fresh thread
            self._calls.put(None)
            self._thread, self._calls = None, None
            raise Stalled(f"{self.name}: no answer after {self.stall_after_s:g} s")
        self._pending = None
        if call.error is not None:
            raise call.error
        return call.result

    def close(self) -> None:
        """Let the idle thread end (a stalled one ends when its call returns)."""
        if self._calls is not None:
            self._calls.put(None)
        self._thread, self._calls = None, None
