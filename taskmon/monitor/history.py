"""Per-frame score timelines in bounded memory, for plots and the report.

A monitor may run for hours; keeping every frame's scores would grow
without end. :class:`ScoreHistory` keeps full resolution up to ``capacity``
samples; when full it halves itself by merging neighbouring samples and
from then on merges twice as many frames into each sample. Merging keeps
the maximum score and the worst level of the merged frames, so an alarm
never disappears from the plot however long the run. Storage is allocated
once, so memory does not grow after the monitor starts.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from taskmon.report.model import ScoreTimeline

LEVELS = ("ok", "stale", "warn", "error")  # merged by taking the worst (highest) one
LEVEL_CODE = {name: i for i, name in enumerate(LEVELS)}


class ScoreHistory:
    """Fused and per-detector normalised scores per frame, decimated past ``capacity`` samples."""

    def __init__(self, detectors: Sequence[str], capacity: int = 20000) -> None:
        if capacity < 2:
            raise ValueError("a score history needs room for at least 2 samples")
        self.detectors = tuple(detectors)
        self.capacity = capacity - capacity % 2
        d = len(self.detectors)
        self._times = np.zeros(self.capacity, dtype=np.float64)
        self._fused = np.full(self.capacity, np.nan, dtype=np.float32)
        self._scores = np.full((self.capacity, d), np.nan, dtype=np.float32)
        self._levels = np.zeros(self.capacity, dtype=np.int8)
        self._n = 0
        self.stride = 1  # frames merged into one stored sample
        self.frames = 0
        # the sample being filled
        self._pending = 0
        self._p_time = 0.0
        self._p_fused = np.float32(np.nan)
        self._p_scores = np.full(d, np.nan, dtype=np.float32)
        self._p_level = 0

    def append(self, time: float, fused: float, scores: Sequence[float], level: str) -> None:
        """Add one frame: ``scores`` in the order of ``detectors`` (NaN for no score)."""
        self.frames += 1
        values = np.asarray(scores, dtype=np.float32)
        code = LEVEL_CODE[level]
        if self._pending == 0:
            self._p_time = float(time)
            self._p_fused = np.float32(fused)
            self._p_scores[:] = values
            self._p_level = code
        else:
            self._p_fused = np.fmax(self._p_fused, np.float32(fused))
            np.fmax(self._p_scores, values, out=self._p_scores)
            self._p_level = max(self._p_level, code)
        self._pending += 1
        if self._pending == self.stride:
            self._flush()

    def _flush(self) -> None:
        i = self._n
        self._times[i] = self._p_time
        self._fused[i] = self._p_fused
        self._scores[i] = self._p_scores
        self._levels[i] = self._p_level
        self._n += 1
        self._pending = 0
        if self._n == self.capacity:
            self._halve()

    def _halve(self) -> None:
        half = self.capacity // 2
        self._times[:half] = self._times[0::2]
        self._fused[:half] = np.fmax(self._fused[0::2], self._fused[1::2])
        self._scores[:half] = np.fmax(self._scores[0::2], self._scores[1::2])
        self._levels[:half] = np.maximum(self._levels[0::2], self._levels[1::2])
        self._fused[half:] = np.nan
        self._scores[half:] = np.nan
        self._n = half
        self.stride *= 2

    def __len__(self) -> int:
        return self._n + (1 if self._pending else 0)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times, fused, scores (S, D), level codes) including the sample being filled."""
        times, fused = self._times[:self._n], self._fused[:self._n]
        scores, levels = self._scores[:self._n], self._levels[:self._n]
        if self._pending:
            times = np.append(times, self._p_time)
            fused = np.append(fused, self._p_fused)
            scores = np.vstack([scores, self._p_scores[None]])
            levels = np.append(levels, np.int8(self._p_level))
        return times, fused, scores, levels

    def timeline(self) -> ScoreTimeline:
        times, fused, scores, levels = self.arrays()

        def as_list(values: np.ndarray) -> list[float | None]:
            return [None if not np.isfinite(v) else round(float(v), 5) for v in values]

        return ScoreTimeline(
            times=[round(float(t), 6) for t in times],
            fused=as_list(fused),
            detectors={name: as_list(scores[:, j]) for j, name in enumerate(self.detectors)},
            levels=[LEVELS[int(c)] for c in levels],  # type: ignore[misc]
            frames_per_sample=self.stride,
        )
