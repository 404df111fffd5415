"""What the classifier predicts: the task's failure modes, as multi-label or multi-class outputs.

ARMBench (thesis chapter 6) labels each defect type separately and trains
with binary cross-entropy per type (multi-label: outputs = failure modes,
nominal = none fires). Handover outcomes (chapter 5) are exclusive
(multi-class: outputs = nominal plus failure modes, softmax). The single-
action sampler needs labels per action: the failure state at the end of the
action, and Eq. 6.1 to aggregate the per-action verdicts into one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from taskmon_plugins.video.sampling import segments

from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial

LOSSES = ("multilabel", "multiclass")


@dataclass(frozen=True)
class OutcomeSpace:
    """Outputs of the classifier and how labels map onto them."""

    loss: str
    class_ids: tuple[int, ...]  # failure-mode class ids, in output order (after nominal for multiclass)
    names: tuple[str, ...]  # failure-mode names, same order
    priority: tuple[str, ...]  # Eq. 6.1: the first predicted mode in this order is the verdict

    @classmethod
    def of_task(cls, task: TaskModel, loss: str = "multilabel", priority: Sequence[str] | None = None) -> OutcomeSpace:
        modes = sorted(task.failure_modes, key=lambda m: m.class_id)
        names = tuple(m.name for m in modes)
        order = tuple(priority) if priority else names
        unknown = [p for p in order if p not in names]
        if unknown:
            from taskmon.errors import TaskModelError

            raise TaskModelError(f"video_classifier config aggregation_priority: {unknown} are not failure modes "
                                 f"of task {task.task!r} ({', '.join(names) or 'none'})")
        order = order + tuple(n for n in names if n not in order)
        return cls(loss, tuple(m.class_id for m in modes), names, order)

    @property
    def n_outputs(self) -> int:
        return len(self.names) + (1 if self.loss == "multiclass" else 0)

    def target(self, outcome: int | None, extra_defects: Sequence[str] = ()) -> np.ndarray:
        """Training target of one clip: multi-hot over modes, or a one-hot over nominal + modes."""
        vec = np.zeros(self.n_outputs, dtype=np.float32)
        offset = 1 if self.loss == "multiclass" else 0
        found = False
        if outcome:
            if outcome in self.class_ids:
                vec[offset + self.class_ids.index(outcome)] = 1.0
                found = True
        for name in extra_defects:
            if name in self.names:
                vec[offset + self.names.index(name)] = 1.0
                found = True
        if self.loss == "multiclass":
            if not found:
                vec[0] = 1.0
            elif vec[1:].sum() > 1:  # exclusive outcomes: keep the highest-priority one
                keep = self.names.index(next(n for n in self.priority if vec[1 + self.names.index(n)] > 0))
                vec[:] = 0.0
                vec[1 + keep] = 1.0
        return vec

    def probabilities(self, logits: np.ndarray) -> np.ndarray:
        """Per-output probabilities: sigmoid per mode, or softmax over nominal + modes."""
        logits = np.asarray(logits, dtype=np.float64)
        if self.loss == "multilabel":
            return 1.0 / (1.0 + np.exp(-logits))
        shifted = np.exp(logits - logits.max(axis=-1, keepdims=True))
        return shifted / shifted.sum(axis=-1, keepdims=True)

    def mode_probabilities(self, probs: np.ndarray) -> np.ndarray:
        """Probability of each failure mode (drops the nominal column of a multi-class output)."""
        return probs[..., 1:] if self.loss == "multiclass" else probs

    def failure_score(self, probs: np.ndarray) -> float:
        """The detector's raw score: probability that anything failed."""
        if self.loss == "multiclass":
            return float(1.0 - probs[0])
        return float(np.max(probs)) if len(probs) else 0.0

    def predicted(self, probs: np.ndarray, threshold: float = 0.5) -> list[str]:
        """Names of the failure modes the output asserts (multi-class: the arg-max unless nominal)."""
        if self.loss == "multiclass":
            k = int(np.argmax(probs))
            return [] if k == 0 else [self.names[k - 1]]
        return [n for n, p in zip(self.names, probs) if p >= threshold]

    def verdict(self, probs: np.ndarray, threshold: float = 0.5) -> str | None:
        """The one failure mode to report (highest priority among the asserted), None for nominal."""
        asserted = set(self.predicted(probs, threshold))
        for name in self.priority:
            if name in asserted:
                return name
        return None

    def likeliest(self, probs: np.ndarray) -> str | None:
        modes = self.mode_probabilities(probs)
        return self.names[int(np.argmax(modes))] if len(modes) else None

    def aggregate(self, per_action: Sequence[np.ndarray], threshold: float = 0.5) -> np.ndarray:
        """Eq. 6.1: trial probabilities from the single-action clips' probabilities.

        Nominal only when every action is nominal; otherwise the verdict is the
        highest-priority mode any action asserts. Multi-label: per-mode maximum
        over actions (any action asserting a mode asserts it for the trial).
        Multi-class: the clip asserting the highest-priority mode decides;
        when every clip says nominal, the mean of their probabilities.
        """
        stack = np.asarray(per_action, dtype=np.float64)
        if self.loss == "multilabel":
            return stack.max(axis=0)
        best: tuple[int, np.ndarray] | None = None
        for probs in stack:
            name = self.verdict(probs, threshold)
            if name is None:
                continue
            rank = self.priority.index(name)
            if best is None or rank < best[0] or (rank == best[0] and probs[1 + self.names.index(name)]
                                                  > best[1][1 + self.names.index(name)]):
                best = (rank, probs)
        return best[1] if best is not None else stack.mean(axis=0)


def action_onset(trial: Trial, task: TaskModel, onset: int | None) -> int | None:
    """First failed frame of a failed trial, from labels or else from the failure mode's actions.

    Without frame labels, a failure is taken to exist from the start of the
    first action in which its mode can occur (FailureMode.actions).
    """
    if onset is not None or not trial.labels.outcome:
        return onset
    mode = task.failure_mode_by_class(int(trial.labels.outcome))
    if mode is None or trial.actions is None:
        return 0
    ids = {a.id for a in task.actions if a.name in mode.actions}
    for action_id, start, _ in segments(np.asarray(trial.actions)):
        if action_id in ids:
            return start
    return 0


def outcome_at(outcome: int | None, onset: int | None, frame: int) -> int:
    """Single-action label: the trial's failure if it had begun by ``frame``, else nominal (0)."""
    if not outcome:
        return 0
    if onset is None or onset <= frame:
        return int(outcome)
    return 0
