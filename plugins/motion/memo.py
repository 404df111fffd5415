"""A bounded in-process memo of per-frame motion features, keyed by content.

``taskmon fit`` replays the same trials once per detector and again to
calibrate each one: eight passes over every frame for the four motion
detectors. Flow, registration and the projected body depend only on the
frames, joint readings and camera poses, so each pass after the first can
reuse them. Keys are digests of the inputs (never a trial's name, which can
repeat across folders); values are stored compactly (float16 flow, packed
masks) within a byte budget (``TASKMON_MOTION_MEMO_MB``, default 1024; 0
disables it), least recently used first out.
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from typing import Any

import numpy as np


def digest(*parts: bytes | np.ndarray | str | None) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for part in parts:
        if part is None:
            h.update(b"\x00none")
        elif isinstance(part, np.ndarray):
            h.update(np.ascontiguousarray(part).tobytes())
            h.update(str(part.shape).encode())
        elif isinstance(part, str):
            h.update(part.encode())
        else:
            h.update(part)
        h.update(b"|")
    return h.digest()


def _size(value: Any) -> int:
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    if isinstance(value, tuple | list):
        return sum(_size(v) for v in value) + 16
    return 64


class Memo:
    def __init__(self, budget_mb: float | None = None) -> None:
        if budget_mb is None:
            budget_mb = float(os.environ.get("TASKMON_MOTION_MEMO_MB", "1024"))
        self.budget = int(budget_mb * 1024 * 1024)
        self._items: OrderedDict[bytes, tuple[Any, int]] = OrderedDict()
        self.used = 0
        self.hits = 0
        self.misses = 0

    def get(self, key: bytes) -> Any | None:
        item = self._items.get(key)
        if item is None:
            self.misses += 1
            return None
        self._items.move_to_end(key)
        self.hits += 1
        return item[0]

    def put(self, key: bytes, value: Any) -> None:
        if self.budget <= 0:
            return
        size = _size(value)
        if size > self.budget:
            return
        if key in self._items:
            self.used -= self._items.pop(key)[1]
        self._items[key] = (value, size)
        self.used += size
        while self.used > self.budget and self._items:
            _, (_, s) = self._items.popitem(last=False)
            self.used -= s

    def clear(self) -> None:
        self._items.clear()
        self.used = 0


MEMO = Memo()
