"""Frame samplers of the video classifier: counts, order, short and absent actions."""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.video import sampling as s

# ARMBench-like timeline: 0 Pick (not relevant), 1 MoveDestination, 2 Wait, 3 Place, 4 idle (not relevant)
RELEVANT = (1, 2, 3)


def timeline(*lengths: int, ids: tuple[int, ...] = (0, 1, 2, 3, 4)) -> np.ndarray:
    return np.concatenate([np.full(n, a) for a, n in zip(ids, lengths)]).astype(np.int64)


def test_equidistant_covers_first_and_last_in_order():
    idx = s.equidistant(np.arange(100), 5)
    assert idx.tolist() == [0, 25, 50, 74, 99]  # rint(24.75) = 25, rint(74.25) = 74
    assert np.all(np.diff(idx) > 0)


def test_equidistant_repeats_frames_of_a_short_candidate_list():
    idx = s.equidistant(np.array([7, 8, 9]), 8)
    assert len(idx) == 8 and set(idx.tolist()) == {7, 8, 9}
    assert np.all(np.diff(idx) >= 0)


def test_equidistant_empty_and_offset():
    assert len(s.equidistant(np.array([], dtype=int), 4)) == 0
    assert s.equidistant(np.arange(10), 2, offset=4).tolist() == [4, 9]
    assert s.equidistant(np.arange(10), 2, offset=50).tolist() == [9, 9]  # offset clamped


def test_uniform_count_order_and_jitter_bounds():
    base = s.sample_uniform(200, 32)
    assert len(base) == 32 and base[0] == 0 and base[-1] == 199
    rng = np.random.default_rng(0)
    starts = {int(s.sample_uniform(200, 32, rng)[0]) for _ in range(200)}
    assert starts == {0, 1, 2, 3, 4}  # start jitter in [0, 4]
    for _ in range(20):
        idx = s.sample_uniform(200, 32, rng)
        assert len(idx) == 32 and np.all(np.diff(idx) >= 0) and idx[-1] == 199


def test_action_subset_only_relevant_frames():
    actions = timeline(20, 40, 15, 25, 30)
    idx = s.sample_action_subset(actions, RELEVANT, 32)
    assert len(idx) == 32
    assert set(actions[idx].tolist()) <= set(RELEVANT)
    assert idx[0] == 20 and idx[-1] == 20 + 40 + 15 + 25 - 1
    assert np.all(np.diff(idx) >= 0)


def test_action_subset_falls_back_to_whole_trial_when_no_relevant_action():
    actions = timeline(30, 20, ids=(0, 4))
    idx = s.sample_action_subset(actions, RELEVANT, 8)
    assert len(idx) == 8 and idx[0] == 0 and idx[-1] == 49


def test_action_subset_without_timeline_is_uniform():
    idx = s.sample_action_subset(None, RELEVANT, 4, n_frames=40)
    assert idx.tolist() == s.sample_uniform(40, 4).tolist()


def test_single_action_one_clip_per_run_in_order_absent_actions_skipped():
    actions = timeline(10, 30, 12, 3, 9, ids=(0, 1, 3, 2, 4))  # Wait (2) after Place (3), both present
    clips = s.single_action_clips(actions, RELEVANT, 8)
    assert [c.action_id for c in clips] == [1, 3, 2]
    for c in clips:
        assert len(c.indices) == 8
        assert np.all(actions[c.indices] == c.action_id)
        assert c.indices[0] == c.start and c.indices[-1] == c.end
    # a short (3-frame) action still gets a clip: frames repeat
    assert set(clips[2].indices.tolist()) == {40 + 12, 41 + 12, 42 + 12}
    absent = s.single_action_clips(timeline(10, 30, ids=(0, 1)), RELEVANT, 8)
    assert [c.action_id for c in absent] == [1]
    assert s.single_action_clips(None, RELEVANT, 8) == []


def test_single_action_loops_give_one_clip_per_run():
    actions = timeline(10, 10, 10, ids=(1, 0, 1))
    clips = s.single_action_clips(actions, RELEVANT, 4)
    assert [(c.start, c.end) for c in clips] == [(0, 9), (20, 29)]


def test_variable_rate_counts_armbench_split():
    lengths = {1: 60, 2: 30, 3: 40}
    others = {1: 8, 2: 4, 3: 4}
    assert s.variable_rate_counts(lengths, 1, 32, others) == {2: 4, 3: 4, 1: 24}
    assert s.variable_rate_counts(lengths, 2, 32, others) == {1: 8, 3: 4, 2: 20}
    assert s.variable_rate_counts(lengths, 3, 32, others) == {1: 8, 2: 4, 3: 20}


def test_variable_rate_short_actions_get_no_frames():
    others = {1: 8, 2: 4, 3: 4}
    counts = s.variable_rate_counts({1: 60, 2: 9, 3: 40}, 3, 32, others)
    assert counts == {1: 8, 2: 0, 3: 24}  # Wait has 9 < 10 frames: its 4 go to the chosen action
    assert s.variable_rate_counts({1: 60, 2: 9, 3: 40}, 2, 32, others) is None  # chosen too short
    assert s.variable_rate_counts({1: 60, 2: 10, 3: 40}, 2, 32, others) == {1: 8, 3: 4, 2: 20}  # 10 is enough


def test_variable_rate_absent_action_gives_its_frames_to_the_chosen_one():
    counts = s.variable_rate_counts({1: 60, 2: 0, 3: 40}, 1, 32, {1: 8, 2: 4, 3: 4})
    assert counts == {2: 0, 3: 4, 1: 28}
    assert s.variable_rate_counts({1: 60, 2: 0, 3: 40}, 2, 32, {1: 8, 2: 4, 3: 4}) is None


def test_variable_rate_others_never_starve_the_chosen_action():
    counts = s.variable_rate_counts({1: 60, 2: 30, 3: 40}, 1, 8, {2: 8, 3: 8})
    assert sum(counts.values()) == 8 and counts[1] >= 4


def test_sample_variable_rate_frames_order_and_membership():
    actions = timeline(20, 60, 30, 40, 10)
    others = {1: 8, 2: 4, 3: 4}
    for chosen, expect in ((1, {1: 24, 2: 4, 3: 4}), (2, {1: 8, 2: 20, 3: 4}), (3, {1: 8, 2: 4, 3: 20})):
        idx = s.sample_variable_rate(actions, RELEVANT, 32, chosen, others)
        assert len(idx) == 32 and np.all(np.diff(idx) >= 0)
        got = {a: int(np.sum(actions[idx] == a)) for a in RELEVANT}
        assert got == expect
    rng = np.random.default_rng(1)
    for _ in range(10):
        idx = s.sample_variable_rate(actions, RELEVANT, 32, 2, others, rng=rng)
        assert len(idx) == 32 and set(actions[idx].tolist()) <= set(RELEVANT)
    assert s.sample_variable_rate(timeline(20, 60, 5, 40, 10), RELEVANT, 32, 2, others) is None


def test_default_other_counts_for_other_tasks():
    assert s.default_other_counts((1, 2, 3), 32) == {1: 8, 2: 8, 3: 8}
    assert s.default_other_counts((1, 2, 3, 4, 5), 16) == {1: 2, 2: 2, 3: 2, 4: 2, 5: 2}
    assert s.default_other_counts((7,), 16) == {7: 0}


def test_random_window_dense_inside_sparse_outside():
    candidates = np.arange(100, 200)
    idx = s.sample_random_window(candidates, 32, 20, 25, 0.0)
    assert len(idx) == 32 and np.all(np.diff(idx) >= 0)
    assert np.sum(idx < 125) == 20
    idx = s.sample_random_window(candidates, 32, 20, 25, 1.0)
    assert np.sum(idx >= 175) == 20
    whole = s.sample_random_window(candidates, 8, 4, 500, 0.3)  # window larger than the candidates
    assert len(whole) == 8


def test_training_clip_modes_and_augmentation():
    actions = timeline(20, 60, 30, 40, 10)
    rng = np.random.default_rng(0)
    subset = s.SamplerConfig(mode="action_subset", n_frames=16, relevant_ids=RELEVANT)
    for _ in range(10):
        idx = s.training_clip(subset, actions, len(actions), rng)
        assert len(idx) == 16 and set(actions[idx].tolist()) <= set(RELEVANT)
    uniform = s.SamplerConfig(mode="uniform", n_frames=16, relevant_ids=RELEVANT)
    assert 0 in set(actions[s.training_clip(uniform, actions, len(actions), np.random.default_rng(3))].tolist())
    vfr = s.SamplerConfig(mode="action_subset", n_frames=16, relevant_ids=RELEVANT, augmentation="vfr",
                          augmentation_probability=1.0)
    counts = [np.bincount(actions[s.training_clip(vfr, actions, len(actions), rng)], minlength=5)
              for _ in range(30)]
    assert all(c.sum() == 16 for c in counts)
    assert {int(np.argmax(c)) for c in counts} == set(RELEVANT)  # every action gets chosen sometimes
    rnd = s.SamplerConfig(mode="action_subset", n_frames=16, relevant_ids=RELEVANT, augmentation="random",
                          augmentation_probability=1.0)
    for _ in range(5):
        idx = s.training_clip(rnd, actions, len(actions), rng)
        assert len(idx) == 16 and set(actions[idx].tolist()) <= set(RELEVANT)


def test_test_time_clips_are_deterministic_one_per_variant():
    actions = timeline(20, 60, 30, 40, 10)
    config = s.SamplerConfig(mode="action_subset", n_frames=16, relevant_ids=RELEVANT)
    plain = s.test_time_clips(config, actions, len(actions), None)
    assert len(plain) == 1
    vfr = s.test_time_clips(config, actions, len(actions), "vfr")
    assert len(vfr) == 4 and all(len(c) == 16 for c in vfr)
    again = s.test_time_clips(config, actions, len(actions), "vfr")
    assert all(np.array_equal(a, b) for a, b in zip(vfr, again))
    short_wait = timeline(20, 60, 6, 40, 10)
    assert len(s.test_time_clips(config, short_wait, len(short_wait), "vfr")) == 3  # Wait too short
    rnd = s.test_time_clips(config, actions, len(actions), "random")
    assert len(rnd) == 4


@pytest.mark.parametrize("n", [1, 7, 32])
def test_every_sampler_returns_exactly_n(n):
    actions = timeline(3, 4, 2, 11, 1)
    config = s.SamplerConfig(mode="action_subset", n_frames=n, relevant_ids=RELEVANT, augmentation="vfr",
                             augmentation_probability=1.0)
    rng = np.random.default_rng(0)
    assert len(s.sample_uniform(len(actions), n, rng)) == n
    assert len(s.sample_action_subset(actions, RELEVANT, n, rng)) == n
    assert len(s.training_clip(config, actions, len(actions), rng)) == n
    for clip in s.test_time_clips(config, actions, len(actions), "vfr"):
        assert len(clip) == n
