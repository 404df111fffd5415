"""Thousands of trials (issue 17): the batch engine, the disk feature cache, streaming eval with --resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from taskmon.cli import main
from taskmon.errors import TaskmonError, TrialError
from taskmon.features.disk import DiskCache
from taskmon.pipeline.engine import Engine, run_trials


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Six small simulated Bookshelf trials (4 in the test split) and the expectations detector fitted on them."""
    simulator = pytest.importorskip("taskmon.simulator")
    root = tmp_path_factory.mktemp("scale_sim")
    simulator.simulate_dataset("bookshelf_place", 6, 3, root / "data", size=(64, 48), workers=1, progress=False)
    assert main(["fit", "--task", "bookshelf_place", "--trials", str(root / "data"), "--out", str(root / "models"),
                 "--detectors", "expectations", "--quiet", "--workers", "1", "--no-cache"]) == 0
    return root


def _eval(sim: Path, out: Path, *extra: str) -> dict:
    code = main(["eval", "--task", "bookshelf_place", "--trials", str(sim / "data"), "--models", str(sim / "models"),
                 "--out", str(out), "--quiet", "--no-cache", *extra])
    assert code == 0
    return json.loads((out / "metrics.json").read_text())


# -- the engine ------------------------------------------------------------------------------------------
def _square_or_fail(shared: int, item: int) -> int:
    if item == 3:
        raise TrialError(f"trial {item}: damaged")
    return shared + item * item


@pytest.mark.parametrize("workers", [1, 2])
def test_engine_gives_every_result_and_turns_a_failure_into_a_trial_problem(workers):
    outcomes = list(run_trials(_square_or_fail, 100, list(range(6)), engine=Engine("local", workers)))
    by_index = {o.index: o for o in outcomes}
    assert sorted(by_index) == list(range(6))
    assert {i: o.result for i, o in by_index.items() if o.problem is None} == {0: 100, 1: 101, 2: 104, 4: 116,
                                                                              5: 125}
    problem = by_index[3].problem
    assert problem is not None and problem.reason == "trial 3: damaged" and problem.trial == "3"


def _started(shared: int, item: tuple[str, int]) -> tuple[str, float]:
    import time

    started = time.monotonic()  # a worker takes its next item only when it has finished the last one
    time.sleep(0.2 * item[1])
    return item[0], started


def test_a_pool_takes_the_costliest_trials_first_and_keeps_each_result_at_its_index(tmp_path):
    from taskmon.pipeline.engine import _order, trial_size

    sizes = {"short": 1_000, "long": 50_000, "middle": 9_000, "missing": None}
    items = []
    for name, size in sizes.items():
        if size is not None:
            (tmp_path / name).mkdir()
            (tmp_path / name / "video.mp4").write_bytes(b"x" * size)
        items.append((len(items), tmp_path / name))
    assert [trial_size(item) for item in items] == [1_000, 50_000, 9_000, 0]
    assert _order(items, trial_size) == [1, 2, 0, 3]  # longest first, an unreadable trial last
    assert _order(items, None) == [0, 1, 2, 3]
    # two workers take the two costliest items; the cheapest starts only when one of them is done
    work = [("a", 1), ("b", 3), ("c", 2)]
    outcomes = list(run_trials(_started, 0, work, engine=Engine("local", 2), cost_of=lambda item: item[1]))
    assert {o.index: o.result[0] for o in outcomes} == {0: "a", 1: "b", 2: "c"}
    started = {o.result[0]: o.result[1] for o in outcomes}
    assert started["a"] > max(started["b"], started["c"])


def test_engine_fail_fast_raises_the_trials_own_error():
    with pytest.raises(TrialError, match="trial 3: damaged"):
        list(run_trials(_square_or_fail, 0, list(range(6)), engine=Engine("local", 2), fail_fast=True))


def test_engine_refuses_bad_settings_in_one_line():
    with pytest.raises(TaskmonError, match="--workers: expected a number of worker processes >= 1, got 0"):
        Engine("local", 0)
    with pytest.raises(TaskmonError, match="unknown engine 'dask'"):
        Engine("dask")
    with pytest.raises(TaskmonError, match="--address: only with --engine ray"):
        Engine("local", 2, "ray://head:10001")


# -- eval on workers, streaming, resume -----------------------------------------------------------------
def test_eval_with_two_workers_gives_the_metrics_and_scores_of_a_serial_run(sim, tmp_path):
    serial = _eval(sim, tmp_path / "serial", "--workers", "1")
    pooled = _eval(sim, tmp_path / "pooled", "--workers", "2")
    assert serial == pooled
    assert serial["n_trials"] == 4 and serial["n_failed_trials"] > 0  # simulator ground truth: the test split
    a, b = np.load(tmp_path / "serial" / "scores.npz"), np.load(tmp_path / "pooled" / "scores.npz")
    assert sorted(a.files) == sorted(b.files)
    for name in a.files:
        assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f")
    # one score file per trial, written as it was computed
    assert len(list((tmp_path / "pooled" / "trials").glob("*.scores"))) == 4


def test_eval_resume_reuses_the_score_files_and_recomputes_missing_or_damaged_ones(sim, tmp_path, capsys):
    out = tmp_path / "eval"
    first = _eval(sim, out, "--workers", "1")
    files = sorted((out / "trials").glob("*.scores"))
    files[0].unlink()  # as if the run was interrupted before this trial
    files[1].write_bytes(files[1].read_bytes()[:-20])  # a truncated file
    capsys.readouterr()
    resumed = _eval(sim, out, "--workers", "2", "--resume")
    assert resumed == first
    assert "note: resuming: 2 of 4 trials already evaluated" in capsys.readouterr().err
    assert len(list((out / "trials").glob("*.scores"))) == 4


def test_eval_resume_refuses_the_scores_of_other_models(sim, tmp_path, capsys):
    out = tmp_path / "eval"
    _eval(sim, out, "--workers", "1")
    other = json.loads((out / "trials" / "run.json").read_text())
    other["models"] = "0" * 32
    (out / "trials" / "run.json").write_text(json.dumps(other))
    code = main(["eval", "--task", "bookshelf_place", "--trials", str(sim / "data"), "--models",
                 str(sim / "models"), "--out", str(out), "--quiet", "--resume"])
    assert code == 1
    err = capsys.readouterr().err
    assert "--resume: the scores there are of other models or trials" in err and "Traceback" not in err


def test_eval_on_workers_skips_a_damaged_trial_and_exits_3(sim, tmp_path, capsys):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(sim / "data", data)
    split = json.loads((data / "split.json").read_text())
    bad = data / split["test"][1]
    (bad / "head_cam_ts.npy").write_bytes(b"not a numpy file")
    code = main(["eval", "--task", "bookshelf_place", "--trials", str(data), "--models", str(sim / "models"),
                 "--out", str(tmp_path / "eval"), "--quiet", "--workers", "2", "--no-cache"])
    assert code == 3
    written = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert written["n_trials"] == 3
    assert [Path(p["trial"]).name for p in written["failed_trials"]] == [bad.name]
    assert written["failed_trials"][0]["stage"] == "load"


def test_monitor_with_two_workers_writes_the_reports_of_a_serial_run(sim, tmp_path):
    reports = {}
    for workers in ("1", "2"):
        out = tmp_path / f"reports_{workers}"
        assert main(["monitor", "--task", "bookshelf_place", "--trial", str(sim / "data"), "--split", "test",
                     "--models", str(sim / "models"), "--out", str(out), "--no-html", "--no-video",
                     "--max-detector-ms", "0", "--workers", workers]) == 0
        reports[workers] = {p.parent.name: json.loads(p.read_text()) for p in out.glob("*/report.json")}
    assert len(reports["1"]) == 4

    def comparable(report: dict) -> dict:
        return {k: v for k, v in report.items() if k != "timings"}  # wall-clock timings differ

    assert {k: comparable(v) for k, v in reports["1"].items()} == {k: comparable(v) for k, v in reports["2"].items()}


def test_eval_help_shows_workers_engine_and_resume(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    shown = capsys.readouterr().out
    assert "--workers" in shown and "--engine" in shown and "--resume" in shown and "--cache-dir" in shown


# -- the disk feature cache ------------------------------------------------------------------------------
def test_disk_cache_evicts_the_least_recently_used_entries_past_its_bound(tmp_path):
    cache = DiskCache(tmp_path, max_mb=2.5 / 1024)  # 2.5 KB
    blob = np.zeros(900, np.uint8)  # about 1 KB an entry with its header
    for i, key in enumerate(["a", "b"]):
        assert cache.put(key, {0: blob + i})
        os.utime(cache._path(key), ns=(10**9 * (i + 1), 10**9 * (i + 1)))
    assert cache.get("a") is not None  # a read makes "a" the most recently used
    assert cache.put("c", {0: blob + 2})
    assert cache.get("b") is None  # the least recently used went
    assert np.array_equal(cache.get("a")[0], blob) and np.array_equal(cache.get("c")[0], blob + 2)
    info = cache.info()
    assert info.entries == 2 and info.bytes <= cache.max_bytes


def test_disk_cache_entry_that_fails_to_read_is_deleted_and_reported_missing(tmp_path):
    cache = DiskCache(tmp_path)
    cache.put("k", {0: np.arange(10.0)})
    path = cache._path("k")
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF  # one flipped byte in the payload: the checksum no longer matches
    path.write_bytes(bytes(data))
    assert cache.get("k") is None and cache.corrupt == 1 and not path.exists()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"garbage")  # not even the header
    assert cache.get("k") is None and cache.corrupt == 2


def _flow_pass(task, trial, cache_dir):
    """One run's pass over a trial's flow through a store with the disk cache; (values, flow computations)."""
    from taskmon.detectors.frames import replay_trial
    from taskmon.features.cache import FeatureCache
    from taskmon.features.store import FeatureStore, shared_features

    with shared_features(FeatureStore(disk=DiskCache(cache_dir))):
        cache = FeatureCache(task, ["flow"])
        values = [None if (f := c.features.get("flow")) is None or f.flow is None else f.flow.copy()
                  for c in replay_trial(task, trial, cache=cache)]
    return values, cache.compute_counts.get("flow", 0)


def test_a_second_run_reads_the_flow_from_disk_and_a_corrupt_entry_is_recomputed(sim, tmp_path):
    pytest.importorskip("cv2")
    from taskmon.task import load_task
    from taskmon.trial.layouts import find_trials, load_trial

    task = load_task("bookshelf_place")
    trial = load_trial(find_trials(sim / "data", "test")[0])
    first, computed = _flow_pass(task, trial, tmp_path)
    assert computed == trial.n_frames and sum(v is not None for v in first) == trial.n_frames - 1
    again, computed_again = _flow_pass(task, load_trial(trial.path), tmp_path)  # a new run: nothing in memory
    assert computed_again == 0
    assert all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(first, again))
    for entry in (tmp_path / "features").rglob("*.entry"):
        entry.write_bytes(entry.read_bytes()[:100])  # truncated
    third, computed_third = _flow_pass(task, load_trial(trial.path), tmp_path)
    assert computed_third == trial.n_frames
    assert all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(first, third))


def test_a_trial_whose_features_are_stored_is_known_to_be_on_disk(sim, tmp_path):
    pytest.importorskip("cv2")
    from taskmon.detectors.frames import replay_key
    from taskmon.features.cache import FeatureCache
    from taskmon.features.store import FeatureStore, shared_features
    from taskmon.task import load_task
    from taskmon.trial.layouts import find_trials, load_trial

    task = load_task("bookshelf_place")
    trial, other = (load_trial(p) for p in find_trials(sim / "data", "test")[:2])

    def stored(t) -> bool:
        with shared_features(FeatureStore(budget_mb=0, disk=DiskCache(tmp_path))):
            return FeatureCache(task, ["flow"]).on_disk(replay_key(t))

    assert not stored(trial)
    _flow_pass(task, trial, tmp_path)
    assert stored(load_trial(trial.path)) and not stored(other)
    with shared_features(FeatureStore(budget_mb=0, disk=DiskCache(tmp_path))):  # frames or not: other keys
        assert not FeatureCache(task, ["flow"]).on_disk(replay_key(trial, with_frames=False))


def test_the_trial_key_changes_with_the_trials_files(sim, tmp_path):
    import shutil

    from taskmon.features.store import trial_key
    from taskmon.trial.layouts import find_trials, load_trial

    source = find_trials(sim / "data", "test")[0]
    copy = tmp_path / source.name
    shutil.copytree(source, copy)
    before = trial_key(load_trial(copy))
    labels = np.load(copy / "wrench.npy")
    np.save(copy / "wrench.npy", labels + 1.0)  # a re-recorded sensor: its features must not be served
    assert trial_key(load_trial(copy)) != before


def test_cache_command_shows_and_clears_the_cache(tmp_path, capsys):
    cache = DiskCache(tmp_path / "c")
    cache.put("x", {0: np.zeros(100)})
    assert main(["cache", "info", "--cache-dir", str(tmp_path / "c")]) == 0
    shown = capsys.readouterr().out
    assert f"location  {tmp_path / 'c'}" in shown and "entries   1" in shown
    assert main(["cache", "clear", "--cache-dir", str(tmp_path / "c")]) == 0
    assert "removed 1 entry" in capsys.readouterr().out
    assert cache.info().entries == 0


def test_cache_size_bound_from_the_environment_is_checked(monkeypatch):
    monkeypatch.setenv("TASKMON_CACHE_MAX_MB", "lots")
    with pytest.raises(TaskmonError, match="TASKMON_CACHE_MAX_MB='lots': expected a size in MB"):
        DiskCache()


# -- Ray -----------------------------------------------------------------------------------------------
def test_ray_engine_on_a_local_instance_gives_the_metrics_of_the_local_pool(sim, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    pooled = _eval(sim, tmp_path / "pooled", "--workers", "2")
    # Ray's workers import the work function by module: this test module too
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)  # one local instance for the checks below
    try:
        on_ray = _eval(sim, tmp_path / "ray", "--engine", "ray")
        assert on_ray == pooled
        outcomes = {o.index: o for o in run_trials(_square_or_fail, 100, list(range(5)), engine=Engine("ray"))}
        assert outcomes[2].result == 104 and outcomes[3].problem.reason == "trial 3: damaged"
        with pytest.raises(TrialError, match="trial 3: damaged"):
            list(run_trials(_square_or_fail, 0, list(range(5)), engine=Engine("ray"), fail_fast=True))
    finally:
        ray.shutdown()


# -- fit: features extracted on workers into the disk cache ---------------------------------------------
def _thresholds(models: Path) -> dict:
    out = {}
    for entry in json.loads((models / "models.json").read_text())["detectors"]:
        out[entry["name"]] = json.loads((models / entry["dir"] / "detector.json").read_text())["calibration"]
    return out


def test_fit_on_workers_with_the_disk_cache_gives_the_thresholds_of_a_serial_fit(sim, tmp_path):
    pytest.importorskip("cv2")
    detectors = "camera_residual,body_residual"
    base = ["fit", "--task", "bookshelf_place", "--trials", str(sim / "data"), "--detectors", detectors, "--quiet"]
    assert main([*base, "--out", str(tmp_path / "serial"), "--workers", "1", "--no-cache"]) == 0
    cache = tmp_path / "cache"
    assert main([*base, "--out", str(tmp_path / "pooled"), "--workers", "2", "--cache-dir", str(cache)]) == 0
    def entries() -> dict[str, int]:  # entry -> inode: a rewritten entry is a new file renamed into place
        return {str(p): p.stat().st_ino for p in (cache / "features").rglob("*.entry")}

    filled = entries()
    assert filled  # the workers wrote every trial's shared features
    assert main([*base, "--out", str(tmp_path / "again"), "--workers", "1", "--cache-dir", str(cache)]) == 0
    assert entries() == filled  # the second fit read them and wrote none anew
    serial = _thresholds(tmp_path / "serial")
    assert serial == _thresholds(tmp_path / "pooled") == _thresholds(tmp_path / "again")
    assert set(serial) == {"camera_residual", "body_residual"} and all(serial.values())


# -- fit: a reproducible detector's fitted state from the disk cache ----------------------------------------
def _flow_predictor(task, **config):
    from taskmon_plugins.motion.flow_prediction import FlowPredictionDetector

    detector = FlowPredictionDetector(task, {**FlowPredictionDetector.check_config, **config})
    detector.expected_durations = {0: 1.0}
    return detector


def test_a_second_fit_of_the_flow_predictor_on_the_same_trials_reads_its_weights_from_the_disk_cache(sim, tmp_path):
    pytest.importorskip("cv2")
    pytest.importorskip("torch")
    from taskmon import load_task
    from taskmon.detectors.fitted import fit_detector
    from taskmon.features.store import FeatureStore, shared_features
    from taskmon.trial.layouts import load_trial

    task = load_task("bookshelf_place")
    trials = [load_trial(p) for p in sorted((sim / "data").glob("trial_*"))[:3]]
    cache = DiskCache(tmp_path / "cache")

    def fit(detector, on) -> bool:
        with shared_features(FeatureStore(disk=cache)):
            return fit_detector(detector, on)

    first, second = _flow_predictor(task), _flow_predictor(task)
    assert fit(first, trials) is False  # trained, and its state written
    assert fit(second, trials) is True  # read back, not trained
    assert second.fitted and second.train_losses == first.train_losses
    a, b = first.state_tensors(), second.state_tensors()
    assert a and a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    # the same weights a fresh training gives (the fit is reproducible), so the cache changes nothing
    with shared_features(FeatureStore()):  # no disk: always trains
        fresh = _flow_predictor(task)
        assert fit_detector(fresh, trials) is False
    assert all(np.array_equal(a[k], fresh.state_tensors()[k]) for k in a)
    # other trials, another seed, or an unreproducible setting (torch's thread count) train again
    assert fit(_flow_predictor(task), trials[:2]) is False
    assert fit(_flow_predictor(task, seed=1), trials) is False
    assert fit(_flow_predictor(task, train_threads=0), trials) is False
    assert fit(_flow_predictor(task, train_threads=0), trials) is False  # and nothing was stored for it


def test_a_damaged_fitted_state_in_the_cache_is_trained_again(sim, tmp_path):
    pytest.importorskip("cv2")
    pytest.importorskip("torch")
    from taskmon import load_task
    from taskmon.detectors.fitted import fit_detector, fit_key
    from taskmon.features.store import FeatureStore, shared_features
    from taskmon.trial.layouts import load_trial

    task = load_task("bookshelf_place")
    trials = [load_trial(p) for p in sorted((sim / "data").glob("trial_*"))[:2]]
    cache = DiskCache(tmp_path / "cache")
    with shared_features(FeatureStore(disk=cache)):
        trained = _flow_predictor(task)
        fit_detector(trained, trials)
        key = fit_key(trained, trials)
        state = cache.get(key)
        name = next(iter(state["tensors"]))
        state["tensors"][name] = state["tensors"][name][..., :1]  # the wrong shape for the network
        cache.put(key, state)
        again = _flow_predictor(task)
        assert fit_detector(again, trials) is False  # refused, trained, and stored right
        assert all(np.array_equal(v, again.state_tensors()[k]) for k, v in trained.state_tensors().items())
        assert fit_detector(_flow_predictor(task), trials) is True


def test_a_second_fit_with_the_disk_cache_trains_nothing_and_gives_the_same_models(sim, tmp_path):
    pytest.importorskip("cv2")
    base = ["fit", "--task", "bookshelf_place", "--trials", str(sim / "data"), "--detectors",
            "expectations,motion_expectation", "--quiet", "--workers", "1"]
    assert main([*base, "--out", str(tmp_path / "uncached"), "--no-cache"]) == 0
    cache = tmp_path / "cache"
    assert main([*base, "--out", str(tmp_path / "first"), "--cache-dir", str(cache)]) == 0
    assert main([*base, "--out", str(tmp_path / "second"), "--cache-dir", str(cache)]) == 0

    def fitted(models: Path) -> dict:
        return json.loads((models / "models.json").read_text())["fit"]["detectors"]

    assert "fit_from_cache" not in fitted(tmp_path / "first")["motion_expectation"]
    assert fitted(tmp_path / "second")["motion_expectation"]["fit_from_cache"] is True
    assert "fit_from_cache" not in fitted(tmp_path / "second")["expectations"]  # rules: nothing to keep
    assert _thresholds(tmp_path / "uncached") == _thresholds(tmp_path / "first") == _thresholds(tmp_path / "second")
    state = [json.loads((m / "detectors" / "motion_expectation" / "detector.json").read_text())["state"]
             for m in (tmp_path / "first", tmp_path / "second")]
    assert state[0] == state[1]
