"""e_o: how far the current optical flow is from the flow predicted from the past (thesis section 4.3.3).

Models: ``punet`` (probabilistic U-Net, :mod:`.punet`; ``preset: thesis``
gives the reference network, the default ``small`` fits the online budget)
and ``copy`` (the prediction is the previous flow frame, the thesis'
baseline). Inputs are 64x64 (thesis preset; 32x32 with the small default) flow frames (centre crop, resize, the thesis
encoding shifted to [-0.5, 0.5]) of one of four variants: ``plain``,
``registered`` (camera motion removed), ``masked`` (robot body zeroed),
``masked_registered``.

A/B/M inference: the current frame is predicted from each of the frames
A..A+B steps back, with M latent samples from the prior each (fixed,
seeded noise: evaluation is deterministic); e_o is the smallest MSE. In
training, n is drawn uniformly from [A, A+B]. The first flow frame of a
trial duplicates the second (never a fake +15 px frame).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field, field_validator
from taskmon_plugins.motion.features import VARIANT_FEATURES, VARIANTS, flow_variant
from taskmon_plugins.motion.flow import to_network_input
from taskmon_plugins.motion.motion_expectation import _contexts
from taskmon_plugins.motion.punet import SMALL, THESIS, ProbabilisticUNet, PUNetConfig

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, FrameContext, ProgressCallback, Score
from taskmon.errors import TaskmonError
from taskmon.features.cache import FeatureCache
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial

log = logging.getLogger(__name__)


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Run a small network on ``n`` threads (more only spin against the other pipeline stages), then restore."""
    before = torch.get_num_threads()
    if n > 0 and n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n > 0 and n != before:
            torch.set_num_threads(before)


class FlowPredictionConfig(DetectorConfig):
    """Settings of the ``flow_prediction`` detector."""

    model: Literal["punet", "copy"] = Field(default="punet", description=(
        "punet: the probabilistic U-Net predicts the next flows; copy: the last flow is the prediction (baseline)."))
    variant: Literal[VARIANTS] = Field(  # type: ignore[valid-type]
        default="masked", description="Which flow the network sees: " + ", ".join(VARIANTS) + ".")
    preset: Literal["small", "thesis"] = Field(default="small", description="Network size (thesis: the thesis' net).")
    A: int = Field(default=5, ge=1, description="Past flows the network reads.")
    B: int = Field(default=4, ge=0, description="Future flows it predicts.")
    M: int = Field(default=1, ge=1, description="Latent samples per prediction.")
    size: int | None = Field(default=None, ge=8, description="Input side in pixels; null: 64 for thesis, 32 for small.")
    seed: int = Field(default=0, description="Seed of the network's initialisation and noise.")
    max_train_pairs: int = Field(default=6000, ge=1, description="Training pairs kept (a random subset beyond).")
    network: dict[str, Any] = Field(default_factory=dict, description="Overrides of the preset's network settings.")
    max_train_s: float | None = Field(default=600, ge=0, description="Training time budget in seconds (0 or null: none).")
    threads: int = Field(default=1, ge=0, description="Torch threads while scoring (0: torch's default).")
    train_threads: int = Field(default=1, ge=0, description="Torch threads while training (0: torch's default).")

    @field_validator("network")
    @classmethod
    def _known_network_settings(cls, value: dict[str, Any]) -> dict[str, Any]:
        unknown = sorted(set(value) - set(PUNetConfig.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown network setting(s) {unknown} (known: {', '.join(PUNetConfig.__dataclass_fields__)})")
        return value


class FlowPredictionDetector(Detector):
    name: ClassVar[str] = "flow_prediction"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("video",)
    features: ClassVar[tuple[str, ...]] = ("flow", "registration", "body")
    per_action_thresholds: ClassVar[bool] = False
    config_model: ClassVar[type[DetectorConfig]] = FlowPredictionConfig
    config: FlowPredictionConfig
    #: Fast settings for the conformance kit (taskmon.testing.check_detector): a tiny network, two epochs.
    check_config: ClassVar[dict[str, Any]] = {
        "network": {"filters": [4, 8], "convs_per_block": 1, "head_layers": 2, "epochs": 2, "batch": 16},
        "max_train_pairs": 200}

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        variant = self.config.variant
        preset = {"small": SMALL, "thesis": THESIS}[self.config.preset]
        self.network_config = PUNetConfig.from_mapping({**preset, **self.config.network})
        self.features = VARIANT_FEATURES[variant]  # type: ignore[misc]  # what this instance reads
        # input size: the thesis' 64x64 with its network, 32x32 with the small default
        self.size = int(self.config["size"] or (64 if self.config["preset"] == "thesis" else 32))
        self.A, self.B, self.M = int(self.config["A"]), int(self.config["B"]), int(self.config["M"])
        if self.config["model"] == "copy":
            self.A, self.B = 1, 0
        self.net: ProbabilisticUNet | None = None
        generator = torch.Generator().manual_seed(int(self.config["seed"]))
        self.noise = torch.randn(max(self.M, 1), self.network_config.latent, generator=generator)
        self.history: deque[np.ndarray] = deque(maxlen=self.A + self.B + 1)
        self.train_losses: list[float] = []
        self.cut_short = False  # the last training stopped at max_train_s, before its epochs were done

    def fit_is_reproducible(self) -> bool:
        """One training thread, seeded, all epochs run: the same trials give bit-identical weights."""
        return self.config.model == "punet" and int(self.config.train_threads) == 1 and not self.cut_short

    def reset(self) -> None:
        self.history.clear()

    # -- inputs ------------------------------------------------------------------------
    def _input(self, cache: FeatureCache) -> np.ndarray | None:
        flow = flow_variant(cache, str(self.config["variant"]))
        if flow is None:
            return None
        return to_network_input(flow, self.size)

    def sequences(self, trials: Sequence[Trial]) -> list[np.ndarray]:
        """Per trial, the (T, 2, S, S) float16 network inputs of every frame (frame 0 duplicates frame 1)."""
        out = []
        cache = FeatureCache(self.task, self.features)
        for trial in trials:
            frames = []
            for context in _contexts(self, trial, cache):
                x = self._input(context.features)
                if x is not None:
                    frames.append(x.astype(np.float16))
            if frames:
                frames.insert(0, frames[0])
                out.append(np.stack(frames))
        return out

    # -- learning ----------------------------------------------------------------------
    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        if self.config["model"] == "copy":
            self.fitted = True
            return
        torch.manual_seed(int(self.config["seed"]))
        rng = np.random.default_rng(int(self.config["seed"]))
        seqs = self.sequences(trials)
        self.fit_sequences(seqs, rng, progress, time_budget_s=float(self.config["max_train_s"] or 0) or None)

    def fit_sequences(self, seqs: Sequence[np.ndarray], rng: np.random.Generator,
                      progress: ProgressCallback | None = None, time_budget_s: float | None = None) -> None:
        """Train on per-trial sequences of network inputs (what :meth:`sequences` returns).

        ``train_threads`` (default 1) fixes the float summation order of the
        convolutions, so the same seed gives bit-identical weights; 0 uses
        torch's default thread count (faster on an idle machine, not
        bit-reproducible).
        """
        with _torch_threads(int(self.config["train_threads"])):
            self._train(seqs, rng, progress, time_budget_s)

    def _train(self, seqs: Sequence[np.ndarray], rng: np.random.Generator,
               progress: ProgressCallback | None, time_budget_s: float | None) -> None:
        import time

        cfg = self.network_config
        self.net = ProbabilisticUNet(cfg)
        targets = [(i, t) for i, s in enumerate(seqs) for t in range(1, len(s))]
        if not targets:
            raise TaskmonError(f"{self.instance_name}: no flow frames to train on (trials without video?)")
        if len(targets) > int(self.config["max_train_pairs"]):
            pick = rng.choice(len(targets), int(self.config["max_train_pairs"]), replace=False)
            targets = [targets[i] for i in pick]
        optimiser = torch.optim.Adam(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.l2)
        schedule = torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma=cfg.lr_decay)
        self.net.train()
        self.train_losses = []
        self.cut_short = False
        start = time.perf_counter()
        for epoch in range(cfg.epochs):
            order = rng.permutation(len(targets))
            total, batches = 0.0, 0
            for b0 in range(0, len(order), cfg.batch):
                idx = order[b0:b0 + cfg.batch]
                past, future = [], []
                for k in idx:
                    i, t = targets[k]
                    n = int(rng.integers(self.A, self.A + self.B + 1))
                    past.append(seqs[i][max(t - n, 0)])
                    future.append(seqs[i][t])
                p = torch.from_numpy(np.stack(past).astype(np.float32))
                f = torch.from_numpy(np.stack(future).astype(np.float32))
                mse, kl = self.net.loss(p, f)
                loss = mse + cfg.beta * kl / float(f[0].numel())  # KL per output value, like the MSE
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                total += float(loss.detach())
                batches += 1
            schedule.step()
            self.train_losses.append(total / max(batches, 1))
            if progress:
                progress(epoch + 1, cfg.epochs)
            if time_budget_s is not None and time.perf_counter() - start > time_budget_s and epoch + 1 < cfg.epochs:
                self.cut_short = True
                log.warning("%s: training stopped at max_train_s=%g after %d of %d epochs", self.instance_name,
                            time_budget_s, epoch + 1, cfg.epochs)
                break
        self.net.eval()
        self.fitted = True

    # -- scoring -----------------------------------------------------------------------
    def errors(self, current: np.ndarray, pasts: list[np.ndarray]) -> np.ndarray:
        """MSE of the current frame against the prediction from each past frame and noise sample: (N, M)."""
        if self.config["model"] == "copy" or self.net is None:
            return np.array([[float(np.mean((current - p) ** 2))] for p in pasts])
        past = torch.from_numpy(np.stack(pasts).astype(np.float32))
        with _torch_threads(int(self.config["threads"])):
            pred = self.net.predict(past, self.noise[:max(self.M, 1)]).numpy()
        return np.mean((pred - current[None, None]) ** 2, axis=(2, 3, 4))

    def score_frame(self, context: FrameContext) -> Score | None:
        x = self._input(context.features)
        if x is None:
            return None
        if not self.history:
            self.history.append(x)  # the first flow frame stands in for the missing frame 0
        pasts = [self.history[-n] if n <= len(self.history) else self.history[0]
                 for n in range(self.A, self.A + self.B + 1)]
        self.history.append(x)
        err = self.errors(x, pasts)
        value = float(err.min())
        if not math.isfinite(value):
            return None
        action = context.action.name or "the current action"
        return Score(value=value, evidence=(f"the optical flow differs from the flow predicted from the past "
                                            f"(MSE {value:.4f}) during {action}"),
                     details={"best_n": int(self.A + int(np.argmin(err.min(axis=1))))})

    # -- persistence -------------------------------------------------------------------
    def state_tensors(self) -> dict[str, np.ndarray]:
        if self.net is None:
            return {}
        return {f"net.{k}": v.detach().cpu().numpy() for k, v in self.net.state_dict().items()}

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        weights = {k[4:]: torch.from_numpy(np.array(v)) for k, v in tensors.items() if k.startswith("net.")}
        if not weights:
            return
        self.net = ProbabilisticUNet(self.network_config)
        try:
            self.net.load_state_dict(weights)
        except RuntimeError as exc:
            raise TaskmonError(f"{self.instance_name}: saved network does not match its config ({exc})") from None
        self.net.eval()

    def extra_state(self) -> dict[str, Any]:
        return {"train_losses": self.train_losses}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.train_losses = list(state.get("train_losses", []))
