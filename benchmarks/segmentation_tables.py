"""Thesis Tables 5.3 and 5.7 and Fig. 5.7 on simulated handovers, mean of seeds.

Table 5.3: outcome accuracy of MS-TCN by input modalities x loss terms
(O = outcome only, O+H = plus human-action segmentation, O+H+R = plus the
robot-action head, variant B only) x variant (A: 16 frames per robot
action; B: original length). Table 5.7: the causal variant B. Fig. 5.7:
accuracy of the causal model as a function of task progress and at the end
of each robot action, against an observer who knows, frame by frame, the
human's action and the gripper state and guesses the most frequent outcome
among the trials that look the same so far (the earliest the outcome can be
known from what happened).

Sizes are small on purpose (a shared CPU): run
``python benchmarks/segmentation_tables.py`` (about 10 to 20 minutes with
the defaults, 2 seeds) or ``--quick`` for a smoke run; ``--full`` adds the RGB-only and
flow-only rows. Writes JSON, a Markdown
table and SVG plots into ``docs/`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from taskmon_plugins.segmentation.detector import evaluate_model
from taskmon_plugins.segmentation.features import sensor_arrays
from taskmon_plugins.segmentation.model import SegmentationModel
from taskmon_plugins.segmentation.synthetic import handover_task, synthetic_handover_dataset

from taskmon.trial.trial import Trial, action_segments

MODALITIES = {
    "RGB": ["rgb"],
    "Flow": ["flow"],
    "RGB+Flow": ["rgb", "flow"],
    "FT+G": ["wrench", "gripper"],
    "All": ["rgb", "flow", "wrench", "gripper"],
}
LOSSES = {"O": ["outcome"], "O+H": ["outcome", "human"], "O+H+R": ["outcome", "human", "robot"]}


def configs(quick: bool, full: bool) -> list[dict]:
    """(table, modality, loss, variant, causal) rows."""
    rows = []
    mods = ["RGB+Flow", "All"] if quick else list(MODALITIES) if full else ["RGB+Flow", "FT+G", "All"]
    for m in mods:
        for variant in ("A", "B"):
            for loss in LOSSES:
                if variant == "A" and loss == "O+H+R":
                    continue
                rows.append({"table": "5.3", "modalities": m, "loss": loss, "variant": variant, "causal": False})
    for m in (["All"] if quick else ["RGB+Flow", "FT+G", "All"] if full else ["RGB+Flow", "All"]):
        for loss in LOSSES:
            rows.append({"table": "5.7", "modalities": m, "loss": loss, "variant": "B", "causal": True})
    return rows


def observer_correct(trials: list[Trial]) -> list[np.ndarray]:
    """Per trial and frame: would an observer of (human action, gripper state) guess the outcome right.

    At frame f the observer knows the run-length-collapsed sequence of those
    symbols from the start up to f, including that nothing changed for that
    long (a person who has not come after 4 s is informative). It guesses the
    most frequent outcome among all trials still running at f whose own
    sequence up to f is the same (ties: the true one counts in proportion).
    """
    collapsed = []
    for t in trials:
        _, g = sensor_arrays(t)
        g = np.zeros(t.n_frames) if g is None else np.sign(np.round(g[:, 0], 1))
        h = np.zeros(t.n_frames) if t.human_actions is None else t.human_actions
        seq, where = [], []
        for sym in zip(h.astype(int).tolist(), g.astype(int).tolist()):
            if not seq or seq[-1] != sym:
                seq.append(sym)
            where.append(len(seq))
        collapsed.append((seq, where))
    outcomes = np.array([t.labels.outcome for t in trials])
    out = []
    for i, (seq, where) in enumerate(collapsed):
        correct = np.zeros(len(where))
        for f, n in enumerate(where):
            prefix = seq[:n]
            same = [j for j, (s2, w2) in enumerate(collapsed) if f < len(w2) and s2[:w2[f]] == prefix]
            counts = np.bincount(outcomes[same], minlength=outcomes.max() + 1)
            best = np.flatnonzero(counts == counts.max())
            correct[f] = (1.0 / len(best)) if outcomes[i] in best else 0.0
        out.append(correct)
    return out


def progress_curve(correct: list[np.ndarray], bins: int) -> np.ndarray:
    edges = np.linspace(0, 1, bins + 1)[1:]
    return np.mean([c[np.clip(np.ceil(edges * len(c)).astype(int) - 1, 0, len(c) - 1)] for c in correct], axis=0)


def action_end_curve(correct: list[np.ndarray], trials: list[Trial]) -> list[float]:
    ends: dict[int, list[float]] = {}
    for c, t in zip(correct, trials):
        for k, (_, _, e) in enumerate(action_segments(t.actions)):
            ends.setdefault(k, []).append(float(c[e]))
    return [float(np.mean(ends[k])) for k in sorted(ends)]


def svg_plot(series: dict[str, tuple[list[float], list[float]]], path: Path, title: str, xlabel: str,
             xticks: list[tuple[float, str]] | None = None) -> None:
    """A small line plot as SVG, no plotting library."""
    w, h, left, bottom, top, right = 660, 340, 60, 50, 40, 230
    pw, ph = w - left - right, h - top - bottom
    colours = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"]
    xs_all = [x for xs, _ in series.values() for x in xs]
    x0, x1 = min(xs_all), max(xs_all)

    def px(x: float) -> float:
        return left + (x - x0) / max(x1 - x0, 1e-9) * pw

    def py(y: float) -> float:
        return top + (1 - y) * ph

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" '
             f'font-size="12"><rect width="{w}" height="{h}" fill="white"/>',
             f'<text x="{left + pw / 2}" y="22" text-anchor="middle" font-size="14">{title}</text>',
             f'<line x1="{left}" y1="{top + ph}" x2="{left + pw}" y2="{top + ph}" stroke="black"/>',
             f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + ph}" stroke="black"/>',
             f'<text x="{left + pw / 2}" y="{h - 12}" text-anchor="middle">{xlabel}</text>',
             f'<text x="16" y="{top + ph / 2}" text-anchor="middle" transform="rotate(-90 16 {top + ph / 2})">'
             'outcome accuracy</text>']
    for v in np.linspace(0, 1, 6):
        parts.append(f'<line x1="{left - 4}" y1="{py(v)}" x2="{left + pw}" y2="{py(v)}" stroke="#ddd"/>'
                     f'<text x="{left - 8}" y="{py(v) + 4}" text-anchor="end">{v:.1f}</text>')
    ticks = xticks or [(float(x), f"{x:.1f}") for x in np.linspace(x0, x1, 6)]
    for x, label in ticks:
        parts.append(f'<text x="{px(x)}" y="{top + ph + 18}" text-anchor="middle">{label}</text>')
    for i, (name, (xs, ys)) in enumerate(series.items()):
        c = colours[i % len(colours)]
        pts = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in zip(xs, ys))
        parts.append(f'<polyline points="{pts}" fill="none" stroke="{c}" stroke-width="2"/>')
        parts += [f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="3" fill="{c}"/>' for x, y in zip(xs, ys)]
        parts.append(f'<line x1="{left + pw + 10}" y1="{top + 14 + 18 * i}" x2="{left + pw + 30}" '
                     f'y2="{top + 14 + 18 * i}" stroke="{c}" stroke-width="2"/><text x="{left + pw + 35}" '
                     f'y="{top + 18 + 18 * i}">{name}</text>')
    parts.append("</svg>")
    path.write_text("\n".join(parts))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--train", type=int, default=24)
    parser.add_argument("--test", type=int, default=24)
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--layers", type=int, default=10)
    parser.add_argument("--channels", type=int, default=32)
    parser.add_argument("--quick", action="store_true", help="a few rows, one seed: a smoke run")
    parser.add_argument("--full", action="store_true", help="every modality row (RGB and Flow alone too)")
    parser.add_argument("--replot", action="store_true",
                        help="recompute only the observer curves and the plots from an earlier run's JSON")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = args.seeds[:1] if args.quick else args.seeds
    if args.replot:
        return replot(args)
    task = handover_task()
    rows = configs(args.quick, args.full)
    results: dict[str, list[dict]] = {}
    fig: dict[str, list] = {"model_progress": [], "observer_progress": [], "model_action_end": [],
                            "observer_action_end": []}
    started = time.perf_counter()
    for seed in seeds:
        train = synthetic_handover_dataset(args.train, seed=100 + seed)
        test = synthetic_handover_dataset(args.test, seed=200 + seed)
        shared: dict = {}  # flow features are the same for every model of a seed
        for row in rows:
            cfg = {"modalities": MODALITIES[row["modalities"]], "heads": LOSSES[row["loss"]],
                   "variant": row["variant"], "causal": row["causal"], "epochs": args.epochs,
                   "layers": args.layers, "channels": args.channels, "seed": seed, "flow_size": [64, 48],
                   "batch_size": args.batch_size}
            model = SegmentationModel(task, cfg)
            model._memory = shared
            t0 = time.perf_counter()
            model.fit(train)
            metrics = evaluate_model(model, test)
            key = f"{row['table']}|{row['modalities']}|{row['loss']}|{row['variant']}|{row['causal']}"
            entry = {"seed": seed, "outcome_accuracy": metrics["outcome_accuracy"],
                     "seconds": time.perf_counter() - t0}
            if "human_actions" in metrics:
                entry["human_f1@25"] = metrics["human_actions"]["f1@25"]
                entry["human_edit"] = metrics["human_actions"]["edit"]
            results.setdefault(key, []).append(entry)
            print(f"seed {seed} {key}: acc {entry['outcome_accuracy']:.3f} ({entry['seconds']:.0f} s)", flush=True)
            if row["causal"] and row["modalities"] == "All" and row["loss"] == "O+H":
                correct = []
                for trial in test:
                    _, probs = model.predict_trial(trial)
                    pred = model.vocab.decode("outcome", np.argmax(probs["outcome"], axis=1))
                    correct.append((pred == trial.labels.outcome).astype(float))
                observer = observer_correct(test)
                fig["model_progress"].append(progress_curve(correct, 10).tolist())
                fig["observer_progress"].append(progress_curve(observer, 10).tolist())
                fig["model_action_end"].append(action_end_curve(correct, test))
                fig["observer_action_end"].append(action_end_curve(observer, test))
    summary = {k: {"outcome_accuracy": float(np.mean([e["outcome_accuracy"] for e in v])),
                   "outcome_accuracy_std": float(np.std([e["outcome_accuracy"] for e in v])),
                   **({"human_f1@25": float(np.mean([e["human_f1@25"] for e in v]))} if "human_f1@25" in v[0] else {}),
                   "seeds": len(v), "seconds_per_model": float(np.mean([e["seconds"] for e in v]))}
               for k, v in results.items()}
    args.out.mkdir(parents=True, exist_ok=True)
    prefix = "segmentation_quick" if args.quick else "segmentation"
    payload = {"settings": {**vars(args), "out": str(args.out), "data": "synthetic handover (plugins/segmentation/"
                            "synthetic.py)", "seeds": seeds, "minutes": (time.perf_counter() - started) / 60},
               "summary": summary, "runs": results, "fig_5_7": fig}
    (args.out / f"{prefix}_tables.json").write_text(json.dumps(payload, indent=1))
    (args.out / f"{prefix}_tables.md").write_text(markdown(summary, len(seeds)))
    plots(fig, args.out, prefix)
    print(markdown(summary, len(seeds)))
    return 0


def plots(fig: dict[str, list], out: Path, prefix: str) -> None:
    """Fig. 5.7: accuracy by task progress and at the end of each robot action, model vs observer."""
    if not fig["model_progress"]:
        return
    x = [round(v, 2) for v in np.linspace(0.1, 1.0, 10)]
    svg_plot({"causal MS-TCN (All, O+H)": (x, np.mean(fig["model_progress"], axis=0).tolist()),
              "observer": (x, np.mean(fig["observer_progress"], axis=0).tolist())},
             out / f"{prefix}_progress.svg", "Outcome accuracy vs task progress", "task progress",
             xticks=[(v, f"{round(100 * v)}%") for v in (0.1, 0.2, 0.4, 0.6, 0.8, 1.0)])
    names = ["idle", "approach", "interact", "retract", "post-idle"]
    m = np.mean(fig["model_action_end"], axis=0).tolist()
    o = np.mean(fig["observer_action_end"], axis=0).tolist()
    xs = list(range(len(m)))
    svg_plot({"causal MS-TCN (All, O+H)": (xs, m), "observer": (xs, o)},
             out / f"{prefix}_action_end.svg", "Outcome accuracy at the end of each robot action",
             "end of robot action", xticks=[(i, names[i] if i < len(names) else str(i)) for i in xs])


def replot(args: argparse.Namespace) -> int:
    """Observer curves recomputed on the same (seeded) test trials; model curves kept from the JSON."""
    prefix = "segmentation_quick" if args.quick else "segmentation"
    path = args.out / f"{prefix}_tables.json"
    payload = json.loads(path.read_text())
    fig = payload["fig_5_7"]
    fig["observer_progress"], fig["observer_action_end"] = [], []
    for seed in payload["settings"]["seeds"]:
        test = synthetic_handover_dataset(payload["settings"]["test"], seed=200 + seed)
        observer = observer_correct(test)
        fig["observer_progress"].append(progress_curve(observer, 10).tolist())
        fig["observer_action_end"].append(action_end_curve(observer, test))
    path.write_text(json.dumps(payload, indent=1))
    plots(fig, args.out, prefix)
    return 0


def markdown(summary: dict[str, dict], n_seeds: int) -> str:
    lines = [f"Outcome accuracy (percent, mean of {n_seeds} seeds; test trials held out).", "",
             "Table 5.3 layout (offline):", "",
             "| modalities | A: O | A: O+H | B: O | B: O+H | B: O+H+R |", "|---|---|---|---|---|---|"]

    def cell(key: str) -> str:
        s = summary.get(key)
        return "-" if s is None else f"{100 * s['outcome_accuracy']:.1f} ± {100 * s['outcome_accuracy_std']:.1f}"

    for m in MODALITIES:
        keys = [f"5.3|{m}|O|A|False", f"5.3|{m}|O+H|A|False", f"5.3|{m}|O|B|False", f"5.3|{m}|O+H|B|False",
                f"5.3|{m}|O+H+R|B|False"]
        if any(k in summary for k in keys):
            lines.append(f"| {m} | " + " | ".join(cell(k) for k in keys) + " |")
    lines += ["", "Table 5.7 layout (causal, variant B):", "", "| modalities | O | O+H | O+H+R |", "|---|---|---|---|"]
    for m in MODALITIES:
        keys = [f"5.7|{m}|{loss}|B|True" for loss in LOSSES]
        if any(k in summary for k in keys):
            lines.append(f"| {m} | " + " | ".join(cell(k) for k in keys) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
