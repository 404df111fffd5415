"""Signal bounds from nominal trials: ``above: learn`` / ``below: learn``, and how close nominal trials come.

For every signal expectation, each nominal trial is replayed through the
checker with recording on; the trial's *nominal extreme* is the value the
bound has to let through, as the expectation's ``when`` reads it:

- ``always``: the lowest (for ``above``) / highest (for ``below``) reading
  of every run of the action, after ``after_s``;
- ``eventually``: per run the best reading within ``within_s`` (highest for
  ``above``), then the worst run;
- ``at_end``: the last reading of each run, then the worst run.

Readings are in the expectation's own units (tared when ``tare: true``:
each tare group learns from tared values, so a sensor bias that differs
between recording days drops out). A learned bound is the extreme over all
trials pushed outwards by ``margin`` spreads, the spread being the larger of
the standard deviation of the per-trial extremes and of the per-session
extremes (``labels.extra["session"]`` or ``["day"]``), and at least 5 % of
the extreme's magnitude (so that a handful of identical trials does not put
the bound on their value). A hand-written bound stays as written; for every
bound the fit reports the nominal margin (how far inside it the closest
nominal trial stayed; negative: nominal trials cross it).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from taskmon.task.model import Expectation, TaskModel
from taskmon.trial.trial import Trial

#: Smallest spread of a learned bound, as a share of the nominal extreme's magnitude.
MIN_RELATIVE_SPREAD = 0.05
MIN_SPREAD = 1e-3
#: Nominal trials below which a learned bound's spread is a guess (the fit warns).
MIN_TRIALS = 3

Record = Mapping[tuple[int, str], list[tuple[float, float, float]]]


def trial_extremes(task: TaskModel, record: Record) -> dict[tuple[int, str], dict[str, float]]:
    """One trial's nominal extremes per (action id, expectation): {"low": x, "high": y} (absent: no reading)."""
    out: dict[tuple[int, str], dict[str, float]] = {}
    for action in task.actions:
        for e in action.signal_expectations:
            rows = record.get((action.id, e.name))
            if not rows:
                continue
            runs: dict[float, list[tuple[float, float]]] = {}
            for start, elapsed, value in rows:
                runs.setdefault(start, []).append((elapsed, value))
            lows: list[float] = []
            highs: list[float] = []
            for readings in runs.values():
                values = [v for _, v in readings]
                if e.when == "always":
                    lows.append(min(values))
                    highs.append(max(values))
                elif e.when == "eventually":
                    within = [v for t, v in readings if e.within_s is None or t <= e.within_s + 1e-9]
                    if within:
                        lows.append(max(within))  # the best it came to, for a lower bound
                        highs.append(min(within))
                else:  # at_end
                    lows.append(values[-1])
                    highs.append(values[-1])
            if lows:
                out[(action.id, e.name)] = {"low": min(lows), "high": max(highs)}
    return out


def session_of(trial: Trial) -> str:
    extra = trial.labels.extra or {}
    return str(extra.get("session", extra.get("day", "")))


def learn_bounds(task: TaskModel, extremes: Sequence[tuple[str, Mapping[tuple[int, str], Mapping[str, float]]]]
                 ) -> tuple[dict[tuple[int, str], dict[str, float]], list[dict[str, Any]]]:
    """Learned bounds and the nominal-margin report from per-trial extremes [(session, extremes), ...].

    Returns ({(action id, name): {"above": x} / {"below": y}}, one report row per bound).
    """
    bounds: dict[tuple[int, str], dict[str, float]] = {}
    report: list[dict[str, Any]] = []
    for action in task.actions:
        for e in action.signal_expectations:
            key = (action.id, e.name)
            for side, stat, sign in (("above", "low", -1.0), ("below", "high", 1.0)):
                bound = getattr(e, side)
                if bound is None:
                    continue
                per_trial = [(s, x[key][stat]) for s, x in extremes if key in x and stat in x[key]]
                row: dict[str, Any] = {"action": action.name, "expectation": e.name, "side": side,
                                       "trials": len(per_trial), "learned": bound == "learn"}
                if not per_trial:
                    row.update({"bound": None if bound == "learn" else float(bound), "nominal_extreme": None,
                                "nominal_margin": None})
                    report.append(row)
                    continue
                values = np.array([v for _, v in per_trial])
                extreme = float(values.max() if sign > 0 else values.min())
                if bound == "learn":
                    spread = _spread(per_trial, sign, extreme)
                    placed = extreme + sign * e.margin * spread
                    bounds.setdefault(key, {})[side] = placed
                    row.update({"spread": round(spread, 6), "margin_spreads": e.margin})
                    if len(per_trial) < MIN_TRIALS:
                        row["warning"] = (f"{e.name}: {side} learned from {len(per_trial)} nominal trial"
                                          f"{'s' if len(per_trial) != 1 else ''}; the spread across trials is "
                                          f"unknown, so the bound sits only the spread floor beyond them")
                    bound_value = placed
                else:
                    bound_value = float(bound)
                row.update({"bound": round(bound_value, 6), "nominal_extreme": round(extreme, 6),
                            "nominal_margin": round(sign * (bound_value - extreme), 6)})
                report.append(row)
    return bounds, report


def _spread(per_trial: Sequence[tuple[str, float]], sign: float, extreme: float) -> float:
    values = np.array([v for _, v in per_trial])
    spreads = [float(values.std(ddof=1))] if len(values) > 1 else []
    sessions: dict[str, list[float]] = {}
    for session, value in per_trial:
        sessions.setdefault(session, []).append(value)
    if len(sessions) > 1:
        per_session = np.array([max(v) if sign > 0 else min(v) for v in sessions.values()])
        spreads.append(float(per_session.std(ddof=1)))
    floor = max(MIN_RELATIVE_SPREAD * abs(extreme), MIN_SPREAD)
    return max([floor, *[s for s in spreads if math.isfinite(s)]])


def learned_expectations(task: TaskModel) -> Iterable[Expectation]:
    return (e for a in task.actions for e in a.signal_expectations if e.learns)
