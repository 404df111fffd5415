"""The multi-stage temporal convolutional network (MS-TCN) of thesis chapter 5.

Per-frame features (video features from a backbone or a dataset, plus
force-torque and gripper through small trainable 1D conv branches of 16
channels each) pass through stages of dilated residual layers (kernel 3,
dilation doubling per layer). Each stage predicts, per frame, the trial's
outcome and optionally the human's and the robot's action; later stages
refine the softmax of the previous one, which is what removes the
flicker of a single stage.

With ``causal=True`` every convolution pads on the left only, so the output
at frame t depends on frames 0..t and nothing later: the model can then run
online, frame by frame (see :mod:`taskmon_plugins.segmentation.streaming`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

HEADS = ("outcome", "human", "robot")


@dataclass
class NetworkShape:
    """Sizes of an MS-TCN: inputs, heads and stages x layers x channels."""

    video_dim: int
    wrench_dim: int = 0  # 0: no force-torque branch
    gripper_dim: int = 0  # 0: no gripper branch
    joints_dim: int = 0  # 0: no joint-position branch
    heads: dict[str, int] = field(default_factory=dict)  # head name -> classes (0 or absent: no head)
    stages: int = 2
    layers: int = 10
    channels: int = 64
    branch_channels: tuple[int, int] = (32, 16)
    causal: bool = False
    dropout: float = 0.2

    @property
    def active_heads(self) -> list[tuple[str, int]]:
        return [(h, self.heads[h]) for h in HEADS if self.heads.get(h, 0) > 0]

    @property
    def input_dim(self) -> int:
        branch = self.branch_channels[-1]
        return self.video_dim + branch * sum(bool(d) for d in (self.wrench_dim, self.gripper_dim, self.joints_dim))


class CausalConv1d(nn.Module):
    """Conv1d of kernel 3 that pads left only (causal) or both sides (offline)."""

    def __init__(self, c_in: int, c_out: int, dilation: int, causal: bool) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel_size=3, dilation=dilation)
        self.dilation = dilation
        self.causal = causal

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = self.dilation
        x = F.pad(x, (2 * d, 0) if self.causal else (d, d))
        return self.conv(x)


class SensorBranch(nn.Module):
    """Two conv blocks (k=3, batch norm, ReLU; 32 then 16 channels; dilation 2 then 4), per frame."""

    def __init__(self, c_in: int, channels: tuple[int, int], causal: bool) -> None:
        super().__init__()
        self.conv1 = CausalConv1d(c_in, channels[0], 2, causal)
        self.bn1 = nn.BatchNorm1d(channels[0])
        self.conv2 = CausalConv1d(channels[0], channels[1], 4, causal)
        self.bn2 = nn.BatchNorm1d(channels[1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(x)))


class DilatedResidual(nn.Module):
    def __init__(self, channels: int, dilation: int, causal: bool, dropout: float) -> None:
        super().__init__()
        self.dilated = CausalConv1d(channels, channels, dilation, causal)
        self.pointwise = nn.Conv1d(channels, channels, 1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        out = self.pointwise(F.relu(self.dilated(x)))
        return (x + self.dropout(out)) * mask


class Stage(nn.Module):
    def __init__(self, c_in: int, c_out: int, shape: NetworkShape) -> None:
        super().__init__()
        self.inp = nn.Conv1d(c_in, shape.channels, 1)
        self.layers = nn.ModuleList(DilatedResidual(shape.channels, 2 ** i, shape.causal, shape.dropout)
                                    for i in range(shape.layers))
        self.out = nn.Conv1d(shape.channels, c_out, 1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = self.inp(x) * mask
        for layer in self.layers:
            x = layer(x, mask)
        return self.out(x) * mask


class MSTCN(nn.Module):
    """Multi-stage TCN with one logit block per head; returns per-stage logits per head.

    Input: ``video`` (B, Dv, T), optional ``wrench`` (B, 6, T) and
    ``gripper`` (B, 1, T), ``joints`` (B, J, T), ``mask`` (B, 1, T) with 1 on valid frames.
    Output: list over stages of {head: (B, K, T) logits}.
    """

    def __init__(self, shape: NetworkShape) -> None:
        super().__init__()
        self.shape = shape
        self.wrench = SensorBranch(shape.wrench_dim, shape.branch_channels, shape.causal) if shape.wrench_dim else None
        self.gripper = (SensorBranch(shape.gripper_dim, shape.branch_channels, shape.causal)
                        if shape.gripper_dim else None)
        self.joints = (SensorBranch(shape.joints_dim, shape.branch_channels, shape.causal)
                       if shape.joints_dim else None)
        n_out = sum(k for _, k in shape.active_heads)
        if n_out == 0:
            raise ValueError("an MS-TCN needs at least one head")
        self.stages = nn.ModuleList([Stage(shape.input_dim, n_out, shape)]
                                    + [Stage(n_out, n_out, shape) for _ in range(shape.stages - 1)])

    def features(self, video: torch.Tensor, wrench: torch.Tensor | None,
                 gripper: torch.Tensor | None, joints: torch.Tensor | None = None) -> torch.Tensor:
        parts = [video] if video.shape[1] else []
        if self.wrench is not None:
            parts.append(self.wrench(wrench))
        if self.gripper is not None:
            parts.append(self.gripper(gripper))
        if self.joints is not None:
            parts.append(self.joints(joints))
        return torch.cat(parts, dim=1)

    def split(self, logits: torch.Tensor) -> dict[str, torch.Tensor]:
        out, start = {}, 0
        for head, k in self.shape.active_heads:
            out[head] = logits[:, start:start + k]
            start += k
        return out

    def refine_input(self, logits: torch.Tensor) -> torch.Tensor:
        """Softmax per head, concatenated: what the next stage reads."""
        return torch.cat([F.softmax(v, dim=1) for v in self.split(logits).values()], dim=1)

    def forward(self, video: torch.Tensor, wrench: torch.Tensor | None = None, gripper: torch.Tensor | None = None,
                mask: torch.Tensor | None = None, joints: torch.Tensor | None = None) -> list[dict[str, torch.Tensor]]:
        if mask is None:
            mask = torch.ones(video.shape[0], 1, video.shape[2], dtype=video.dtype, device=video.device)
        x = self.features(video, wrench, gripper, joints) * mask
        outputs = []
        logits = self.stages[0](x, mask)
        outputs.append(self.split(logits))
        for stage in self.stages[1:]:
            logits = stage(self.refine_input(logits) * mask, mask)
            outputs.append(self.split(logits))
        return outputs


def smoothing_loss(logits: torch.Tensor, mask: torch.Tensor, tau: float) -> torch.Tensor:
    """Truncated MSE between log-probabilities of consecutive frames (clamped at tau^2).

    The previous frame is detached, as in MS-TCN, so the loss pulls each
    frame towards its predecessor rather than both towards each other.
    """
    if logits.shape[2] < 2:
        return logits.sum() * 0.0
    logp = F.log_softmax(logits, dim=1)
    diff = (logp[:, :, 1:] - logp[:, :, :-1].detach()) ** 2
    diff = torch.clamp(diff, max=tau * tau)
    pair_mask = (mask[:, :, 1:] * mask[:, :, :-1])
    denom = pair_mask.sum() * logits.shape[1]
    return (diff * pair_mask).sum() / torch.clamp(denom, min=1.0)


def segmentation_loss(outputs: Sequence[dict[str, torch.Tensor]], targets: dict[str, torch.Tensor],
                      mask: torch.Tensor, smoothing: float = 0.15, tau: float = 4.0,
                      weights: dict[str, float] | None = None) -> torch.Tensor:
    """Sum over stages and heads of cross-entropy + ``smoothing`` * truncated MSE.

    ``targets[head]`` is (B, T) long with -100 on frames without a label
    (padding, trials without human actions, outcome frames not trained on).
    """
    weights = weights or {}
    total = outputs[0][next(iter(outputs[0]))].new_zeros(())
    for stage in outputs:
        for head, logits in stage.items():
            target = targets.get(head)
            if target is None or weights.get(head, 1.0) == 0.0:
                continue
            w = weights.get(head, 1.0)
            if bool((target >= 0).any()):
                total = total + w * F.cross_entropy(logits, target, ignore_index=-100)
            if smoothing > 0:
                total = total + w * smoothing * smoothing_loss(logits, mask, tau)
    return total
