"""Baum-Welch fitting of one Gaussian HMM with hmmlearn, the number of states given or chosen by BIC.

hmmlearn does the EM; this module only fixes what a monitor needs from it:
a fixed seed (the same trials give the same model), a variance floor in
normalised units (a state that saw a constant signal must not become
infinitely sure of it) and a left-to-right start so that states follow the
action's course instead of a random initialisation.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from taskmon_plugins.hmm.forward import GaussianHMMParams

from taskmon.errors import TaskmonError


@dataclass
class FittedHMM:
    params: GaussianHMMParams
    log_likelihood: float
    bic: float
    seconds: float
    candidates: dict[int, float]  # n_states -> BIC (one entry when the number was given)
    iterations: int = 0  # Baum-Welch iterations until convergence (or n_iter)


def _n_parameters(k: int, d: int) -> int:
    return (k - 1) + k * (k - 1) + 2 * k * d


def _left_to_right_init(sequences: Sequence[np.ndarray], k: int) -> tuple[np.ndarray, np.ndarray]:
    """Means from equal time slices of every sequence (state j ~ the j-th k-th of the action)."""
    d = sequences[0].shape[1]
    sums = np.zeros((k, d))
    sq = np.zeros((k, d))
    counts = np.zeros(k)
    for seq in sequences:
        slices = np.minimum((np.arange(len(seq)) * k) // max(len(seq), 1), k - 1)
        for j in range(k):
            part = seq[slices == j]
            sums[j] += part.sum(axis=0)
            sq[j] += (part * part).sum(axis=0)
            counts[j] += len(part)
    counts = np.maximum(counts, 1.0)
    means = sums / counts[:, None]
    var = np.maximum(sq / counts[:, None] - means * means, 1e-3)
    return means, var


def _finite(model: object) -> bool:
    return all(np.all(np.isfinite(getattr(model, name))) for name in ("startprob_", "transmat_", "means_", "covars_"))


def fit_gaussian_hmm(sequences: Sequence[np.ndarray], n_states: int, seed: int = 0, n_iter: int = 30,
                     min_covar: float = 0.05, tol: float = 1e-2) -> FittedHMM:
    """One Baum-Welch fit on the concatenated sequences (each (T_i, D), normalised)."""
    from hmmlearn.hmm import GaussianHMM

    sequences = [np.asarray(s, dtype=np.float64) for s in sequences if len(s) > 0]
    if not sequences:
        raise TaskmonError("cannot fit an HMM without frames")
    x = np.concatenate(sequences)
    lengths = [len(s) for s in sequences]
    k = int(max(1, min(n_states, len(x) // 4)))
    d = x.shape[1]
    # Dirichlet priors slightly above 1 add pseudo-counts, so a state no frame visits keeps a valid
    # transition row instead of a zero row that turns into NaN on the next iteration.
    model = GaussianHMM(n_components=k, covariance_type="diag", min_covar=min_covar, n_iter=n_iter,
                        tol=tol, random_state=seed, init_params="", params="stmc",
                        startprob_prior=1.0 + 1e-3, transmat_prior=1.0 + 1e-2)
    means, var = _left_to_right_init(sequences, k)
    start = np.full(k, 1e-3)
    start[0] = 1.0
    model.startprob_ = start / start.sum()
    trans = np.full((k, k), 1e-3)
    for j in range(k):
        trans[j, j] += 0.9
        trans[j, min(j + 1, k - 1)] += 0.1
    model.transmat_ = trans / trans.sum(axis=1, keepdims=True)
    model.means_ = means
    model.covars_ = var + min_covar
    begin = time.perf_counter()
    log = logging.getLogger("hmmlearn")  # convergence chatter would flood `taskmon fit`'s output
    level = log.level
    log.setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            model.fit(x, lengths)
            failed = not _finite(model)
        except ValueError:
            failed = True
        finally:
            log.setLevel(level)
    if failed:
        if k > 1:  # degenerate data for this many states (too few distinct frames): try one fewer
            return fit_gaussian_hmm(sequences, k - 1, seed=seed, n_iter=n_iter, min_covar=min_covar, tol=tol)
        raise TaskmonError("Baum-Welch diverged even with one state (constant or non-finite features?)")
    seconds = time.perf_counter() - begin
    params = GaussianHMMParams.from_hmmlearn(model)
    params.covars = np.maximum(params.covars, min_covar)
    loglik = float(model.score(x, lengths))
    bic = -2.0 * loglik + _n_parameters(k, d) * np.log(len(x))
    return FittedHMM(params, loglik, float(bic), seconds, {k: float(bic)}, int(model.monitor_.iter))


def fit_with_bic(sequences: Sequence[np.ndarray], n_states: int | Sequence[int], seed: int = 0,
                 n_iter: int = 30, min_covar: float = 0.05) -> FittedHMM:
    """Fit each candidate number of states and keep the lowest BIC (or the one number given)."""
    candidates = [int(n_states)] if isinstance(n_states, int | np.integer) else [int(k) for k in n_states]
    if not candidates or min(candidates) < 1:
        raise TaskmonError(f"n_states must be a positive integer or a list of them, got {n_states!r}")
    best: FittedHMM | None = None
    bics: dict[int, float] = {}
    seconds = 0.0
    for k in candidates:
        fitted = fit_gaussian_hmm(sequences, k, seed=seed, n_iter=n_iter, min_covar=min_covar)
        bics[k] = fitted.bic
        seconds += fitted.seconds
        if best is None or fitted.bic < best.bic:
            best = fitted
    assert best is not None
    best.candidates = bics
    best.seconds = seconds
    return best
