"""Frame-by-frame inference of a causal MS-TCN, at constant cost per frame.

Re-running the causal network on the whole history at every frame costs
O(T) per frame and grows with the trial. A causal dilated convolution only
needs, per layer, the inputs at t, t - d and t - 2d; keeping a ring buffer
of the last 2d + 1 inputs per layer makes each frame cost O(layers x
channels^2), independent of how long the trial has run. The arithmetic is
plain numpy (tiny matrix-vector products are faster there than through
torch's dispatcher), with batch norm folded into the convolutions.

:class:`CausalStream` reproduces the causal network's full-sequence output
exactly (up to float rounding); the tests check that.
"""

from __future__ import annotations

import numpy as np
import torch
from taskmon_plugins.segmentation.network import MSTCN, CausalConv1d, SensorBranch, Stage


class _ConvTap:
    """One causal kernel-3 convolution with a ring buffer of its past inputs."""

    def __init__(self, conv: CausalConv1d, scale: np.ndarray | None = None, shift: np.ndarray | None = None) -> None:
        w = conv.conv.weight.detach().cpu().numpy().astype(np.float64)  # (O, I, 3)
        b = conv.conv.bias.detach().cpu().numpy().astype(np.float64)
        if scale is not None:  # fold a batch norm that follows the convolution
            w = w * scale[:, None, None]
            b = b * scale + shift
        self.weight = np.concatenate([w[:, :, 0], w[:, :, 1], w[:, :, 2]], axis=1)  # taps t-2d, t-d, t
        self.bias = b
        self.d = conv.dilation
        self.size = 2 * self.d + 1
        self.buffer = np.zeros((self.size, w.shape[1]))
        self.t = 0

    def reset(self) -> None:
        self.buffer[:] = 0.0
        self.t = 0

    def step(self, x: np.ndarray) -> np.ndarray:
        self.buffer[self.t % self.size] = x
        d = self.d
        stacked = np.concatenate([self.buffer[(self.t - 2 * d) % self.size], self.buffer[(self.t - d) % self.size], x])
        self.t += 1
        return self.weight @ stacked + self.bias


def _bn_affine(bn: torch.nn.BatchNorm1d) -> tuple[np.ndarray, np.ndarray]:
    var = bn.running_var.detach().cpu().numpy().astype(np.float64)
    mean = bn.running_mean.detach().cpu().numpy().astype(np.float64)
    gamma = bn.weight.detach().cpu().numpy().astype(np.float64)
    beta = bn.bias.detach().cpu().numpy().astype(np.float64)
    scale = gamma / np.sqrt(var + bn.eps)
    return scale, beta - mean * scale


class _BranchStream:
    def __init__(self, branch: SensorBranch) -> None:
        self.conv1 = _ConvTap(branch.conv1, *_bn_affine(branch.bn1))
        self.conv2 = _ConvTap(branch.conv2, *_bn_affine(branch.bn2))

    def reset(self) -> None:
        self.conv1.reset()
        self.conv2.reset()

    def step(self, x: np.ndarray) -> np.ndarray:
        return np.maximum(self.conv2.step(np.maximum(self.conv1.step(x), 0.0)), 0.0)


def _pointwise(conv: torch.nn.Conv1d) -> tuple[np.ndarray, np.ndarray]:
    return (conv.weight.detach().cpu().numpy()[:, :, 0].astype(np.float64),
            conv.bias.detach().cpu().numpy().astype(np.float64))


class _StageStream:
    def __init__(self, stage: Stage) -> None:
        self.inp = _pointwise(stage.inp)
        self.layers = [(_ConvTap(layer.dilated), _pointwise(layer.pointwise)) for layer in stage.layers]
        self.out = _pointwise(stage.out)

    def reset(self) -> None:
        for tap, _ in self.layers:
            tap.reset()

    def step(self, x: np.ndarray) -> np.ndarray:
        h = self.inp[0] @ x + self.inp[1]
        for tap, (w, b) in self.layers:
            h = h + (w @ np.maximum(tap.step(h), 0.0) + b)
        return self.out[0] @ h + self.out[1]


class CausalStream:
    """Feeds one frame's features at a time to a causal :class:`MSTCN` (in eval mode).

    ``step`` returns {head: probabilities (K,)} of the last stage for the
    frame just given, which equals the causal network's output at that
    frame over the whole sequence.
    """

    def __init__(self, model: MSTCN) -> None:
        if not model.shape.causal:
            raise ValueError("frame-by-frame inference needs a causal MS-TCN (causal: true)")
        self.heads = model.shape.active_heads
        self.wrench = _BranchStream(model.wrench) if model.wrench is not None else None
        self.gripper = _BranchStream(model.gripper) if model.gripper is not None else None
        self.joints = _BranchStream(model.joints) if model.joints is not None else None
        self.stages = [_StageStream(s) for s in model.stages]

    def reset(self) -> None:
        for part in [self.wrench, self.gripper, self.joints, *self.stages]:
            if part is not None:
                part.reset()

    def _split_softmax(self, logits: np.ndarray) -> list[np.ndarray]:
        out, start = [], 0
        for _, k in self.heads:
            z = logits[start:start + k]
            e = np.exp(z - z.max())
            out.append(e / e.sum())
            start += k
        return out

    def step(self, video: np.ndarray, wrench: np.ndarray | None = None,
             gripper: np.ndarray | None = None, joints: np.ndarray | None = None) -> dict[str, np.ndarray]:
        parts = [np.asarray(video, dtype=np.float64).reshape(-1)]
        if self.wrench is not None:
            parts.append(self.wrench.step(np.asarray(wrench, dtype=np.float64).reshape(-1)))
        if self.gripper is not None:
            parts.append(self.gripper.step(np.asarray(gripper, dtype=np.float64).reshape(-1)))
        if self.joints is not None:
            parts.append(self.joints.step(np.asarray(joints, dtype=np.float64).reshape(-1)))
        logits = self.stages[0].step(np.concatenate(parts))
        for stage in self.stages[1:]:
            logits = stage.step(np.concatenate(self._split_softmax(logits)))
        return {head: p for (head, _), p in zip(self.heads, self._split_softmax(logits))}
