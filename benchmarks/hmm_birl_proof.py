"""The HMM proof on real data, through the command line: import-bag, fit, monitor.

1. ``taskmon import-bag`` every BIRL fixture bag (day-2 nominal s01..s08, day-1 nominal S02, day-1
   collision A02).
2. Leave-one-out over the day-2 nominal trials: ``taskmon fit`` on seven, ``taskmon monitor`` on
   the eighth; a trial whose report verdict is not ``nominal`` is a false alarm (all detectors of
   the bundled task, fused as it says).
3. ``taskmon fit`` on the eight, ``taskmon monitor`` on S02 and A02: verdict and per-action verdicts.
4. Figures for docs/hmm.md: the per-action HMM log-likelihood (window mean, replayed from the saved
   model) of A02, S02 and the day-2 trials against the nominal band, and the normalised hmm score
   timelines of the two reports.

    python benchmarks/hmm_birl_proof.py --out /tmp/birl_proof [--figures docs/figures] [--skip-loo]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

FIXTURES = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "real" / "birl_baxter_pick_place"
TASK = "birl_pick_place"


def taskmon(*args: str) -> None:
    result = subprocess.run([sys.executable, "-m", "taskmon", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"taskmon {' '.join(args)} failed:\n{result.stdout}\n{result.stderr}")


def import_all(out: Path) -> tuple[list[Path], Path, Path]:
    day2 = []
    for bag in sorted((FIXTURES / "nominal").glob("day2_*.bag")):
        target = out / "trials" / "day2" / bag.stem
        if not target.exists():
            taskmon("import-bag", str(bag), "--mapping", "birl_baxter", "--out", str(target), "--outcome", "0")
        day2.append(target)
    s02, a02 = out / "trials" / "day1" / "day1_S02", out / "trials" / "day1" / "day1_A02"
    if not s02.exists():
        taskmon("import-bag", str(FIXTURES / "nominal" / "day1_S02.bag"), "--mapping", "birl_baxter",
                "--out", str(s02), "--outcome", "0")
    if not a02.exists():
        taskmon("import-bag", str(FIXTURES / "anomalous" / "day1_A02_collision_on_hand.bag"), "--mapping",
                "birl_baxter", "--out", str(a02), "--outcome", "1")
    return day2, s02, a02


def report(folder: Path, trial: str) -> dict:
    return json.loads((folder / trial / "report.json").read_text())


def action_verdicts(rep: dict) -> list[tuple[str, str, float | None]]:
    """(action, verdict, largest normalised hmm score) per action execution of a report."""
    times = np.asarray(rep["scores"]["times"], dtype=float)
    hmm = np.asarray([np.nan if v is None else v for v in rep["scores"]["detectors"].get("hmm", [])], dtype=float)
    out = []
    for a in rep["actions"]:
        inside = (times >= a["start"]) & (times <= a["end"])
        values = hmm[inside] if len(hmm) == len(times) else np.array([])
        best = float(np.nanmax(values)) if values.size and np.any(np.isfinite(values)) else None
        out.append((a["name"], a["verdict"], best))
    return out


def leave_one_out(day2: list[Path], out: Path) -> dict:
    results = {}
    for held in day2:
        fold = out / "loo" / held.name
        train = fold / "train"
        train.mkdir(parents=True, exist_ok=True)
        for other in day2:
            link = train / other.name
            if other != held and not link.exists():
                link.symlink_to(other.resolve(), target_is_directory=True)
        taskmon("fit", "--task", TASK, "--trials", str(train), "--out", str(fold / "models"), "--quiet")
        taskmon("monitor", "--task", TASK, "--trial", str(held), "--models", str(fold / "models"),
                "--out", str(fold / "reports"), "--no-html", "--no-video")
        rep = report(fold / "reports", held.name)
        per_action = action_verdicts(rep)
        results[held.name] = {"verdict": rep["verdict"], "failed_action": rep.get("failed_action"),
                              "hmm_max": max((m for _, _, m in per_action if m is not None), default=None)}
        print(f"LOO {held.name}: verdict {rep['verdict']}, largest hmm score "
              f"{results[held.name]['hmm_max']:.2f}", flush=True)
    alarms = sum(r["verdict"] != "nominal" for r in results.values())
    print(f"leave-one-out false alarms (fused verdict): {alarms}/{len(results)}")
    return {"trials": results, "false_alarms": alarms, "rate": alarms / max(len(results), 1)}


# -- figures (drawn with cv2, already a dependency: no plotting library) ---------------------------------
COLOURS = {"day2": (185, 175, 160), "S02": (180, 119, 31), "A02": (40, 39, 214)}  # BGR


def _line(image: np.ndarray, xs: np.ndarray, ys: np.ndarray, colour: tuple[int, int, int], width: int = 1) -> None:
    import cv2

    ok = np.isfinite(xs) & np.isfinite(ys)
    pts = np.stack([xs[ok], ys[ok]], axis=1).round().astype(np.int32).reshape(-1, 1, 2)
    if len(pts) > 1:
        cv2.polylines(image, [pts], False, colour, width, cv2.LINE_AA)


def _text(image: np.ndarray, text: str, x: float, y: float, scale: float = 0.45) -> None:
    import cv2

    cv2.putText(image, text, (int(x), int(y)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)


def loglik_figure(models: Path, day2: list[Path], s02: Path, a02: Path, path: Path) -> None:
    """Per-action window log-likelihood vs progress, with the nominal mean and mean - 3 sd per bin."""
    import cv2

    from taskmon.detectors.contract import replay
    from taskmon.pipeline.models import load_models
    from taskmon.task import load_task
    from taskmon.trial.layouts import load_trial

    task = load_task(TASK)
    hmm = next(d for d in load_models(models, task).detectors if d.name == "hmm")
    curves: dict[int, list[tuple[str, np.ndarray, np.ndarray]]] = {}
    for kind, folder in [*(("day2", p) for p in day2), ("S02", s02), ("A02", a02)]:
        rows: dict[int, list[tuple[float, float]]] = {}
        for action_id, raw in replay(hmm, load_trial(folder)):
            if raw is not None and action_id is not None:
                rows.setdefault(action_id, []).append((raw.details["progress"], raw.details["loglik"]))
        for action_id, values in rows.items():
            arr = np.asarray(values)
            curves.setdefault(action_id, []).append((kind, arr[:, 0], arr[:, 1]))
    actions = [a for a in task.actions if a.id in curves]
    w, h, pad = 330, 260, 45
    image = np.full((h + 70, w * len(actions), 3), 255, np.uint8)
    for col, action in enumerate(actions):
        x0 = col * w
        stats = hmm.models[hmm._key(action.id)].stats[action.id]
        every = np.concatenate([c[2] for c in curves[action.id]])
        lo = min(float(np.nanpercentile(every, 0.2)), float(np.min(stats.mu - 4 * stats.sigma)))
        hi = float(np.nanmax(every)) + 1.0

        def sx(p: np.ndarray, x0: float = x0) -> np.ndarray:
            return x0 + pad + np.clip(p, 0, 1.2) / 1.2 * (w - pad - 15)

        def sy(v: np.ndarray, lo: float = lo, hi: float = hi) -> np.ndarray:
            return 15 + (hi - np.clip(v, lo, hi)) / (hi - lo) * (h - 30)

        cv2.rectangle(image, (x0 + pad, 15), (x0 + w - 15, h - 15), (0, 0, 0), 1)
        _text(image, f"{hi:.0f}", x0 + 5, 22)
        _text(image, f"{lo:.0f}", x0 + 5, h - 15)
        _text(image, f"{action.name} (progress 0 .. 1.2)", x0 + pad, h + 5, 0.5)
        n_bins = stats.n_bins - 1
        edges = np.repeat(np.arange(stats.n_bins + 1) / n_bins, 2)[1:-1]
        for kind, p, v in sorted(curves[action.id], key=lambda c: c[0] != "day2"):
            _line(image, sx(p), sy(v), COLOURS[kind], 1 if kind == "day2" else 2)
        _line(image, sx(edges), sy(np.repeat(stats.mu, 2)), (0, 0, 0), 2)
        band = sx(edges), sy(np.repeat(stats.mu - 3 * stats.sigma, 2))
        for i in range(0, len(edges) - 1, 2):  # dashed: every other segment
            _line(image, band[0][i:i + 2], band[1][i:i + 2], (0, 0, 0), 1)
    legend = [("day-2 nominal (training)", "day2"), ("day-1 nominal S02", "S02"), ("day-1 collision A02", "A02")]
    for i, (label, kind) in enumerate(legend):
        cv2.line(image, (15 + i * 260, h + 40), (45 + i * 260, h + 40), COLOURS[kind], 3)
        _text(image, label, 52 + i * 260, h + 45)
    _text(image, "HMM log-likelihood per frame (1 s window); black: held-out nominal mean per progress bin, "
                 "thin: mean - 3 sd", 15, h + 65)
    cv2.imwrite(str(path), image)


def scores_figure(reports: dict[str, dict], path: Path) -> None:
    """The reports' normalised hmm score over time (1 = threshold); actions with a failed verdict in red."""
    import cv2

    w, h, pad = 1100, 170, 40
    image = np.full(((h + 10) * len(reports), w, 3), 255, np.uint8)
    for row, (name, rep) in enumerate(reports.items()):
        y0 = row * (h + 10)
        times = np.asarray(rep["scores"]["times"], dtype=float)
        values = np.asarray([np.nan if v is None else v for v in rep["scores"]["detectors"]["hmm"]], dtype=float)
        t0, t1 = times[0], times[-1]
        top = max(4.0, float(np.nanmax(values)) + 0.5)

        def sx(t: np.ndarray, t0: float = t0, t1: float = t1) -> np.ndarray:
            return pad + (t - t0) / (t1 - t0) * (w - pad - 10)

        def sy(v: np.ndarray, y0: float = y0, top: float = top) -> np.ndarray:
            return y0 + 10 + (top - np.clip(v, 0, top)) / top * (h - 40)

        for a in rep["actions"]:
            xa, xb = sx(np.array([a["start"], a["end"]]))
            fill = (221, 224, 253) if a["verdict"] != "nominal" else (242, 242, 242)
            cv2.rectangle(image, (int(xa), y0 + 10), (int(xb), y0 + h - 30), fill, -1)
            cv2.line(image, (int(xa), y0 + 10), (int(xa), y0 + h - 30), (255, 255, 255), 2)
            _text(image, a["name"], xa + 3, y0 + 24, 0.4)
        one = int(sy(np.array([1.0]))[0])
        for x in range(pad, w - 10, 12):
            cv2.line(image, (x, one), (x + 6, one), (0, 0, 0), 1)
        _text(image, "1", 20, one + 4)
        _text(image, f"{top:.0f}", 12, y0 + 18)
        _line(image, sx(times), sy(values), COLOURS["A02" if "A02" in name else "S02"], 1)
        _text(image, f"{name}: verdict {rep['verdict']}. Normalised hmm score from report.json (dashed: threshold); "
                     "red: action verdict not nominal", pad, y0 + h - 12)
    cv2.imwrite(str(path), image)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, type=Path, help="working folder (trials, models, reports)")
    parser.add_argument("--figures", type=Path, default=None, help="write the PNG figures here")
    parser.add_argument("--skip-loo", action="store_true")
    parser.add_argument("--figures-only", action="store_true", help="reuse the models and reports in --out")
    args = parser.parse_args()
    if not FIXTURES.is_dir():
        print(f"no BIRL fixtures at {FIXTURES}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    day2, s02, a02 = import_all(args.out)
    summary: dict = {}
    if not args.skip_loo:
        summary["leave_one_out"] = leave_one_out(day2, args.out)
    if args.figures_only and args.figures:
        args.figures.mkdir(parents=True, exist_ok=True)
        loglik_figure(args.out / "models", day2, s02, a02, args.figures / "hmm_birl_loglik.png")
        scores_figure({p.name: report(args.out / "reports", p.name) for p in (s02, a02)},
                      args.figures / "hmm_birl_scores.png")
        return 0
    begin = time.perf_counter()
    taskmon("fit", "--task", TASK, "--trials", str(s02.parents[1] / "day2"), "--out", str(args.out / "models"),
            "--quiet")
    fit_seconds = time.perf_counter() - begin
    fit = json.loads((args.out / "models" / "models.json").read_text())["fit"]
    taskmon("monitor", "--task", TASK, "--trial", str(s02), "--trial", str(a02), "--models", str(args.out / "models"),
            "--out", str(args.out / "reports"), "--no-video")
    reports = {p.name: report(args.out / "reports", p.name) for p in (s02, a02)}
    summary["fit"] = {"wall_seconds": round(fit_seconds, 1), "detector_seconds": fit.get("seconds")}
    for name, rep in reports.items():
        per_action = action_verdicts(rep)
        summary[name] = {"verdict": rep["verdict"], "failed_action": rep.get("failed_action"),
                         "actions": [{"action": a, "verdict": v, "hmm_max": None if m is None else round(m, 2)}
                                     for a, v, m in per_action]}
        line = ", ".join(f"{a} {v}" + ("" if m is None else f" ({m:.2f})") for a, v, m in per_action)
        print(f"{name}: verdict {rep['verdict']}, first failed action {rep.get('failed_action')}; {line}")
    if args.figures:
        args.figures.mkdir(parents=True, exist_ok=True)
        loglik_figure(args.out / "models", day2, s02, a02, args.figures / "hmm_birl_loglik.png")
        scores_figure(reports, args.figures / "hmm_birl_scores.png")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"summary: {args.out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
