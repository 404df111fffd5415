"""The scaled forward recursion of a Gaussian HMM, one frame at a time.

hmmlearn scores whole sequences only; re-scoring the growing prefix at every
frame would cost O(T K^2) per frame. Keeping the normalised forward vector
and the running sum of log scaling factors gives the prefix log-likelihood
in O(K^2 + K D) per frame, exactly equal (up to rounding) to
``GaussianHMM.score`` on the same prefix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass
class GaussianHMMParams:
    """Parameters of a diagonal-covariance Gaussian HMM as plain arrays (what gets saved)."""

    startprob: np.ndarray  # (K,)
    transmat: np.ndarray  # (K, K) rows sum to 1
    means: np.ndarray  # (K, D)
    covars: np.ndarray  # (K, D) diagonal variances

    @property
    def n_states(self) -> int:
        return int(len(self.startprob))

    @property
    def n_features(self) -> int:
        return int(self.means.shape[1])

    @classmethod
    def from_hmmlearn(cls, model: object) -> GaussianHMMParams:
        covars = np.asarray(model.covars_, dtype=np.float64)  # type: ignore[attr-defined]
        if covars.ndim == 3:  # hmmlearn expands diag covariances to full matrices on read
            covars = np.stack([np.diag(c) for c in covars])
        return cls(np.asarray(model.startprob_, dtype=np.float64).copy(),  # type: ignore[attr-defined]
                   np.asarray(model.transmat_, dtype=np.float64).copy(),  # type: ignore[attr-defined]
                   np.asarray(model.means_, dtype=np.float64).copy(),  # type: ignore[attr-defined]
                   covars.copy())

    def log_emission(self, x: np.ndarray) -> np.ndarray:
        """log N(x | mean_k, diag(covar_k)) for every state k: (K,) for one frame, (T, K) for many."""
        x = np.asarray(x, dtype=np.float64)
        diff = x[..., None, :] - self.means
        return -0.5 * (self.n_features * _LOG_2PI + np.sum(np.log(self.covars), axis=1)
                       + np.sum(diff * diff / self.covars, axis=-1))


class OnlineForward:
    """Filtered state distribution and prefix log-likelihood, updated frame by frame.

    ``alpha`` is p(state_t | x_1..t); ``loglik`` is log p(x_1..t). Emissions
    are exponentiated relative to their maximum, so a frame that is very
    unlikely under every state underflows nothing.
    """

    def __init__(self, params: GaussianHMMParams) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.alpha: np.ndarray | None = None
        self.loglik = 0.0
        self.n = 0

    def step(self, x: np.ndarray) -> float:
        """Absorb one observation; return its log-likelihood increment log p(x_t | x_1..t-1)."""
        log_b = self.params.log_emission(x)
        shift = float(np.max(log_b))
        b = np.exp(log_b - shift)
        prior = self.params.startprob if self.alpha is None else self.alpha @ self.params.transmat
        alpha = prior * b
        total = float(alpha.sum())
        if not total > 0.0:  # impossible under the model (a zero transition): stay finite, very unlikely
            alpha = np.full(self.params.n_states, 1.0 / self.params.n_states)
            increment = shift - 745.0
        else:
            alpha /= total
            increment = shift + math.log(total)
        self.alpha = alpha
        self.loglik += increment
        self.n += 1
        return increment


def prefix_logliks(params: GaussianHMMParams, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Log-likelihood increments (T,) and filtered posteriors (T, K) of a whole sequence.

    The same recursion as :class:`OnlineForward`, with the emissions computed
    for all frames at once (fitting and calibration replay many sequences).
    """
    x = np.asarray(x, dtype=np.float64)
    log_b = params.log_emission(x)
    shift = log_b.max(axis=1)
    b = np.exp(log_b - shift[:, None])
    increments = np.empty(len(x))
    posteriors = np.empty((len(x), params.n_states))
    alpha = params.startprob
    transmat = params.transmat
    for t in range(len(x)):
        a = (params.startprob if t == 0 else alpha @ transmat) * b[t]
        total = a.sum()
        if total > 0.0:
            alpha = a / total
            increments[t] = shift[t] + math.log(total)
        else:
            alpha = np.full(params.n_states, 1.0 / params.n_states)
            increments[t] = shift[t] - 745.0
        posteriors[t] = alpha
    return increments, posteriors
