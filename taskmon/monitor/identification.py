"""Which failure mode an alarm points to: every mode of the action ranked, with why and why not.

The task model says, per failure mode, in which actions it can happen
(``actions``) and which alarms point to it (``signatures``: detector
instance names, expectation names, region checks such as
``unexpected_motion:book``). For a failed action every mode possible there
is a candidate, scored on:

- **a detector's own hint**: a detector that names a mode possible here
  (a classifier trained on labelled failures) decides, as it knows best;
- **positive evidence**: each signature that fired adds its *specificity*
  (1 over the number of candidate modes that list it: a detector name that
  every mode lists says little, a region check only one mode lists says a
  lot) times its *share* (the alarming frames that named this check over
  those that named the detector's most frequent check: the region that
  deviated most weighs most);
- **negative evidence**: an expectation a mode lists that was checked and
  held halves the mode's score, and the report says so: one of an action
  that already finished (an empty grasp shows at the end of the grasp: if
  that check held, the object was in the gripper: "not empty_grasp:
  'grasped' held in 'grasp' (ended at 4.10 s)"), the failed action's own
  expectations once it has ended, or an ``always`` expectation of the
  current action that has held so far (a dropped book shows in the holding
  force at once). A mode contradicted by a finished check that held, with no
  violated expectation of its own (only motion or detector evidence), scores
  0: the alarm is left unexplained rather than pinned on it. A mode whose
  *defining* check held -- a finished expectation it lists and no other
  candidate does ("the person's hand reaches the object" for "the person
  never came") -- while none of its other defining checks was violated ranks
  below every candidate with evidence that is not so contradicted, whatever
  evidence it shares with them: the check that tells it apart from its
  neighbours said no (it is still named when no other mode has evidence);
- **timing**: ties go to the mode whose evidence came first, then to YAML order.

Pure functions on constructed values, so they can be tested without a monitor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from taskmon.task.model import FailureMode

HINT_WEIGHT = 10.0  # a detector's own hint outweighs any signature count
HELD_PENALTY = 0.5  # per expectation of the mode that held earlier


@dataclass(frozen=True)
class CheckEvidence:
    """One named check (expectation, region check) that a detector reported while alarming."""

    name: str
    first: float  # time of the first alarming frame that named it
    frames: int  # alarming frames that named it
    peak: float  # highest normalised score on those frames


@dataclass(frozen=True)
class Held:
    """An expectation that was checked and held: in an action that finished, or so far in the current one."""

    action: str
    end: float
    finished: bool = True


@dataclass(frozen=True)
class Candidate:
    """A failure mode as the ranking sees it."""

    mode: FailureMode
    score: float
    first: float  # earliest evidence for it (inf when none)
    matched: tuple[str, ...]  # signatures that fired
    held: tuple[str, ...]  # its expectations that held earlier
    how: str  # "hint", "signature", "only mode" or "" (no evidence)
    reason: str  # one line for the report


def _share(check: CheckEvidence, checks: Sequence[CheckEvidence]) -> float:
    most = max((c.frames for c in checks), default=0)
    return check.frames / most if most > 0 else 1.0


def rank_failure_modes(allowed: Sequence[FailureMode], fired: Sequence[object],
                       held: Mapping[str, Held] | None = None,
                       expectations: frozenset[str] | set[str] = frozenset()) -> list[Candidate]:
    """Every allowed mode, best first (see the module docstring). ``fired`` are :class:`Fired` records.

    ``expectations``: the task's expectation names. A mode one of whose
    expectations was checked in a finished action and held, and for which no
    expectation was violated (only motion or detector evidence), is
    *contradicted*: it scores 0 and is never named on that evidence.
    """
    held = held or {}
    listing: dict[str, int] = {}
    for mode in allowed:
        for signature in set(mode.signatures):
            listing[signature] = listing.get(signature, 0) + 1
    ranked: list[tuple[tuple[float, float, float, int], Candidate]] = []
    for order, mode in enumerate(allowed):
        signatures = set(mode.signatures)
        score, first, matched = 0.0, float("inf"), []
        how = ""
        for item in fired:
            detector = item.detector
            alarm = float(item.first_alarm)
            if getattr(item, "failure_mode", None) == mode.name:
                score += HINT_WEIGHT
                first, how = min(first, alarm), "hint"
                matched.append(f"{detector} (names it)")
            if detector in signatures:
                score += 1.0 / listing[detector]
                first = min(first, alarm)
                matched.append(detector)
            checks: Sequence[CheckEvidence] = getattr(item, "checks", ()) or ()
            if not checks:  # evidence without frame counts: every named expectation counts fully
                checks = [CheckEvidence(n, alarm, 1, float(item.peak)) for n in
                          getattr(item, "expectations", ())]
            for check in checks:
                if check.name in signatures:
                    score += _share(check, checks) / listing[check.name]
                    first = min(first, check.first)
                    matched.append(check.name)
        matched = list(dict.fromkeys(matched))
        if matched and not how:
            how = "signature"
        kept = tuple(s for s in mode.signatures if s in held and s not in matched)
        for _ in kept:
            score *= HELD_PENALTY
        contradicted = any(held[k].finished for k in kept) and not any(m in expectations for m in matched)
        if contradicted:
            score = 0.0
        own = [k for k in mode.signatures if listing.get(k) == 1 and k in expectations]  # only this mode lists
        defining = (any(held[k].finished for k in kept if k in own)
                    and not any(m in own for m in matched))
        if kept:
            h = held[kept[0]]
            reason = (f"'{kept[0]}' held in '{h.action}' (ended at {h.end:.2f} s)" if h.finished
                      else f"'{kept[0]}' held throughout '{h.action}' so far")
        elif matched:
            reason = f"{', '.join(matched)} fired"
        else:
            reason = "none of its signatures fired"
        candidate = Candidate(mode, round(score, 4), first, tuple(matched), kept, how, reason)
        tier = 2.0 if score <= 0 else 1.0 if defining else 0.0  # evidence and not contradicted, then the rest
        ranked.append(((tier, -score, first, order), candidate))
    ranked.sort(key=lambda pair: pair[0])
    out = [c for _, c in ranked]
    if len(out) == 1 and out[0].score == 0 and not any(held[k].finished for k in out[0].held):
        only = out[0]
        out[0] = Candidate(only.mode, 0.0, only.first, (), only.held, "only mode",
                           "the only failure mode possible in this action")
    return out


def top_mode(ranked: Sequence[Candidate]) -> tuple[FailureMode | None, str]:
    """The best candidate when it has evidence (or is the only mode), and how it was identified."""
    if not ranked:
        return None, ""
    best = ranked[0]
    if best.score > 0 or best.how == "only mode":
        return best.mode, best.how
    return None, ""


def why_not(ranked: Sequence[Candidate], limit: int = 2) -> list[str]:
    """One line for each of the best runner-ups: why the ranking did not name them."""
    if len(ranked) < 2:
        return []
    lines = []
    for candidate in ranked[1:1 + limit]:
        if candidate.held:
            lines.append(f"not {candidate.mode.name}: {candidate.reason}")
        elif candidate.matched:
            lines.append(f"not {candidate.mode.name}: weaker evidence ({candidate.reason}; "
                         f"{candidate.score:.2f} against {ranked[0].score:.2f})")
        else:
            lines.append(f"not {candidate.mode.name}: {candidate.reason}")
    return lines
