"""Leave-one-out false alarms of the HMM detector on the real BIRL day-2 nominal trials.

Each day-2 nominal trial is held out in turn: the detector is fitted and
calibrated on the other seven, then replayed on the held-out one; a trial
with any normalised score >= 1 in any action is a false alarm. The model fitted
on all eight then scores the day-1 trials (nominal S02 with its +17 N bias,
collision A02). Trials come from ``taskmon import-bag`` folders:

    for b in .../nominal/day2_*.bag; do taskmon import-bag $b --mapping birl_baxter \\
        --out DAY2/$(basename $b .bag) --outcome 0; done
    python benchmarks/hmm_birl_loo.py DAY2 DAY1_S02 DAY1_A02 [--config '{"signals": ["wrench_hp"]}']

Without arguments the bags are imported into a temporary folder first.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from taskmon_plugins.hmm.detector import HMMDetector

from taskmon.detectors.contract import replay
from taskmon.task import load_task
from taskmon.trial.layouts import load_trial, load_trials
from taskmon.trial.trial import Trial

FIXTURES = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "real" / "birl_baxter_pick_place"


def per_action_max(detector: HMMDetector, trial: Trial) -> dict[int, tuple[float, str | None]]:
    """Largest normalised score per action execution (keyed by action id; later executions overwrite)."""
    out: dict[int, tuple[float, str | None]] = {}
    for action_id, raw in replay(detector, trial):
        scored = detector.calibrated(raw, action_id)
        if scored is None or action_id is None:
            continue
        if action_id not in out or scored.normalised > out[action_id][0]:
            out[action_id] = (scored.normalised, scored.evidence)
    return out


def import_fixtures(folder: Path) -> tuple[Path, Path, Path]:
    day2 = folder / "day2"
    for bag in sorted((FIXTURES / "nominal").glob("day2_*.bag")):
        subprocess.run([sys.executable, "-m", "taskmon", "import-bag", str(bag), "--mapping", "birl_baxter", "--out",
                        str(day2 / bag.stem), "--outcome", "0"], check=True, capture_output=True)
    s02, a02 = folder / "day1_S02", folder / "day1_A02"
    subprocess.run([sys.executable, "-m", "taskmon", "import-bag", str(FIXTURES / "nominal" / "day1_S02.bag"), "--mapping", "birl_baxter",
                    "--out", str(s02), "--outcome", "0"], check=True, capture_output=True)
    subprocess.run([sys.executable, "-m", "taskmon", "import-bag", str(FIXTURES / "anomalous" / "day1_A02_collision_on_hand.bag"),
                    "--mapping", "birl_baxter", "--out", str(a02), "--outcome", "1"], check=True, capture_output=True)
    return day2, s02, a02


def task_config() -> dict:
    task = load_task("birl_pick_place")
    for spec in task.detectors:
        if spec.type == "hmm":
            return dict(spec.config)
    return {}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="*", help="DAY2 folder, S02 trial, A02 trial (default: import the bags)")
    parser.add_argument("--config", default=None, help="detector config JSON (default: the task YAML's hmm config)")
    parser.add_argument("--target-fpr", type=float, default=0.01)
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args()
    task = load_task("birl_pick_place")
    config = json.loads(args.config) if args.config else task_config()
    with tempfile.TemporaryDirectory() as tmp:
        day2, s02, a02 = (Path(f) for f in args.folders) if args.folders else import_fixtures(Path(tmp))
        trials = load_trials(day2)
        names = {a.id: a.name for a in task.actions}
        results: dict = {"config": config, "loo": {}, "full": {}}
        alarms = 0
        for i, held in enumerate(trials):
            detector = HMMDetector(task, config)
            rest = [t for j, t in enumerate(trials) if j != i]
            detector.fit(rest)
            detector.calibrate(rest, args.target_fpr)
            scores = per_action_max(detector, held)
            worst = max(scores, key=lambda a: scores[a][0])
            alarm = scores[worst][0] >= 1.0
            alarms += int(alarm)
            results["loo"][held.name] = {names[a]: round(v, 3) for a, (v, _) in scores.items()}
            print(f"LOO {held.name}: max {scores[worst][0]:.2f} in {names[worst]}{'  ALARM' if alarm else ''}")
        results["loo_false_alarm_rate"] = alarms / len(trials)
        print(f"leave-one-out false-alarm rate over {len(trials)} nominal trials: {alarms}/{len(trials)}")
        detector = HMMDetector(task, config)
        detector.fit(trials)
        detector.calibrate(trials, args.target_fpr)
        for path in (s02, a02):
            trial = load_trial(path)
            scores = per_action_max(detector, trial)
            flagged = [names[a] for a, (v, _) in scores.items() if v >= 1.0]
            results["full"][path.name] = {names[a]: round(v, 3) for a, (v, _) in scores.items()}
            line = ", ".join(f"{names[a]} {v:.2f}" for a, (v, _) in scores.items())
            print(f"{path.name}: {line}; flagged in: {flagged or 'none'}")
        results["fit_seconds"] = detector.fit_info.get("seconds")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
