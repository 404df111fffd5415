"""Training and inference of the segmentation network on trials.

:class:`SegmentationModel` owns everything between trials and
probabilities: the label vocabularies taken from the task (outcome 0 plus
the failure modes' class ids, the human actions, the robot actions), the
per-frame features and their standardisation, the MS-TCN and its training
loop, offline prediction over whole trials, and the frame-by-frame online
runner of the causal variant. The detector and the action predictor are
thin wrappers around it.

Two variants (thesis section 5.2.2.2): ``B`` keeps each trial's original
length; ``A`` resamples the features to ``per_action_samples`` frames per
robot action (16, so 80 frames for five actions), which equalises action
durations. Training draws A's frames at random inside each action (an
augmentation); evaluation always takes evenly spaced frames, so results
are deterministic (the reference code sampled at random at test time).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from taskmon_plugins.segmentation.features import (
    VIDEO_MODALITIES,
    FlowEncoder,
    Standardiser,
    cached_features,
    dataset_features,
    held_readings,
    make_encoder,
    sensor_arrays,
)
from taskmon_plugins.segmentation.network import MSTCN, NetworkShape, segmentation_loss
from taskmon_plugins.segmentation.streaming import CausalStream

from taskmon.errors import PluginError, TrialError
from taskmon.task.model import TaskModel
from taskmon.trial.trial import JOINT_POSITIONS, Trial, action_segments

IGNORE = -100

DEFAULTS: dict[str, Any] = {
    "variant": "B",
    "causal": False,
    "stages": 2,
    "layers": 10,
    "channels": 64,
    "dropout": 0.2,
    "modalities": ["rgb", "flow", "wrench", "gripper"],
    "heads": ["outcome", "human", "robot"],
    "head_weights": {},
    "smoothing": 0.15,
    "tau": 4.0,
    "lr": 5e-4,
    "epochs": 60,
    "batch_size": 8,
    "val_fraction": 0.2,
    "patience": 20,
    "per_action_samples": 16,
    "backbone": "small_cnn",
    "backbone_epochs": 4,
    "backbone_frames": 3000,
    "flow_size": [160, 120],
    "flow_grid": 4,
    "use_dataset_features": True,
    "seed": 0,
}


@dataclass
class Sample:
    """One trial as the network reads it."""

    name: str
    video: np.ndarray  # (T, Dv) standardised
    wrench: np.ndarray | None  # (T, 6) standardised
    gripper: np.ndarray | None  # (T, 1)
    joints: np.ndarray | None  # (T, J) standardised joint positions
    targets: dict[str, np.ndarray]  # head -> (T,) class index or IGNORE
    robot_actions: np.ndarray | None  # (T,) action ids (for variant A)


class Vocabulary:
    """Class index <-> task id for each head."""

    def __init__(self, task: TaskModel) -> None:
        self.ids = {
            "outcome": sorted(task.outcome_names()),
            "human": [h.id for h in task.human_actions],
            "robot": [a.id for a in task.actions],
        }
        self.names = {
            "outcome": [task.outcome_names()[i] for i in self.ids["outcome"]],
            "human": [h.name for h in task.human_actions],
            "robot": [a.name for a in task.actions],
        }
        self._index = {h: {v: i for i, v in enumerate(ids)} for h, ids in self.ids.items()}

    def size(self, head: str) -> int:
        return len(self.ids[head])

    def encode(self, head: str, values: np.ndarray) -> np.ndarray:
        index = self._index[head]
        return np.array([index.get(int(v), IGNORE) for v in np.asarray(values).reshape(-1)], dtype=np.int64)

    def decode(self, head: str, indices: np.ndarray) -> np.ndarray:
        ids = np.asarray(self.ids[head])
        return ids[np.asarray(indices, dtype=np.int64)]


class SegmentationModel:
    """Features + MS-TCN for one task, trainable on trials and runnable offline or online."""

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        self.task = task
        self.config = {**DEFAULTS, **dict(config or {})}
        unknown = set(self.config["modalities"]) - {"rgb", "flow", "wrench", "gripper", "joints"}
        if unknown:
            raise PluginError(f"segmentation: unknown modalities {sorted(unknown)} "
                              "(rgb, flow, wrench, gripper, joints)")
        if self.config["variant"] not in ("A", "B"):
            raise PluginError(f"segmentation: variant must be 'A' or 'B', got {self.config['variant']!r}")
        if self.config["variant"] == "A" and self.config["causal"]:
            raise PluginError("segmentation: variant A resamples whole actions and cannot be causal; use B")
        self.vocab = Vocabulary(task)
        heads = [h for h in self.config["heads"] if h in ("outcome", "human", "robot") and self.vocab.size(h) > 0]
        if self.config["variant"] == "A":
            heads = [h for h in heads if h != "robot"]  # A's frames are chosen by robot action already
        if not heads:
            raise PluginError(f"segmentation: no usable head among {self.config['heads']} for task {task.task!r}")
        self.heads = heads
        self.encoder = make_encoder(self.config) if "rgb" in self.config["modalities"] else None
        size = self.config["flow_size"]
        self.flow = (FlowEncoder((int(size[0]), int(size[1])), int(self.config["flow_grid"]))
                     if "flow" in self.config["modalities"] else None)
        self.video_norm: Standardiser | None = None
        self.wrench_norm: dict[str, Standardiser] = {}
        self.joints_norm: Standardiser | None = None
        self.joints_dim = 0
        self.network: MSTCN | None = None
        self.video_source: dict[str, str] = {}
        self.fit_stats: dict[str, Any] = {}
        self._memory: dict = {}

    # -- features ----------------------------------------------------------------------------
    def _video_part(self, trial: Trial, modality: str) -> np.ndarray:
        if self.config["use_dataset_features"]:
            shipped = dataset_features(trial, modality)
            if shipped is not None:
                self.video_source[modality] = "dataset"
                return shipped
        if modality == "rgb":
            encoder = self.encoder
            if trial.frames is None:
                return np.zeros((trial.n_frames, encoder.dim), np.float32)
            self.video_source[modality] = encoder.key
            return cached_features(trial, encoder.key, lambda: encoder.encode(list(trial.frames)), self._memory)
        flow = self.flow
        if trial.frames is None:
            return np.zeros((trial.n_frames, flow.dim), np.float32)
        self.video_source[modality] = flow.key
        return cached_features(trial, flow.key, lambda: flow.encode_all(trial.frames), self._memory)

    def raw_video(self, trial: Trial) -> np.ndarray:
        parts = [self._video_part(trial, m) for m in VIDEO_MODALITIES if m in self.config["modalities"]]
        if not parts:
            return np.zeros((trial.n_frames, 0), np.float32)
        return np.concatenate(parts, axis=1)

    def _wrench_norm(self, robot: str | None) -> Standardiser | None:
        return self.wrench_norm.get(robot or "", self.wrench_norm.get("*"))

    def sample(self, trial: Trial, with_targets: bool = True) -> Sample:
        video = self.raw_video(trial)
        if self.video_norm is not None and video.shape[1]:
            video = self.video_norm(video)
        wrench, gripper = sensor_arrays(trial)
        use_w = "wrench" in self.config["modalities"]
        use_g = "gripper" in self.config["modalities"]
        if use_w:
            wrench = np.zeros((trial.n_frames, 6)) if wrench is None else wrench
            norm = self._wrench_norm(trial.robot)
            wrench = norm(wrench) if norm is not None else wrench.astype(np.float32)
        if use_g:
            gripper = np.zeros((trial.n_frames, 1), np.float32) if gripper is None else gripper.astype(np.float32)
        joints = self._joints(trial) if "joints" in self.config["modalities"] else None
        targets = self.sample_targets(trial) if with_targets else {}
        return Sample(trial.name, video, wrench if use_w else None, gripper if use_g else None, joints, targets,
                      None if trial.actions is None else np.asarray(trial.actions))

    def _joints(self, trial: Trial) -> np.ndarray:
        raw = _filled_joints(trial)
        if raw is None:
            return np.zeros((trial.n_frames, self.joints_dim), np.float32)
        if self.joints_dim and raw.shape[1] != self.joints_dim:
            raise TrialError(f"trial {trial.name!r}: {raw.shape[1]} joint positions, the model was trained on "
                             f"{self.joints_dim}")
        return self.joints_norm(raw) if self.joints_norm is not None else raw.astype(np.float32)

    # -- variant A resampling ---------------------------------------------------------------------
    def frame_indices(self, sample: Sample, rng: np.random.Generator | None) -> np.ndarray:
        """All frames for B; for A, ``per_action_samples`` per robot-action run (random only in training)."""
        n = len(sample.video)
        if self.config["variant"] == "B":
            return np.arange(n)
        if sample.robot_actions is None:
            raise TrialError(f"trial {sample.name!r}: variant A needs the robot-action timeline "
                             "(robot_actions.npy or an action predictor)")
        k = int(self.config["per_action_samples"])
        out = []
        for _, start, end in action_segments(sample.robot_actions):
            if rng is None:
                out.append(np.round(np.linspace(start, end, k)).astype(int))
            else:
                out.append(np.sort(rng.integers(start, end + 1, size=k)))
        return np.concatenate(out)

    # -- training ---------------------------------------------------------------------------------
    def _shape(self, video_dim: int) -> NetworkShape:
        mods = self.config["modalities"]
        return NetworkShape(video_dim=video_dim, wrench_dim=6 if "wrench" in mods else 0,
                            gripper_dim=1 if "gripper" in mods else 0,
                            joints_dim=self.joints_dim if "joints" in mods else 0,
                            heads={h: self.vocab.size(h) for h in self.heads},
                            stages=int(self.config["stages"]), layers=int(self.config["layers"]),
                            channels=int(self.config["channels"]), causal=bool(self.config["causal"]),
                            dropout=float(self.config["dropout"]))

    def _fit_backbone(self, trials: Sequence[Trial], rng: np.random.Generator) -> None:
        if self.encoder is None or not hasattr(self.encoder, "net") or self.encoder.kind != "small_cnn":
            return
        if self.config["use_dataset_features"] and all(dataset_features(t, "rgb") is not None for t in trials):
            return
        with_video = [t for t in trials if t.frames is not None]
        if not with_video:
            return
        total = sum(t.n_frames for t in with_video)
        stride = max(1, int(np.ceil(total / int(self.config["backbone_frames"]))))
        frames, targets = [], {h: [] for h in self.heads}
        for trial in with_video:
            idx = np.arange(int(rng.integers(0, stride)), trial.n_frames, stride)
            frames.extend(trial.frames[int(i)] for i in idx)
            labels = self.sample_targets(trial)
            for h in self.heads:
                targets[h].append(labels[h][idx])
        y = {h: np.where(np.concatenate(v) == IGNORE, -1, np.concatenate(v)) for h, v in targets.items()}
        self.encoder.fit(np.stack(frames), y, epochs=int(self.config["backbone_epochs"]),
                         seed=int(self.config["seed"]))

    def sample_targets(self, trial: Trial) -> dict[str, np.ndarray]:
        m = trial.n_frames
        out = {}
        for head in self.heads:
            if head == "outcome":
                o = trial.labels.outcome
                out[head] = np.full(m, IGNORE if o is None else self.vocab.encode("outcome", [o])[0], np.int64)
            elif head == "human":
                out[head] = (np.full(m, IGNORE, np.int64) if trial.human_actions is None
                             else self.vocab.encode("human", trial.human_actions))
            else:
                out[head] = (np.full(m, IGNORE, np.int64) if trial.actions is None or trial.actions_predicted
                             else self.vocab.encode("robot", trial.actions))
        return out

    def fit(self, trials: Sequence[Trial], progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
        """Train backbone (small CNN), standardisers and MS-TCN; keeps the best state on a held-out part."""
        if not trials:
            raise TrialError("segmentation: no trials to train on")
        started = time.perf_counter()
        seed = int(self.config["seed"])
        rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        self._memory.clear()
        self._fit_backbone(trials, rng)
        t_backbone = time.perf_counter() - started
        raw = [self.raw_video(t) for t in trials]
        if raw[0].shape[1]:
            self.video_norm = Standardiser.fit(raw)
        by_robot: dict[str, list[np.ndarray]] = {}
        all_wrench = []
        for t in trials:
            w, _ = sensor_arrays(t)
            if w is not None:
                by_robot.setdefault(t.robot or "", []).append(w)
                all_wrench.append(w)
        self.wrench_norm = {r: Standardiser.fit(v) for r, v in by_robot.items()}
        if all_wrench:
            self.wrench_norm["*"] = Standardiser.fit(all_wrench)
        if "joints" in self.config["modalities"]:
            rows = [j for j in (_filled_joints(t) for t in trials) if j is not None]
            if not rows:
                raise TrialError("segmentation: modality 'joints' configured but no training trial has joint positions")
            self.joints_dim = rows[0].shape[1]
            self.joints_norm = Standardiser.fit([r for r in rows if r.shape[1] == self.joints_dim])
        samples = [self.sample(t) for t in trials]
        t_features = time.perf_counter() - started - t_backbone

        order = rng.permutation(len(samples))
        n_val = int(round(float(self.config["val_fraction"]) * len(samples))) if len(samples) >= 5 else 0
        val = [samples[i] for i in order[:n_val]]
        train = [samples[i] for i in order[n_val:]]
        self.network = MSTCN(self._shape(samples[0].video.shape[1]))
        opt = torch.optim.Adam(self.network.parameters(), lr=float(self.config["lr"]))
        epochs = int(self.config["epochs"])
        best, best_loss, since_best, history = None, float("inf"), 0, []
        batch_size = int(self.config["batch_size"])
        for epoch in range(epochs):
            self.network.train()
            perm = rng.permutation(len(train))
            epoch_loss = 0.0
            for start in range(0, len(train), batch_size):
                batch = [train[i] for i in perm[start:start + batch_size]]
                loss = self._loss(batch, rng)
                opt.zero_grad()
                loss.backward()
                opt.step()
                epoch_loss += float(loss.detach()) * len(batch)
            epoch_loss /= max(1, len(train))
            check = val if val else train
            self.network.eval()
            with torch.no_grad():
                val_loss = float(np.mean([float(self._loss(check[i:i + batch_size], None))
                                          for i in range(0, len(check), batch_size)]))
            history.append((epoch_loss, val_loss))
            if val_loss < best_loss - 1e-6:
                best_loss, best, since_best = val_loss, copy.deepcopy(self.network.state_dict()), 0
            else:
                since_best += 1
            if progress:
                progress(epoch + 1, epochs)
            if val and since_best >= int(self.config["patience"]):
                break
        if best is not None:
            self.network.load_state_dict(best)
        self.network.eval()
        self.fit_stats = {"trials": len(samples), "train": len(train), "val": len(val), "epochs": len(history),
                          "first_loss": history[0][0], "last_loss": history[-1][0], "best_val_loss": best_loss,
                          "seconds": time.perf_counter() - started, "seconds_backbone": t_backbone,
                          "seconds_features": t_features, "video_source": dict(self.video_source)}
        return self.fit_stats

    def _tensors(self, batch: Sequence[Sample], rng: np.random.Generator | None) -> tuple[Any, ...]:
        picked = [self.frame_indices(s, rng) for s in batch]
        t_max = max(len(p) for p in picked)
        b = len(batch)
        dv = batch[0].video.shape[1]
        video = torch.zeros(b, dv, t_max)
        wrench = torch.zeros(b, 6, t_max) if batch[0].wrench is not None else None
        gripper = torch.zeros(b, 1, t_max) if batch[0].gripper is not None else None
        joints = torch.zeros(b, self.joints_dim, t_max) if batch[0].joints is not None else None
        mask = torch.zeros(b, 1, t_max)
        targets = {h: torch.full((b, t_max), IGNORE, dtype=torch.long) for h in self.heads}
        for i, (s, idx) in enumerate(zip(batch, picked)):
            n = len(idx)
            video[i, :, :n] = torch.from_numpy(s.video[idx].T.copy())
            if wrench is not None:
                wrench[i, :, :n] = torch.from_numpy(np.asarray(s.wrench[idx], np.float32).T.copy())
            if gripper is not None:
                gripper[i, :, :n] = torch.from_numpy(np.asarray(s.gripper[idx], np.float32).T.copy())
            if joints is not None:
                joints[i, :, :n] = torch.from_numpy(np.asarray(s.joints[idx], np.float32).T.copy())
            mask[i, :, :n] = 1.0
            for h in self.heads:
                if h in s.targets:
                    targets[h][i, :n] = torch.from_numpy(s.targets[h][idx])
        return video, wrench, gripper, mask, targets, joints

    def _loss(self, batch: Sequence[Sample], rng: np.random.Generator | None) -> torch.Tensor:
        video, wrench, gripper, mask, targets, joints = self._tensors(batch, rng)
        outputs = self.network(video, wrench, gripper, mask, joints)
        weights = {h: float(self.config["head_weights"].get(h, 1.0)) for h in self.heads}
        return segmentation_loss(outputs, targets, mask, float(self.config["smoothing"]),
                                 float(self.config["tau"]), weights)

    # -- offline inference ----------------------------------------------------------------------------
    def _require(self) -> MSTCN:
        if self.network is None:
            raise PluginError("segmentation: the model is not trained (run taskmon fit first)")
        return self.network

    @torch.no_grad()
    def predict_sample(self, sample: Sample) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(frame indices used, {head: (T', K) probabilities of the last stage})."""
        network = self._require()
        network.eval()
        video, wrench, gripper, mask, _, joints = self._tensors([sample], None)
        last = network(video, wrench, gripper, mask, joints)[-1]
        idx = self.frame_indices(sample, None)
        return idx, {h: torch.softmax(v[0], dim=0).T.numpy() for h, v in last.items()}

    def predict_trial(self, trial: Trial) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return self.predict_sample(self.sample(trial, with_targets=False))

    # -- online ------------------------------------------------------------------------------------------
    def online(self) -> OnlineRunner:
        return OnlineRunner(self)

    # -- persistence ---------------------------------------------------------------------------------------
    def state_tensors(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.network is not None:
            out.update({f"net.{k}": v for k, v in self.network.state_dict().items()})
        if self.encoder is not None:
            out.update(self.encoder.state())
        return out

    def extra_state(self) -> dict[str, Any]:
        return {"video_dim": None if self.network is None else self.network.shape.video_dim,
                "video_norm": None if self.video_norm is None else self.video_norm.to_json(),
                "wrench_norm": {k: v.to_json() for k, v in self.wrench_norm.items()},
                "joints_dim": self.joints_dim,
                "joints_norm": None if self.joints_norm is None else self.joints_norm.to_json(),
                "video_source": self.video_source, "fit": self.fit_stats, "heads": self.heads,
                "vocabulary": self.vocab.ids}

    def load(self, tensors: Mapping[str, np.ndarray], state: Mapping[str, Any]) -> None:
        if state.get("vocabulary") and {k: list(v) for k, v in state["vocabulary"].items()} != self.vocab.ids:
            raise PluginError("segmentation: the saved model was trained on other classes than this task defines; "
                              "refit it")
        self.video_norm = Standardiser.from_json(state["video_norm"]) if state.get("video_norm") else None
        self.wrench_norm = {k: Standardiser.from_json(v) for k, v in (state.get("wrench_norm") or {}).items()}
        self.video_source = dict(state.get("video_source") or {})
        self.joints_dim = int(state.get("joints_dim") or 0)
        self.joints_norm = Standardiser.from_json(state["joints_norm"]) if state.get("joints_norm") else None
        self.fit_stats = dict(state.get("fit") or {})
        if self.encoder is not None:
            self.encoder.load_state(tensors)
        if state.get("video_dim") is not None:
            self.network = MSTCN(self._shape(int(state["video_dim"])))
            net_state = {k[4:]: torch.from_numpy(np.asarray(v).copy()) for k, v in tensors.items()
                         if k.startswith("net.")}
            self.network.load_state_dict(net_state)
            self.network.eval()


class OnlineRunner:
    """Frame-by-frame features and causal MS-TCN: what the monitor runs.

    ``step`` takes one frame (or None) and the sensor readings at that
    frame and returns the last stage's probabilities per head. Feature
    extraction time and network time are kept apart (``seconds``) because
    the acceptance budget is on the network's cost beyond extraction.
    """

    def __init__(self, model: SegmentationModel) -> None:
        network = model._require()
        self.model = model
        self.stream = CausalStream(network)
        self.flow = FlowEncoder(model.flow.size, model.flow.grid) if model.flow is not None else None
        if any(v == "dataset" for v in model.video_source.values()):
            raise PluginError("segmentation: this model was trained on features a dataset ships "
                              "(i3d_*.npy); online use needs features computed from frames (set "
                              "use_dataset_features: false and refit)")
        self.seconds = {"features": 0.0, "network": 0.0}
        self._last_wrench = np.zeros(6)
        self._last_gripper = 0.0
        self._last_joints = np.zeros(model.joints_dim)
        self.last: dict[str, np.ndarray] = {}  # the latest step's output
        self.frames = 0

    def reset(self) -> None:
        self.stream.reset()
        if self.flow is not None:
            self.flow.reset()
        self._last_wrench = np.zeros(6)
        self._last_gripper = 0.0
        self._last_joints = np.zeros(self.model.joints_dim)
        self.seconds = {"features": 0.0, "network": 0.0}
        self.last = {}
        self.frames = 0

    def video_vector(self, frame: np.ndarray | None) -> np.ndarray:
        model = self.model
        parts = []
        if model.encoder is not None:
            parts.append(np.zeros(model.encoder.dim, np.float32) if frame is None
                         else model.encoder.encode([frame])[0])
        if self.flow is not None:
            parts.append(np.zeros(self.flow.dim, np.float32) if frame is None else self.flow.step(frame))
        if not parts:
            return np.zeros(0, np.float32)
        video = np.concatenate(parts)[None]
        return (model.video_norm(video) if model.video_norm is not None else video)[0]

    def step(self, frame: np.ndarray | None, wrench: np.ndarray | None, gripper: float | None,
             robot: str | None = None, joints: np.ndarray | None = None) -> dict[str, np.ndarray]:
        t0 = time.perf_counter()
        video = self.video_vector(frame)
        w = g = None
        if self.stream.wrench is not None:
            if wrench is not None:
                good = np.isfinite(np.asarray(wrench, np.float64))
                self._last_wrench = np.where(good, wrench, self._last_wrench)
            norm = self.model._wrench_norm(robot)
            w = norm(self._last_wrench[None])[0] if norm is not None else self._last_wrench
        if self.stream.gripper is not None:
            if gripper is not None and np.isfinite(gripper):
                self._last_gripper = float(gripper)
            g = np.array([self._last_gripper])
        j = None
        if self.stream.joints is not None:
            if joints is not None and len(joints) == len(self._last_joints):
                good = np.isfinite(np.asarray(joints, np.float64))
                self._last_joints = np.where(good, joints, self._last_joints)
            norm = self.model.joints_norm
            j = norm(self._last_joints[None])[0] if norm is not None else self._last_joints
        t1 = time.perf_counter()
        out = self.stream.step(video, w, g, j)
        self.seconds["features"] += t1 - t0
        self.seconds["network"] += time.perf_counter() - t1
        self.last = out
        self.frames += 1
        return out


def _filled_joints(trial: Trial) -> np.ndarray | None:
    """Joint positions at the frame times, NaN held from the last reading."""
    return held_readings(trial.per_frame(JOINT_POSITIONS))
