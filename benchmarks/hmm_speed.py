"""HMM detector speed: per-frame online scoring vs re-scoring the prefix with hmmlearn, and fit time.

1. Per-frame cost of the scaled forward recursion (:class:`OnlineForward.step`) against the only
   way hmmlearn offers to get the same number: ``GaussianHMM.score`` on the whole prefix, at
   prefix lengths 100, 300 and 600 frames. Medians over repeated frames; the ratio is
   baseline / online, measured in the same process.
2. Per-frame cost of the whole detector (features, normalisation, forward step, progress bin,
   evidence) through ``score_frame`` on a synthetic three-action trial.
3. Fit time of one Baum-Welch fit (30 iterations at most) on 50 trials x 600 frames, 14 features
   (the BIRL wrench + gripper + joint speed width), with 5 to 10 states.

    python benchmarks/hmm_speed.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np
from hmmlearn.hmm import GaussianHMM
from taskmon_plugins.hmm.fitting import fit_gaussian_hmm
from taskmon_plugins.hmm.forward import GaussianHMMParams, OnlineForward


def synthetic_sequences(rng: np.random.Generator, n: int, length: int, d: int, k: int) -> list[np.ndarray]:
    means = rng.normal(0, 2, (k, d))
    out = []
    for _ in range(n):
        states = np.minimum((np.arange(length) * k) // length + (rng.random(length) < 0.05), k - 1)
        out.append(means[states] + rng.normal(0, 1, (length, d)))
    return out


def per_frame_costs(k: int, d: int, repeats: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    seqs = synthetic_sequences(rng, 5, 600, d, k)
    model = GaussianHMM(n_components=k, covariance_type="diag", n_iter=5, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(np.concatenate(seqs), [len(s) for s in seqs])
    params = GaussianHMMParams.from_hmmlearn(model)
    x = seqs[0]
    forward = OnlineForward(params)
    online = []
    for _ in range(repeats):
        forward.reset()
        for t in range(len(x)):
            begin = time.perf_counter()
            forward.step(x[t])
            online.append(time.perf_counter() - begin)
    result = {"online_us": float(np.median(online) * 1e6)}
    for prefix in (100, 300, 600):
        times = []
        for _ in range(max(5, repeats * 5)):
            begin = time.perf_counter()
            model.score(x[:prefix])
            times.append(time.perf_counter() - begin)
        result[f"rescore_{prefix}_us"] = float(np.median(times) * 1e6)
        result[f"ratio_{prefix}"] = result[f"rescore_{prefix}_us"] / result["online_us"]
    return result


def detector_cost(quick: bool) -> float:
    """Median seconds of HMMDetector.score_frame per frame, on a synthetic trial."""
    sys.path.insert(0, "tests")
    from taskmon_plugins.hmm.detector import HMMDetector
    from test_hmm import make_task, make_trial

    from taskmon.detectors.contract import replay

    rng = np.random.default_rng(1)
    trials = [make_trial(rng, f"n{i}") for i in range(6)]
    detector = HMMDetector(make_task(), {"n_states": 5, "n_iter": 10, "cv_folds": 2})
    detector.fit(trials)
    detector.calibrate(trials)
    probe = make_trial(rng, "probe")
    original = detector.score_frame
    costs: list[float] = []

    def timed(context):  # type: ignore[no-untyped-def]
        begin = time.perf_counter()
        out = original(context)
        costs.append(time.perf_counter() - begin)
        return out

    detector.score_frame = timed  # type: ignore[method-assign]
    for _ in range(1 if quick else 3):
        for _ in replay(detector, probe):
            pass
    return float(np.median(costs))


def fit_times(states: list[int], n_trials: int, length: int, d: int) -> dict[int, dict[str, float]]:
    rng = np.random.default_rng(2)
    out = {}
    for k in states:
        seqs = synthetic_sequences(rng, n_trials, length, d, k)
        begin = time.perf_counter()
        fitted = fit_gaussian_hmm(seqs, k, seed=0, n_iter=30)
        converged = time.perf_counter() - begin
        begin = time.perf_counter()
        full = fit_gaussian_hmm(seqs, k, seed=0, n_iter=30, tol=-np.inf)  # never converges: all 30 iterations
        out[k] = {"seconds": converged, "baum_welch_seconds": fitted.seconds, "iterations": fitted.iterations,
                  "seconds_30_iterations": time.perf_counter() - begin, "iterations_full": full.iterations}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, states 5 and 10 only")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    d = 14
    results: dict = {"features": d}
    for k in (5, 10):
        r = per_frame_costs(k, d, 2 if args.quick else 5)
        results[f"per_frame_k{k}"] = r
        print(f"K={k:2d} D={d}: online step {r['online_us']:.1f} us/frame; hmmlearn re-score of the prefix "
              + ", ".join(f"{p} frames {r[f'rescore_{p}_us']:.0f} us (x{r[f'ratio_{p}']:.0f})" for p in (100, 300, 600)))
    cost = detector_cost(args.quick)
    results["detector_score_frame_us"] = cost * 1e6
    print(f"HMMDetector.score_frame (features + forward + evidence): {cost * 1e6:.0f} us/frame median")
    states = [5, 10] if args.quick else [5, 6, 7, 8, 9, 10]
    fits = fit_times(states, 50, 600, d)
    results["fit_50x600"] = {str(k): v for k, v in fits.items()}
    for k, v in fits.items():
        print(f"fit 50 trials x 600 frames, {d} features, {k:2d} states: {v['seconds']:.2f} s "
              f"({v['iterations']} Baum-Welch iterations to converge); {v['seconds_30_iterations']:.2f} s for "
              f"{v['iterations_full']} iterations")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
