"""Leave-one-recording-day-out on the real BIRL Baxter bags: force bounds learned (``bound: learn``) or as written.

The ``expectations`` detector of the bundled ``birl_pick_place`` task, once
with its hand-written force bounds and once with every force / wrench bound
set to ``learn`` (``margin`` spreads beyond the nominal extreme), is fitted
on the nominal bags of one recording day and monitors the bags of the other
(``/work/shared/fixtures/real/birl_baxter_pick_place``: day 2, eight nominal
bags; day 1, one nominal bag S02 and the collision bag A02). Reported: the
nominal bags flagged and whether the collision is flagged, with the
violated expectations, and the fitted bounds with their nominal margins.

    python benchmarks/calibration_birl.py [--margin 1.0] [--out runs/calibration_birl.json]

Needs the fixtures and ``rosbags``; exits 0 with a note when they are absent.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from taskmon.detectors.discovery import build_detectors
from taskmon.monitor.offline import monitor_trial
from taskmon.task import load_task
from taskmon.task.model import TaskModel
from taskmon.tracking.durations import expected_durations

FIXTURES = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "real" / "birl_baxter_pick_place"
FORCE_SIGNALS = ("force", "torque")


def load_bags(folder: Path) -> dict[str, list]:
    from taskmon.trial.bags import import_bag, load_mapping

    def one(path: Path, outcome: int):  # type: ignore[no-untyped-def]
        trial = import_bag(path, load_mapping("birl_baxter"), outcome=outcome).trial
        trial.name = path.stem
        return trial

    return {"day2": [one(p, 0) for p in sorted((folder / "nominal").glob("day2_*.bag"))],
            "day1": [one(folder / "nominal" / "day1_S02.bag", 0)],
            "day1_collision": [one(folder / "anomalous" / "day1_A02_collision_on_hand.bag", 1)]}


def learned_task(task: TaskModel, margin: float, all_detectors: bool = False) -> TaskModel:
    data = task.model_dump(mode="json", exclude_none=True)
    for action in data["actions"]:
        for e in action.get("expectations", []):
            if e["signal"] in FORCE_SIGNALS or e["signal"].startswith("wrench."):
                for side in ("above", "below"):
                    if side in e:
                        e[side] = "learn"
                e["margin"] = margin
    if not all_detectors:
        data["detectors"] = [{"type": "expectations"}]
    return TaskModel.model_validate(data)


def run(task: TaskModel, fit_on: list, monitor: dict[str, list]) -> dict:
    detectors = build_detectors(task)
    durations = expected_durations(task, fit_on)
    for d in detectors:
        d.expected_durations = dict(durations)
        d.fit(fit_on)
        d.calibrate(fit_on, 0.01)
        d.fitted = True
    expectations = next(d for d in detectors if d.name == "expectations")
    out: dict = {"fit_on": [t.name for t in fit_on], "bounds": expectations.fit_summary().get("bounds", []),
                 "detectors": [d.instance_name for d in detectors], "monitored": {}}
    for group, trials in monitor.items():
        for trial in trials:
            report = monitor_trial(task, detectors, trial, expected_durations=durations)
            text = " ".join(a.explanation for a in report.actions if a.verdict != "nominal")
            violated = sorted(set(re.findall(r"expectation '([^']+)'", text)))
            out["monitored"][trial.name] = {"group": group, "verdict": report.verdict,
                                            "flagged": report.verdict != "nominal",
                                            "failed_action": report.failed_action, "violated": violated,
                                            "contributing": sorted({c for a in report.actions for c in a.contributing}),
                                            "explanation": text[:300]}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--margin", type=float, default=1.0)
    parser.add_argument("--out", type=Path, default=Path("runs/calibration_birl.json"))
    args = parser.parse_args()
    if not FIXTURES.is_dir():
        print(f"{FIXTURES} is absent; nothing to measure")
        return 0
    try:
        import rosbags  # noqa: F401
    except ImportError:
        print("rosbags is not installed (pip install rosbags); nothing to measure")
        return 0
    bags = load_bags(FIXTURES)
    written = load_task("birl_pick_place")
    written = written.model_copy(update={"detectors": [d for d in written.detectors if d.type == "expectations"]})
    learned = learned_task(load_task("birl_pick_place"), args.margin)
    results: dict = {}
    # the bundled task's detectors (expectations with learned force bounds, hmm, predicate_chain), fitted on the
    # day with eight nominal bags (one nominal bag of day 1 is too few for the HMM)
    full = learned_task(load_task("birl_pick_place"), args.margin, all_detectors=True)
    results["learn + hmm + predicate_chain"] = {
        "fit day2, monitor day1": run(full, bags["day2"], {"day1": bags["day1"],
                                                           "day1_collision": bags["day1_collision"]}),
        # measured too, to say what one nominal bag gives the HMM (it has no floor of its own)
        "fit day1, monitor day2": run(full, bags["day1"], {"day2": bags["day2"],
                                                           "day1_collision": bags["day1_collision"]})}
    for label, task in (("written", written), ("learn", learned)):
        results[label] = {
            "fit day2, monitor day1": run(task, bags["day2"], {"day1": bags["day1"],
                                                               "day1_collision": bags["day1_collision"]}),
            "fit day1, monitor day2": run(task, bags["day1"], {"day2": bags["day2"],
                                                               "day1_collision": bags["day1_collision"]}),
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1, default=str))
    for label, directions in results.items():
        for direction, res in directions.items():
            nominal = [n for n, m in res["monitored"].items() if not m["group"].endswith("collision")]
            flagged = [n for n in nominal if res["monitored"][n]["flagged"]]
            collision = [m for m in res["monitored"].values() if m["group"].endswith("collision")]
            which = ", ".join(f"{n}: {res['monitored'][n]['violated']}" for n in flagged) or "-"
            print(f"{label:8s} {direction}: nominal flagged {len(flagged)}/{len(nominal)} ({which}); "
                  f"collision flagged: {all(m['flagged'] for m in collision)} "
                  f"({', '.join(str(m['violated'] or m['contributing']) for m in collision)})")
            for row in res["bounds"]:
                if row["nominal_extreme"] is not None:
                    print(f"    {row['action']:8s} {row['expectation']:24s} {row['side']:5s} bound {row['bound']:8.3f} "
                          f"nominal extreme {row['nominal_extreme']:8.3f} margin {row['nominal_margin']:7.3f}"
                          f"{' (learned)' if row['learned'] else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
