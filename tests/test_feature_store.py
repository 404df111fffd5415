"""Shared features in one fit run: a second pass over a trial is served from the store, with the same values."""

from __future__ import annotations

import numpy as np
import pytest

from taskmon.detectors import replay
from taskmon.detectors.discovery import detector_class
from taskmon.features.cache import FeatureCache
from taskmon.features.store import FeatureStore, shared_features
from taskmon.simulator import simulate_trial
from taskmon.task import load_task


@pytest.fixture(scope="module")
def bookshelf():
    task = load_task("bookshelf_place")
    trials = [simulate_trial(task, rng=seed, failure=None, size=(80, 60), fps=10.0, name=f"t{seed}")
              for seed in (1, 2)]
    return task, trials


def _scores(detector, trial, cache=None) -> np.ndarray:
    return np.array([np.nan if s is None else (s.value if hasattr(s, "value") else float(s))
                     for _, s in replay(detector, trial, cache=cache)])


def test_two_detectors_share_flow_and_body_computed_once(bookshelf) -> None:
    task, trials = bookshelf
    camera = detector_class("camera_residual")(task)
    body = detector_class("body_residual")(task)
    plain_camera = [_scores(camera, t) for t in trials]
    plain_body = [_scores(body, t) for t in trials]
    with shared_features() as store:
        first = FeatureCache(task, body.features)
        shared_body = [_scores(body, t, first) for t in trials]
        second = FeatureCache(task, camera.features)
        shared_camera = [_scores(camera, t, second) for t in trials]
        assert len(store) > 0 and store.hits > 0
        # the second detector's pass computed no flow: every frame of it came from the first pass
        assert first.compute_counts.get("flow", 0) == sum(t.n_frames for t in trials)
        assert second.compute_counts.get("flow", 0) == 0
        again = FeatureCache(task, body.features)
        [_scores(body, t, again) for t in trials]
        assert sum(again.compute_counts.values()) == 0  # a third pass computes nothing at all
    for a, b in zip(plain_camera + plain_body, shared_camera + shared_body):
        np.testing.assert_array_equal(a, b)  # served values are the values a fresh computation gives
    assert len(store) == 0  # the block's own store is emptied when it ends


def test_a_stateful_feature_is_not_served_from_a_partial_pass(bookshelf) -> None:
    task, trials = bookshelf
    body = detector_class("body_residual")(task)
    with shared_features():
        cache = FeatureCache(task, body.features)
        stopped = replay(body, trials[0], cache=cache)
        for _ in range(3):  # a pass that stops early leaves an incomplete record
            next(stopped)
        stopped.close()
        fresh = FeatureCache(task, body.features)
        _scores(body, trials[0], fresh)
        assert fresh.compute_counts.get("flow", 0) == trials[0].n_frames


def test_the_store_keeps_to_its_budget() -> None:
    store = FeatureStore(budget_mb=1)
    for i in range(5):
        store.put((f"trial{i}", "flow"), {0: np.zeros(300_000, np.uint8)}, complete=True)
    assert store.used <= 1024 * 1024 and len(store) == 3  # the two least recently used trials went
    assert store.lookup(("trial0", "flow"), stateful=True) is None
    assert store.lookup(("trial4", "flow"), stateful=True) is not None


def test_no_store_outside_a_shared_features_block(bookshelf) -> None:
    task, _ = bookshelf
    assert FeatureCache(task, ()).store is None
