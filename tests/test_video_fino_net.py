"""Real FINO-Net clips (Baxter, 224x224 GIFs) through the video classifier's pipeline.

The clips have no recorded action boundaries; the test gives them the
approach / act / retract timeline in thirds (what an action predictor would
provide) and checks that they decode, sample, crop with the failure_baxter
task's ROIs, train one tiny epoch and give a verdict. Skips without the
real fixtures.
"""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.video import sampling
from taskmon_plugins.video.detector import VideoClassifierDetector

from taskmon.task.loading import load_task
from taskmon.trial.loaders.fino_net import load_clip

pytestmark = pytest.mark.real


@pytest.fixture(scope="module")
def clips(real_fixtures):
    folder = real_fixtures / "fino_net"
    paths = sorted(folder.glob("*.gif"))
    if not paths:
        pytest.skip(f"no FINO-Net GIFs in {folder}")
    trials = []
    for path in paths:
        trial = load_clip(path)
        thirds = np.minimum(np.arange(trial.n_frames) * 3 // trial.n_frames, 2)
        trial.actions = thirds.astype(np.int64)
        trials.append(trial)
    return trials


def test_fino_net_clips_decode_sample_and_crop(clips):
    task = load_task("failure_baxter")
    detector = VideoClassifierDetector(task, {"n_frames": 8, "size": 32, "progress": False})
    assert detector.sampler.relevant_ids == (1, 2)  # act and retract; approach is not relevant
    for trial in clips:
        assert trial.frames is not None and 39 <= trial.n_frames <= 129
        prepared = detector.prepare(trial)
        assert prepared.frames.shape == (trial.n_frames, 32, 32, 3)
        first = trial.frames[0]
        assert first.shape == (224, 224, 3) and first.dtype == np.uint8
        # approach, act and retract all crop to the workspace box [16, 48, 208, 224]
        assert (prepared.boxes == [16, 48, 208, 224]).all()
        subset = sampling.sample_action_subset(trial.actions, detector.sampler.relevant_ids, 8)
        assert len(subset) == 8 and np.all(trial.actions[subset] >= 1) and np.all(np.diff(subset) >= 0)
        tta = sampling.test_time_clips(detector.sampler, trial.actions, trial.n_frames, "vfr")
        assert len(tta) == 3 and all(len(c) == 8 for c in tta)  # act and retract are >= 10 frames


def test_fino_net_clips_train_one_epoch_and_give_verdicts(clips):
    task = load_task("failure_baxter")
    detector = VideoClassifierDetector(task, {"n_frames": 8, "size": 24, "width": 4, "epochs": 1,
                                              "batch_size": 5, "progress": False, "threads": 1})
    detector.fit(clips)
    outcomes = {t.labels.outcome for t in clips}
    assert outcomes == {0, 1}
    for trial in clips[:2]:
        verdict = detector.predict_trial(trial)
        assert verdict is not None and 0.0 <= verdict.value <= 1.0
        assert verdict.failure_mode == "manipulation_failed"
