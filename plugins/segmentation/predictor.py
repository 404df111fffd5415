"""Robot-action timelines for trials that have none, from an offline MS-TCN.

Trained on a few trials with a recorded timeline (the thesis labelled
ARMBench's action boundaries this way from 500 annotated videos), the
network's robot-action head labels every frame of a new recording. Its
per-frame argmax can flicker and can visit actions in an order the task
forbids; decoding with the task's action graph (Viterbi over the actions,
allowing only staying or taking an edge of the graph, starting at a start
action) gives a timeline the task model accepts. The confidence of each
frame is the network's probability of the decoded action.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from taskmon_plugins.segmentation.model import DEFAULTS, SegmentationModel

from taskmon.task.graph import action_graph, start_actions
from taskmon.task.model import TaskModel
from taskmon.tracking.predictor import ActionPredictor
from taskmon.trial.trial import Trial


def graph_decode(log_probs: np.ndarray, allowed: np.ndarray, start: np.ndarray,
                 switch_penalty: float = 0.0) -> np.ndarray:
    """Most likely state path under per-frame log-probabilities, allowed transitions and start states.

    ``allowed[i, j]`` is True when state j may follow state i (self loops
    are always allowed); ``start`` is a boolean mask of possible first
    states. Each change of state costs ``switch_penalty`` (log units).
    """
    t_len, k = log_probs.shape
    trans = np.where(allowed | np.eye(k, dtype=bool), 0.0, -np.inf) - switch_penalty * (1 - np.eye(k))
    score = np.where(start, log_probs[0], -np.inf)
    back = np.zeros((t_len, k), dtype=np.int64)
    for t in range(1, t_len):
        cand = score[:, None] + trans  # from i to j
        back[t] = np.argmax(cand, axis=0)
        score = cand[back[t], np.arange(k)] + log_probs[t]
    path = np.empty(t_len, dtype=np.int64)
    path[-1] = int(np.argmax(score))
    for t in range(t_len - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


class SegmentationActionPredictor(ActionPredictor):
    """Offline MS-TCN (variant B, robot-action head) + decoding along the task's action graph."""

    name: ClassVar[str] = "segmentation"
    version: ClassVar[str] = "1"
    #: Fast settings for the conformance kit (taskmon.testing.check_action_predictor).
    check_config: ClassVar[dict[str, Any]] = {"stages": 1, "layers": 4, "channels": 8, "epochs": 4, "patience": 4,
                                              "modalities": ["wrench", "gripper", "joints"]}

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(task, config)
        self.model = SegmentationModel(task, {**self.config, "heads": ["robot"], "variant": "B"})

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        # a few labelled trials: small batches give enough optimiser steps per epoch
        return {**DEFAULTS, "causal": False, "epochs": 80, "patience": 30, "batch_size": 2, "lr": 1e-3,
                "decode": "graph", "switch_penalty": 2.0}

    def fit(self, trials: Sequence[Trial]) -> None:
        self.model.fit([t for t in trials if t.actions is not None and not t.actions_predicted])
        self.fitted = True

    def _transitions(self) -> tuple[np.ndarray, np.ndarray]:
        names = self.model.vocab.names["robot"]
        graph = action_graph(self.task)
        allowed = np.array([[graph.has_edge(a, b) for b in names] for a in names], dtype=bool)
        starts = set(start_actions(self.task))
        return allowed, np.array([n in starts for n in names], dtype=bool)

    def predict(self, trial: Trial) -> tuple[np.ndarray, np.ndarray]:
        _, probs = self.model.predict_trial(trial)
        p = np.clip(probs["robot"], 1e-9, 1.0)
        if self.config.get("decode", "graph") == "graph":
            allowed, start = self._transitions()
            path = graph_decode(np.log(p), allowed, start, float(self.config.get("switch_penalty", 2.0)))
        else:
            path = np.argmax(p, axis=1)
        confidence = p[np.arange(len(path)), path]
        return self.model.vocab.decode("robot", path).astype(np.int64), confidence.astype(np.float64)

    def state_tensors(self) -> dict[str, np.ndarray]:
        return self.model.state_tensors()

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self._tensors = tensors

    def extra_state(self) -> dict[str, Any]:
        return self.model.extra_state()

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.model.load(getattr(self, "_tensors", {}), state)
        self._tensors = {}
