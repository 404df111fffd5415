"""Per-frame inputs of the segmentation network: video features and sensor arrays.

A temporal network reads one feature vector per frame. Video features come
from a backbone run on each frame once (a small CNN trained here from
scratch by default, or a torchvision 2D network with weights the user
provides), from dense optical flow pooled on a grid, or from a dataset that
ships its own (HFD's ``i3d_kinetics_rgb.npy`` / ``i3d_kinetics_flow.npy``,
used as they are). Extraction is the expensive part, so each trial's
features are cached on disk next to it (``<trial>/features/<key>.npy`` with
a JSON sidecar holding the key, version and frame count; a mismatch
recomputes). Force-torque and gripper are passed on raw: the network's
trainable 1D conv branches turn them into 16 channels each.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from taskmon.errors import PluginError, TrialError
from taskmon.trial.trial import GRIPPER, WRENCH, Trial

FEATURE_VERSION = 1
DATASET_FILES = {"rgb": "i3d_kinetics_rgb.npy", "flow": "i3d_kinetics_flow.npy"}
VIDEO_MODALITIES = ("rgb", "flow")


# -- backbones -------------------------------------------------------------------------
class SmallCNN(nn.Module):
    """Four conv layers on a 64x48 RGB frame in [-1, 1]; a 64-d embedding per frame."""

    def __init__(self, dim: int = 64) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2, padding=2), nn.BatchNorm2d(16), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.BatchNorm2d(32), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.BatchNorm2d(32), nn.ReLU(),
            nn.AdaptiveAvgPool2d((2, 2)), nn.Flatten(), nn.Linear(128, dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def frames_to_tensor(frames: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """(N, H, W, 3) uint8 RGB -> (N, 3, h, w) float in [-1, 1] (the range the backbones expect)."""
    import cv2

    w, h = size
    batch = np.stack([cv2.resize(np.asarray(f), (w, h), interpolation=cv2.INTER_AREA) for f in frames])
    x = torch.from_numpy(batch).float().permute(0, 3, 1, 2)
    return x / 127.5 - 1.0


class SmallCNNEncoder:
    """The default backbone: a small CNN trained from scratch on the training trials' frames.

    It learns to tell the per-frame labels the segmentation network will
    learn (outcome, human action, robot action) from single frames, then is
    frozen; its embedding is the RGB feature. The cache key carries a hash
    of its weights, so features of another training run are never reused.
    """

    kind = "small_cnn"

    def __init__(self, dim: int = 64, size: tuple[int, int] = (64, 48), seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.net = SmallCNN(dim)
        self.net.eval()
        self.dim = dim
        self.size = (int(size[0]), int(size[1]))

    @property
    def key(self) -> str:
        digest = hashlib.sha1()
        for name, tensor in sorted(self.net.state_dict().items()):
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().numpy().tobytes())
        return f"small_cnn-{self.size[0]}x{self.size[1]}-{digest.hexdigest()[:10]}"

    def fit(self, frames: np.ndarray, targets: Mapping[str, np.ndarray], epochs: int = 4, seed: int = 0) -> None:
        """Train on frames (N, H, W, 3) with per-frame class targets (N,) per head (-1 = unknown)."""
        generator = torch.Generator().manual_seed(seed)
        x_all = frames_to_tensor(frames, self.size)
        heads = {k: int(np.max(v)) + 1 for k, v in targets.items() if len(v) and np.max(v) >= 0}
        if not heads:
            return
        torch.manual_seed(seed)
        linear = nn.ModuleDict({k: nn.Linear(self.dim, n) for k, n in heads.items()})
        y = {k: torch.from_numpy(np.asarray(targets[k], dtype=np.int64)) for k in heads}
        opt = torch.optim.Adam(list(self.net.parameters()) + list(linear.parameters()), lr=1e-3)
        self.net.train()
        n = len(x_all)
        for _ in range(epochs):
            order = torch.randperm(n, generator=generator)
            for start in range(0, n, 64):
                idx = order[start:start + 64]
                emb = self.net(x_all[idx])
                loss = sum(F.cross_entropy(linear[k](emb), y[k][idx], ignore_index=-1) for k in heads)
                opt.zero_grad()
                loss.backward()
                opt.step()
        self.net.eval()

    @torch.no_grad()
    def encode(self, frames: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
        out = [self.net(frames_to_tensor(frames[i:i + 128], self.size)) for i in range(0, len(frames), 128)]
        return torch.cat(out).numpy().astype(np.float32) if out else np.zeros((0, self.dim), np.float32)

    def state(self) -> dict[str, torch.Tensor]:
        return {f"backbone.{k}": v for k, v in self.net.state_dict().items()}

    def load_state(self, tensors: Mapping[str, np.ndarray]) -> None:
        state = {k[len("backbone."):]: torch.from_numpy(np.asarray(v)) for k, v in tensors.items()
                 if k.startswith("backbone.")}
        self.net.load_state_dict(state)
        self.net.eval()


class TorchvisionEncoder:
    """A torchvision 2D classifier (resnet18, ...) with user-provided weights, its classifier removed.

    Never downloads: ``weights`` must name a local state-dict file (.pth /
    .pt / .safetensors). torchvision is optional and imported only here.
    """

    kind = "torchvision"
    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, arch: str, weights: str | Path | None, size: tuple[int, int] = (224, 224)) -> None:
        try:
            import torchvision
        except Exception as exc:  # noqa: BLE001 - absent or broken install: one clear message
            raise PluginError(f"backbone 'torchvision:{arch}' needs torchvision, which does not import here "
                              f"({type(exc).__name__}: {exc}); install taskmon[torchvision] or use the "
                              "default backbone 'small_cnn'") from None
        if not weights:
            raise PluginError(f"backbone 'torchvision:{arch}' needs 'backbone_weights': a local weights file "
                              "(taskmon never downloads weights)")
        path = Path(weights)
        if not path.exists():
            raise PluginError(f"{path}: backbone weights file not found")
        builder = getattr(torchvision.models, arch, None)
        if builder is None:
            raise PluginError(f"torchvision has no model named {arch!r}")
        net = builder(weights=None)
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(str(path), map_location="cpu", weights_only=True)
        try:
            net.load_state_dict(state)
        except RuntimeError as exc:
            raise PluginError(f"{path}: weights do not fit torchvision {arch}: {exc}") from None
        for attr in ("fc", "classifier", "head", "heads"):
            if hasattr(net, attr):
                setattr(net, attr, nn.Identity())
                break
        self.net = net.eval()
        self.size = (int(size[0]), int(size[1]))
        digest = hashlib.sha1(path.read_bytes()).hexdigest()[:10]
        self.key = f"tv_{arch}-{self.size[0]}x{self.size[1]}-{digest}"
        self.dim = int(self.encode(np.zeros((1, 32, 32, 3), np.uint8)).shape[1])

    @torch.no_grad()
    def encode(self, frames: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
        mean = torch.tensor(self.MEAN).view(1, 3, 1, 1)
        std = torch.tensor(self.STD).view(1, 3, 1, 1)
        out = []
        for i in range(0, len(frames), 32):
            x = (frames_to_tensor(frames[i:i + 32], self.size) + 1.0) / 2.0
            out.append(self.net((x - mean) / std).flatten(1))
        return torch.cat(out).numpy().astype(np.float32)

    def fit(self, frames: np.ndarray, targets: Mapping[str, np.ndarray], epochs: int = 0, seed: int = 0) -> None:
        """Pretrained backbones stay frozen."""

    def state(self) -> dict[str, torch.Tensor]:
        return {}

    def load_state(self, tensors: Mapping[str, np.ndarray]) -> None:
        """Weights come from the user's file, not from the model folder."""


def make_encoder(config: Mapping[str, Any]) -> SmallCNNEncoder | TorchvisionEncoder:
    """The backbone named by ``config['backbone']``: 'small_cnn' or 'torchvision:<arch>'."""
    name = str(config.get("backbone", "small_cnn"))
    if name == "small_cnn":
        return SmallCNNEncoder(int(config.get("backbone_dim", 64)), tuple(config.get("backbone_size", (64, 48))),
                               int(config.get("seed", 0)))
    if name.startswith("torchvision:"):
        return TorchvisionEncoder(name.split(":", 1)[1], config.get("backbone_weights"),
                                  tuple(config.get("backbone_size", (224, 224))))
    raise PluginError(f"unknown backbone {name!r} (use 'small_cnn' or 'torchvision:<arch>', e.g. "
                      "'torchvision:resnet18' with backbone_weights)")


# -- optical flow ------------------------------------------------------------------------
class FlowEncoder:
    """Dense DIS optical flow between consecutive frames, pooled on a grid.

    Per cell: mean dx, mean dy (in fractions of the image width per frame)
    and mean magnitude; frame 0 has no predecessor and gets zeros (the
    reference code filled it with +15 px, a defect not to repeat).
    """

    def __init__(self, size: tuple[int, int] = (160, 120), grid: int = 4) -> None:
        self.size = (int(size[0]), int(size[1]))
        self.grid = int(grid)
        self.dim = 3 * self.grid * self.grid
        self.key = f"flow_dis-{self.size[0]}x{self.size[1]}-g{self.grid}"
        self._dis = None
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def _gray(self, frame: np.ndarray) -> np.ndarray:
        import cv2

        small = cv2.resize(np.asarray(frame), self.size, interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)

    def step(self, frame: np.ndarray) -> np.ndarray:
        import cv2

        gray = self._gray(frame)
        previous, self._previous = self._previous, gray
        if previous is None:
            return np.zeros(self.dim, np.float32)
        if self._dis is None:
            self._dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
        flow = self._dis.calc(previous, gray, None) / float(self.size[0])
        return self.pool(flow)

    def pool(self, flow: np.ndarray) -> np.ndarray:
        """Cell means of dx, dy and magnitude (sums over row, then column blocks: no Python loop)."""
        h, w = flow.shape[:2]
        g = self.grid
        ys = np.linspace(0, h, g + 1).astype(int)
        xs = np.linspace(0, w, g + 1).astype(int)
        mag = np.sqrt(flow[..., 0] ** 2 + flow[..., 1] ** 2)
        stacked = np.dstack([flow[..., 0], flow[..., 1], mag]).astype(np.float64)
        sums = np.add.reduceat(np.add.reduceat(stacked, ys[:-1], axis=0), xs[:-1], axis=1)  # (g, g, 3)
        means = sums / np.outer(np.diff(ys), np.diff(xs))[:, :, None]
        return (means.transpose(2, 0, 1).reshape(-1) * 100.0).astype(np.float32)  # percent of width per frame

    def encode_all(self, frames: Iterable[np.ndarray]) -> np.ndarray:
        self.reset()
        rows = [self.step(f) for f in frames]
        self.reset()
        return np.stack(rows) if rows else np.zeros((0, self.dim), np.float32)


# -- the on-disk cache next to a trial -------------------------------------------------------
def _cache_paths(trial: Trial, key: str) -> tuple[Path, Path] | None:
    if trial.path is None:
        return None
    folder = Path(trial.path) / "features"
    return folder / f"{key}.npy", folder / f"{key}.json"


def cached_features(trial: Trial, key: str, compute: Any, memory: dict | None = None) -> np.ndarray:
    """``compute()`` once per (trial, key): from memory, from ``<trial>/features/<key>.npy``, or fresh.

    The sidecar JSON must hold the same key, feature version and frame count,
    otherwise the file is stale and is recomputed. A trial folder that cannot
    be written (read-only fixtures) still works, without a disk cache.
    """
    mem_key = (trial.name, str(trial.path), trial.n_frames, key)
    if memory is not None and mem_key in memory:
        return memory[mem_key]
    paths = _cache_paths(trial, key)
    value = None
    if paths is not None and paths[0].exists() and paths[1].exists():
        try:
            meta = json.loads(paths[1].read_text())
            if (meta.get("key") == key and meta.get("version") == FEATURE_VERSION
                    and meta.get("n_frames") == trial.n_frames):
                value = np.load(paths[0])
                if value.shape[0] != trial.n_frames:
                    value = None
        except (OSError, ValueError):
            value = None
    if value is None:
        value = np.asarray(compute(), dtype=np.float32)
        if paths is not None:
            try:
                paths[0].parent.mkdir(exist_ok=True)
                np.save(paths[0], value)
                paths[1].write_text(json.dumps({"key": key, "version": FEATURE_VERSION, "n_frames": trial.n_frames}))
            except OSError:
                pass
    if memory is not None:
        memory[mem_key] = value
    return value


def dataset_features(trial: Trial, modality: str) -> np.ndarray | None:
    """Features a dataset ships in the trial folder (HFD I3D), or None."""
    if trial.path is None or modality not in DATASET_FILES:
        return None
    path = Path(trial.path) / DATASET_FILES[modality]
    if not path.exists():
        return None
    try:
        value = np.load(path).astype(np.float32)
    except (OSError, ValueError) as exc:
        raise TrialError(f"{path}: not a readable .npy array ({exc})") from None
    if value.ndim != 2 or value.shape[0] != trial.n_frames:
        raise TrialError(f"{path}: expected shape ({trial.n_frames}, D) (one row per frame), got {value.shape}")
    bad = np.argwhere(~np.isfinite(value))
    if len(bad):
        raise TrialError(f"{path}: non-finite value at index {tuple(int(v) for v in bad[0])}")
    return value


# -- sensors ------------------------------------------------------------------------------
def sensor_arrays(trial: Trial) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(wrench (M, 6), gripper (M, 1)) at the frame times, NaN held from the last reading (0 before any)."""
    return held_readings(trial.per_frame(WRENCH)), held_readings(trial.per_frame(GRIPPER))


def held_readings(values: np.ndarray | None) -> np.ndarray | None:
    if values is None:
        return None
    out = np.array(values, dtype=np.float64)
    last = np.zeros(out.shape[1])
    for i in range(len(out)):
        bad = ~np.isfinite(out[i])
        out[i, bad] = last[bad]
        last = out[i]
    return out


@dataclass
class Standardiser:
    """Per-dimension z-scoring learned on training trials (per robot for force-torque, as in HFD)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, rows: Sequence[np.ndarray]) -> Standardiser:
        stacked = np.concatenate([np.asarray(r, np.float64) for r in rows]) if rows else np.zeros((1, 1))
        std = stacked.std(axis=0)
        return cls(stacked.mean(axis=0), np.where(std > 1e-8, std, 1.0))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return ((np.asarray(x, np.float64) - self.mean) / self.std).astype(np.float32)

    def to_json(self) -> dict[str, list[float]]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Standardiser:
        return cls(np.asarray(data["mean"], np.float64), np.asarray(data["std"], np.float64))
