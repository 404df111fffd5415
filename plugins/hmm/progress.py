"""Progress-conditioned statistics of nominal log-likelihoods (Park et al.) and state occupancy (Fox et al.).

What a nominal log-likelihood looks like changes along an action: contact
transitions are harder to predict than free motion. So the expected value
and spread are kept per progress bin, either by the elapsed fraction of the
action (time bins) or by the most likely HMM state (state-posterior
clusters), and a frame's score is how many spreads it falls below the mean
of its bin: ``(mu_b - loglik) / sigma_b`` (higher = more anomalous).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ProgressStats:
    """mu and sigma of nominal log-likelihood values per bin; the last bin is for overtime (progress >= 1)."""

    mu: np.ndarray  # (B,)
    sigma: np.ndarray  # (B,)
    by: str  # "time" or "states"

    @property
    def n_bins(self) -> int:
        return int(len(self.mu))

    def z(self, loglik: float | np.ndarray, bins: int | np.ndarray) -> float | np.ndarray:
        return (self.mu[bins] - loglik) / self.sigma[bins]


def time_bin(progress: np.ndarray | float, n_bins: int) -> np.ndarray | int:
    """Bins 0..n_bins-1 over progress [0, 1), bin n_bins for overtime."""
    p = np.asarray(progress, dtype=np.float64)
    b = np.clip(np.floor(np.nan_to_num(p, nan=0.0) * n_bins), 0, n_bins).astype(int)
    return int(b) if b.ndim == 0 else b


def fit_progress_stats(values: np.ndarray, bins: np.ndarray, n_bins: int, by: str,
                       sigma_floor: float, min_count: int = 50, relative_floor: float = 0.5) -> ProgressStats:
    """Mean and spread per bin; sparse bins borrow from the nearest filled bin, the pool when none.

    A bin needs ``min_count`` values (the overtime bin of an action whose nominal durations barely
    vary holds a handful of frames: its spread would be far too small), and no bin's spread may
    fall below ``relative_floor`` times the median spread of the action's bins.
    """
    values = np.asarray(values, dtype=np.float64)
    bins = np.asarray(bins, dtype=int)
    ok = np.isfinite(values)
    values, bins = values[ok], bins[ok]
    pooled_mu = float(np.mean(values)) if len(values) else 0.0
    pooled_sd = float(np.std(values)) if len(values) > 1 else 1.0
    mu = np.full(n_bins, np.nan)
    sigma = np.full(n_bins, np.nan)
    for b in range(n_bins):
        v = values[bins == b]
        if len(v) >= min_count:
            mu[b] = float(np.mean(v))
            sigma[b] = float(np.std(v))
    filled = np.flatnonzero(np.isfinite(mu))
    for b in range(n_bins):
        if not np.isfinite(mu[b]):
            if len(filled):
                nearest = filled[np.argmin(np.abs(filled - b))]
                mu[b], sigma[b] = mu[nearest], sigma[nearest]
            else:
                mu[b], sigma[b] = pooled_mu, pooled_sd
    sigma = np.maximum(sigma, relative_floor * float(np.median(sigma)))
    return ProgressStats(mu, np.maximum(sigma, sigma_floor), by)


@dataclass
class OccupancyBounds:
    """Nominal range of frames spent in each state per action execution (Fox et al.)."""

    low: np.ndarray  # (K,)
    high: np.ndarray  # (K,)

    def excess(self, counts: np.ndarray, margin: float, slack: float) -> tuple[float, int]:
        """How far the counts so far exceed the upper bounds, as a fraction of the allowed count; and the state."""
        allowed = self.high * (1.0 + margin) + slack
        ratio = counts / allowed
        k = int(np.argmax(ratio))
        return float(ratio[k] - 1.0), k

    def shortfall(self, counts: np.ndarray, margin: float, slack: float) -> tuple[float, int]:
        """At the end of an action: how far a state's count stayed below its lower bound."""
        required = np.maximum(self.low * (1.0 - margin) - slack, 0.0)
        gap = np.where(required > 0, (required - counts) / np.maximum(required, 1.0), -1.0)
        k = int(np.argmax(gap))
        return float(gap[k]), k
