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
the bound on their value).

With fewer than :data:`MIN_TRIALS` nominal trials there is no spread across
executions to measure (one trial has none; two give a standard deviation
from one difference), and a spread floor of 5 % of the extreme is no
estimate of how the next execution differs: on the real Baxter bags, the
force extremes of another recording day's nominal executions lay 8-25 % of
the signal's nominal range beyond the single day-1 execution's. The spread then falls back to a stated prior,
:data:`FEW_TRIALS_RANGE_SHARE` (a quarter) of the signal's *nominal range*:
the span of every reading of that signal over the whole trial, every
action (read with the expectation's tare setting, the *tare group*: tared
``wrench.fz`` spans from the free-space approach through the carried
weight), in the trials given. That is the bound a careful author writes
around one demonstration -- wide, and still inside what the signal does in
the task -- and the fit says, per bound, that it is a prior and not a
measurement. A hand-written bound stays as written; for every
bound the fit reports the nominal margin (how far inside it the closest
nominal trial stayed; negative: nominal trials cross it).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from taskmon_plugins.expectations.signals import signal_reader

from taskmon.task.model import Expectation, TaskModel
from taskmon.trial.trial import Trial

#: Smallest spread of a learned bound, as a share of the nominal extreme's magnitude.
MIN_RELATIVE_SPREAD = 0.05
MIN_SPREAD = 1e-3
#: Nominal trials below which a learned bound's spread is a guess (the fit warns).
MIN_TRIALS = 3
#: With fewer than MIN_TRIALS nominal trials: the smallest spread, as a share of the signal's nominal range in
#: its tare group (a stated prior, not a measurement; see the module docstring).
FEW_TRIALS_RANGE_SHARE = 0.25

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
            span: list[float] = []
            for readings in runs.values():
                values = [v for _, v in readings]
                span.extend((min(values), max(values)))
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
                # "min" / "max": every reading of the action (the signal's range there, whatever ``when`` says)
                out[(action.id, e.name)] = {"low": min(lows), "high": max(highs), "min": min(span), "max": max(span)}
    return out


def tare_group(e: Expectation) -> tuple[str, bool]:
    """Expectations that read the same values: the same signal with the same tare setting (a bound relative to
    the action start reads changes, not values: its own group)."""
    signal = str(e.signal) if e.relative_to is None else f"{e.signal} ({e.change} since the action start)"
    return signal, bool(e.tare)


class SignalSpans:
    """The lowest and highest reading of each learned expectation's signal over a whole trial, every action.

    Feed every frame of a nominal trial (:meth:`frame`); tared groups are
    tared at the first valid reading of the trial, as the checker does.
    :meth:`spans` gives {tare group: (low, high)}; :func:`ranges_from_spans`
    turns the spans of several trials into the signal's nominal range.
    """

    def __init__(self, task: TaskModel, joint_names: tuple[str, ...] = ()) -> None:
        self.readers = {tare_group(e): signal_reader(e.signal, joint_names)
                        for a in task.actions for e in a.signal_expectations if e.learns}
        self._tare: dict[str, np.ndarray] = {}
        self._low: dict[tuple[str, bool], float] = {}
        self._high: dict[tuple[str, bool], float] = {}

    def frame(self, observation: Any) -> None:
        for (signal, tare), reader in self.readers.items():
            offset = None
            if tare:
                if signal not in self._tare:
                    first = reader.tare_value(observation)
                    if first is None:
                        continue
                    self._tare[signal] = first
                offset = self._tare[signal]
            value = reader.value(observation, offset)
            if math.isfinite(value):
                group = (signal, tare)
                self._low[group] = min(self._low.get(group, value), value)
                self._high[group] = max(self._high.get(group, value), value)

    def spans(self) -> dict[tuple[str, bool], tuple[float, float]]:
        return {g: (self._low[g], self._high[g]) for g in self._low}


def ranges_from_spans(spans: Iterable[Mapping[tuple[str, bool], tuple[float, float]]]
                      ) -> dict[tuple[str, bool], float]:
    """Per tare group, highest minus lowest reading over all the trials' spans."""
    lows: dict[tuple[str, bool], float] = {}
    highs: dict[tuple[str, bool], float] = {}
    for trial in spans:
        for group, (low, high) in trial.items():
            lows[group] = min(lows.get(group, low), low)
            highs[group] = max(highs.get(group, high), high)
    return {g: highs[g] - lows[g] for g in lows}


def nominal_ranges(task: TaskModel, extremes: Sequence[tuple[str, Mapping[tuple[int, str], Mapping[str, float]]]]
                   ) -> dict[tuple[str, bool], float]:
    """Per tare group, the span of every reading the expectations recorded, over their actions and trials.

    The fallback of :func:`learn_bounds` when no whole-trial spans (:class:`SignalSpans`) are given: it
    sees the signal only in the actions whose expectations read it (0: no span known)."""
    lows: dict[tuple[str, bool], float] = {}
    highs: dict[tuple[str, bool], float] = {}
    for action in task.actions:
        for e in action.signal_expectations:
            group = tare_group(e)
            for _, x in extremes:
                row = x.get((action.id, e.name))
                if not row:
                    continue
                low = row.get("min", min(row.get("low", math.inf), row.get("high", math.inf)))
                high = row.get("max", max(row.get("low", -math.inf), row.get("high", -math.inf)))
                if math.isfinite(low) and math.isfinite(high):
                    lows[group] = min(lows.get(group, low), low)
                    highs[group] = max(highs.get(group, high), high)
    return {g: highs[g] - lows[g] for g in lows}


def session_of(trial: Trial) -> str:
    extra = trial.labels.extra or {}
    return str(extra.get("session", extra.get("day", "")))


def learn_bounds(task: TaskModel, extremes: Sequence[tuple[str, Mapping[tuple[int, str], Mapping[str, float]]]],
                 ranges: Mapping[tuple[str, bool], float] | None = None
                 ) -> tuple[dict[tuple[int, str], dict[str, float]], list[dict[str, Any]]]:
    """Learned bounds and the nominal-margin report from per-trial extremes [(session, extremes), ...].

    ``ranges``: each tare group's nominal range over whole trials (:func:`ranges_from_spans`); default:
    the span of the readings the expectations recorded (:func:`nominal_ranges`).
    Returns ({(action id, name): {"above": x} / {"below": y}}, one report row per bound).
    """
    bounds: dict[tuple[int, str], dict[str, float]] = {}
    report: list[dict[str, Any]] = []
    ranges = nominal_ranges(task, extremes) if ranges is None else ranges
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
                    few = len(per_trial) < MIN_TRIALS
                    span = ranges.get(tare_group(e), 0.0)
                    if few:
                        row["nominal_range"] = round(span, 6)
                        spread = max(spread, FEW_TRIALS_RANGE_SHARE * span)
                    placed = extreme + sign * e.margin * spread
                    bounds.setdefault(key, {})[side] = placed
                    row.update({"spread": round(spread, 6), "margin_spreads": e.margin})
                    if few:
                        plural = "s" if len(per_trial) != 1 else ""
                        row["warning"] = (
                            f"{e.name}: {side} learned from {len(per_trial)} nominal trial{plural}, too few to "
                            f"measure how executions differ; the bound {placed:.4g} sits a prior spread of "
                            f"{spread:.4g} ({FEW_TRIALS_RANGE_SHARE:g} of {e.signal}'s nominal range {span:.4g} in the task) "
                            f"beyond "
                            f"the nominal extreme {extreme:.4g}, not a measured one: fit on {MIN_TRIALS} or more "
                            f"nominal trials (several sessions) or write the bound")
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
