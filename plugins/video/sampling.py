"""Which frames a video classifier sees: samplers driven by the action timeline.

Thesis chapter 6: a classifier ``f(P(frames))`` is only as good as the
frames ``P`` hands it. The robot knows which action it executes, so the
sampler can skip actions where failures never show (action subset), spend
most of its budget on one action and a few frames on the others (variable
frame rate), or cut the trial into one clip per action (single action).

Every function here is pure: it takes the per-frame action ids (or frame
counts) and returns frame indices, sorted in time, so that the same code
samples training clips (with randomness from a passed ``numpy`` generator)
and test-time clips (deterministic, no generator). Test-time augmentation
averages the logits of every deterministic clip :func:`test_time_clips`
returns.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from taskmon.trial.trial import action_segments

#: Sampling strategies of the frame-selection ablation (thesis Table 6.2).
MODES = ("uniform", "action_subset", "single_action")
#: Training augmentations: variable frame rate aligned with actions, or a random dense window.
AUGMENTATIONS = (None, "vfr", "random")

#: An action with fewer frames than this gets no frames in a variable-frame-rate clip (thesis 6.2.2).
MIN_ACTION_FRAMES = 10
#: Uniform sampling jitters its start by up to this many frames in training.
START_JITTER = 4


def equidistant(candidates: np.ndarray, n: int, offset: int = 0) -> np.ndarray:
    """``n`` indices at equal intervals over ``candidates[offset:]``, in order.

    When there are fewer candidates than ``n``, frames repeat (a short trial
    still gives a full clip). Empty candidates give an empty array.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    if n <= 0 or len(candidates) == 0:
        return np.zeros(0, dtype=np.int64)
    offset = int(min(max(offset, 0), len(candidates) - 1))
    positions = np.linspace(offset, len(candidates) - 1, n)
    return candidates[np.rint(positions).astype(np.int64)]


def _jitter(rng: np.random.Generator | None, limit: int, length: int) -> int:
    if rng is None or limit <= 0 or length <= 1:
        return 0
    return int(rng.integers(0, min(limit, length - 1) + 1))


def relevant_frames(actions: np.ndarray | None, relevant_ids: Sequence[int], n_frames: int) -> np.ndarray:
    """Indices of the frames whose action is relevant; every frame without a timeline."""
    if actions is None:
        return np.arange(n_frames, dtype=np.int64)
    actions = np.asarray(actions)
    return np.flatnonzero(np.isin(actions, list(relevant_ids))).astype(np.int64)


def sample_uniform(n_frames: int, n: int, rng: np.random.Generator | None = None,
                   jitter: int = START_JITTER) -> np.ndarray:
    """Baseline: ``n`` equidistant frames over the whole trial (start jittered in training)."""
    frames = np.arange(n_frames, dtype=np.int64)
    return equidistant(frames, n, _jitter(rng, jitter, n_frames))


def sample_action_subset(actions: np.ndarray | None, relevant_ids: Sequence[int], n: int,
                         rng: np.random.Generator | None = None, jitter: int = START_JITTER,
                         n_frames: int | None = None) -> np.ndarray:
    """``n`` equidistant frames over the relevant actions only.

    A trial in which no relevant action occurs (the robot stopped early)
    falls back to the whole trial rather than giving the classifier nothing.
    """
    total = len(actions) if actions is not None else int(n_frames or 0)
    candidates = relevant_frames(actions, relevant_ids, total)
    if len(candidates) == 0:
        candidates = np.arange(total, dtype=np.int64)
    return equidistant(candidates, n, _jitter(rng, jitter, len(candidates)))


@dataclass(frozen=True)
class ActionClip:
    """One clip of the single-action sampler: the frames of one run of one action."""

    action_id: int
    start: int  # first frame of the run
    end: int  # last frame of the run, inclusive
    indices: np.ndarray


def segments(actions: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of equal action ids: (id, first frame, last frame inclusive)."""
    return action_segments(actions)


def single_action_clips(actions: np.ndarray | None, relevant_ids: Sequence[int], n: int,
                        rng: np.random.Generator | None = None, jitter: int = START_JITTER) -> list[ActionClip]:
    """One clip per run of a relevant action, in the order the runs happened.

    Actions absent from the trial give no clip; a trial without a timeline
    gives none at all (the caller decides what to do then).
    """
    if actions is None:
        return []
    relevant = set(int(a) for a in relevant_ids)
    clips = []
    for action_id, start, end in segments(actions):
        if action_id not in relevant:
            continue
        frames = np.arange(start, end + 1, dtype=np.int64)
        clips.append(ActionClip(action_id, start, end, equidistant(frames, n, _jitter(rng, jitter, len(frames)))))
    return clips


def default_other_counts(relevant_ids: Sequence[int], n: int) -> dict[int, int]:
    """Frames each non-chosen action gets when the task YAML gives no counts.

    Half of the budget goes to the other actions, split equally, so the
    chosen action always keeps at least half: for three relevant actions
    and N = 32 that is 8 each, close to the ARMBench split (8, 4, 4).
    """
    k = len(relevant_ids)
    if k <= 1:
        return {int(a): 0 for a in relevant_ids}
    each = max(1, (n // 2) // (k - 1))
    return {int(a): each for a in relevant_ids}


def variable_rate_counts(lengths: Mapping[int, int], chosen: int, n: int, other_counts: Mapping[int, int],
                         min_frames: int = MIN_ACTION_FRAMES) -> dict[int, int] | None:
    """Frames per action for a variable-frame-rate clip centred on ``chosen``.

    ``lengths`` maps each relevant action id to its number of frames in the
    trial (0 when absent). Actions shorter than ``min_frames`` get none;
    the chosen action gets what the others leave. None when the chosen
    action itself is too short to carry the clip (the variant is skipped).
    """
    if lengths.get(chosen, 0) < min_frames:
        return None
    counts: dict[int, int] = {}
    for action_id, length in lengths.items():
        if action_id == chosen:
            continue
        counts[action_id] = int(other_counts.get(action_id, 0)) if length >= min_frames else 0
    taken = sum(counts.values())
    if taken >= n:  # never starve the chosen action: scale the others down
        scale = (n // 2) / max(taken, 1)
        counts = {a: int(c * scale) for a, c in counts.items()}
        taken = sum(counts.values())
    counts[chosen] = n - taken
    return counts


def sample_variable_rate(actions: np.ndarray, relevant_ids: Sequence[int], n: int, chosen: int,
                         other_counts: Mapping[int, int] | None = None, min_frames: int = MIN_ACTION_FRAMES,
                         rng: np.random.Generator | None = None, jitter: int = START_JITTER) -> np.ndarray | None:
    """Action-aligned variable frame rate: most of ``n`` frames from ``chosen``, a few from the others.

    Frames of an action are taken at equal intervals over all its frames in
    the trial; the clip is returned in time order. None when the chosen
    action is absent or shorter than ``min_frames``.
    """
    actions = np.asarray(actions)
    relevant_ids = [int(a) for a in relevant_ids]
    others = dict(other_counts) if other_counts is not None else default_other_counts(relevant_ids, n)
    lengths = {a: int(np.count_nonzero(actions == a)) for a in relevant_ids}
    counts = variable_rate_counts(lengths, chosen, n, others, min_frames)
    if counts is None:
        return None
    parts = []
    for action_id, count in counts.items():
        frames = np.flatnonzero(actions == action_id)
        parts.append(equidistant(frames, count, _jitter(rng, jitter, len(frames) // max(count, 1))))
    return np.sort(np.concatenate(parts))


def sample_random_window(candidates: np.ndarray, n: int, n_dense: int, window: int,
                         start_fraction: float) -> np.ndarray:
    """Random (not action-aligned) variant: ``n_dense`` frames in a window, the rest spread outside it.

    ``start_fraction`` in [0, 1] places the window of ``window`` frames over
    the candidates; training draws it at random, test time uses fixed
    positions. Returned in time order.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    length = len(candidates)
    if length == 0 or n <= 0:
        return np.zeros(0, dtype=np.int64)
    window = int(min(max(window, 1), length))
    n_dense = int(min(max(n_dense, 0), n))
    start = int(round(min(max(start_fraction, 0.0), 1.0) * (length - window)))
    inside = candidates[start:start + window]
    outside = np.concatenate([candidates[:start], candidates[start + window:]])
    if len(outside) == 0:
        n_dense = n
    dense = equidistant(inside, n_dense)
    sparse = equidistant(outside, n - n_dense)
    return np.sort(np.concatenate([dense, sparse]))


@dataclass(frozen=True)
class SamplerConfig:
    """Everything a sampler needs besides the trial: read from the detector's config."""

    mode: str = "action_subset"
    n_frames: int = 16
    relevant_ids: tuple[int, ...] = ()
    other_counts: tuple[tuple[int, int], ...] = ()  # (action id, frames) for variable frame rate
    min_action_frames: int = MIN_ACTION_FRAMES
    jitter: int = START_JITTER
    augmentation: str | None = None  # training: None, "vfr" or "random"
    augmentation_probability: float = 0.5

    def others(self) -> dict[int, int]:
        if self.other_counts:
            return dict(self.other_counts)
        return default_other_counts(self.relevant_ids, self.n_frames)

    def dense_frames(self) -> int:
        """Frames of the dense window of the random variant: what a chosen action would get."""
        others = self.others()
        k = len(self.relevant_ids)
        taken = sum(sorted(others.values())[: max(k - 1, 0)])
        return max(1, self.n_frames - taken)


def _candidates(config: SamplerConfig, actions: np.ndarray | None, n_frames: int) -> np.ndarray:
    if config.mode == "uniform":
        return np.arange(n_frames, dtype=np.int64)
    found = relevant_frames(actions, config.relevant_ids, n_frames)
    return found if len(found) else np.arange(n_frames, dtype=np.int64)


def _present(config: SamplerConfig, actions: np.ndarray | None) -> list[int]:
    if actions is None:
        return []
    return [a for a in config.relevant_ids if np.any(np.asarray(actions) == a)]


def training_clip(config: SamplerConfig, actions: np.ndarray | None, n_frames: int,
                  rng: np.random.Generator) -> np.ndarray:
    """One randomised whole-trial clip for training (uniform or action subset, maybe augmented)."""
    if config.augmentation and rng.random() < config.augmentation_probability:
        present = _present(config, actions)
        if config.augmentation == "vfr" and present and actions is not None:
            chosen = int(rng.choice(present))
            clip = sample_variable_rate(actions, config.relevant_ids, config.n_frames, chosen, config.others(),
                                        config.min_action_frames, rng, config.jitter)
            if clip is not None:
                return clip
        if config.augmentation == "random":
            candidates = _candidates(config, actions, n_frames)
            k = max(len(config.relevant_ids), 1)
            return sample_random_window(candidates, config.n_frames, config.dense_frames(),
                                        max(len(candidates) // k, 1), float(rng.random()))
    if config.mode == "uniform":
        return sample_uniform(n_frames, config.n_frames, rng, config.jitter)
    return sample_action_subset(actions, config.relevant_ids, config.n_frames, rng, config.jitter, n_frames)


def test_clip(config: SamplerConfig, actions: np.ndarray | None, n_frames: int) -> np.ndarray:
    """The one deterministic whole-trial clip (no augmentation)."""
    if config.mode == "uniform":
        return sample_uniform(n_frames, config.n_frames)
    return sample_action_subset(actions, config.relevant_ids, config.n_frames, n_frames=n_frames)


def test_time_clips(config: SamplerConfig, actions: np.ndarray | None, n_frames: int,
                    augmentation: str | None) -> list[np.ndarray]:
    """Clips whose logits test-time augmentation averages: the plain clip plus one per variant.

    ``augmentation="vfr"``: one clip per relevant action present (and long
    enough); ``"random"``: one dense window at each of K equally spaced
    positions (K = number of relevant actions), deterministic so that
    evaluation is repeatable.
    """
    clips = [test_clip(config, actions, n_frames)]
    if augmentation == "vfr" and actions is not None:
        for chosen in _present(config, actions):
            clip = sample_variable_rate(actions, config.relevant_ids, config.n_frames, chosen, config.others(),
                                        config.min_action_frames)
            if clip is not None:
                clips.append(clip)
    elif augmentation == "random":
        candidates = _candidates(config, actions, n_frames)
        k = max(len(config.relevant_ids), 1)
        for j in range(k):
            clips.append(sample_random_window(candidates, config.n_frames, config.dense_frames(),
                                              max(len(candidates) // k, 1), j / max(k - 1, 1)))
    return clips
