"""Clip classifiers: a small 3D CNN by default, torchvision video models when installed, sensor branches.

The thesis models (I3D, MViT-B at 32 x 224 x 224) cost seconds per clip on
a CPU; the default here is a four-block 3D CNN that trains from scratch on
simulated clips in minutes on two cores. Large models stay selectable
(``model: r3d_18 | s3d | mvit_v1_b | mvit_v2_s``) through torchvision,
imported only when asked for.

Fusion follows thesis chapter 5: each *head* unites the features of some
streams (intermediate fusion) and ends in its own linear classifier; the
logits of all heads are summed (late fusion). The I3D variants are head
layouts: A = every stream alone, B = RGB with force-torque and gripper plus
flow alone, C = flow with them plus RGB alone, D = both RGB and flow each
with force-torque and gripper.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from torch import nn

from taskmon.errors import ModelFileError, PluginError

#: Head layouts of the I3D variants of thesis Fig. 5.3.
VARIANTS: dict[str, list[list[str]]] = {
    "I3D-A": [["rgb"], ["flow"], ["wrench"], ["gripper"]],
    "I3D-B": [["rgb", "wrench", "gripper"], ["flow"]],
    "I3D-C": [["flow", "wrench", "gripper"], ["rgb"]],
    "I3D-D": [["rgb", "wrench", "gripper"], ["flow", "wrench", "gripper"]],
}
VIDEO_STREAMS = ("rgb", "flow")
TORCHVISION_MODELS = ("r3d_18", "s3d", "mvit_v1_b", "mvit_v2_s")
#: Kinetics-400 statistics the torchvision video models were trained with (RGB in [0, 1]).
KINETICS_MEAN = (0.43216, 0.394666, 0.37645)
KINETICS_STD = (0.22803, 0.22145, 0.216989)


def conv_block(cin: int, cout: int, stride: tuple[int, int, int]) -> nn.Sequential:
    return nn.Sequential(nn.Conv3d(cin, cout, 3, stride=stride, padding=1, bias=False),
                         nn.BatchNorm3d(cout), nn.ReLU(inplace=True))


class SmallVideoNet(nn.Module):
    """Four 3x3x3 conv blocks, global average pooling: ~100k parameters, CPU friendly.

    Space is halved in every block, time from the second on, so a
    16 x 64 x 64 clip ends as 64 channels of 2 x 4 x 4 before pooling.
    Input in [-1, 1].
    """

    def __init__(self, in_channels: int = 3, width: int = 16) -> None:
        super().__init__()
        w = width
        self.body = nn.Sequential(
            conv_block(in_channels, w, (1, 2, 2)),
            conv_block(w, 2 * w, (2, 2, 2)),
            conv_block(2 * w, 4 * w, (2, 2, 2)),
            conv_block(4 * w, 4 * w, (2, 2, 2)),
        )
        self.out_features = 4 * w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).mean(dim=(2, 3, 4))


class SensorBranch(nn.Module):
    """Thesis 5.2 force-torque / gripper encoder: two 1D conv blocks, pooled in time.

    conv k=3 (dilation 2) -> BN -> ReLU with 32 channels, then conv k=3
    (dilation 4) -> BN -> ReLU with 16 channels; the mean over time is the
    16-d feature.
    """

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv1d(in_channels, 32, 3, dilation=2, padding=2, bias=False), nn.BatchNorm1d(32), nn.ReLU(inplace=True),
            nn.Conv1d(32, 16, 3, dilation=4, padding=4, bias=False), nn.BatchNorm1d(16), nn.ReLU(inplace=True),
        )
        self.out_features = 16

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).mean(dim=2)


class TorchvisionVideo(nn.Module):
    """A torchvision video backbone with its classifier removed; RGB in [-1, 1] renormalised for it."""

    def __init__(self, name: str, weights: str | None = None) -> None:
        super().__init__()
        self.backbone, self.out_features = torchvision_backbone(name, weights)
        self.register_buffer("mean", torch.tensor(KINETICS_MEAN).view(1, 3, 1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(KINETICS_STD).view(1, 3, 1, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = ((x + 1.0) / 2.0 - self.mean) / self.std
        return self.backbone(x)


def _import_torchvision_video():  # noqa: ANN202 - returns a module
    try:
        from torchvision.models import video
    except Exception as exc:  # noqa: BLE001 - ImportError or a broken install (ABI mismatch)
        raise PluginError(
            "video_classifier: the model needs torchvision, which is not installed or does not import "
            f"({type(exc).__name__}: {exc}). Install taskmon[torchvision] matching your torch, or use "
            "model: small3d") from None
    return video


def read_weights(path: str | Path) -> dict[str, torch.Tensor]:
    """A user-provided state dict: safetensors, or a torch file read with ``weights_only=True``."""
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: weights file not found")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any decoding failure is a bad file
        raise ModelFileError(f"{path}: cannot read weights ({type(exc).__name__}: {exc})") from None
    if isinstance(state, Mapping) and "state_dict" in state and isinstance(state["state_dict"], Mapping):
        state = state["state_dict"]
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ModelFileError(f"{path}: not a state dict of tensors")
    return dict(state)


def torchvision_backbone(name: str, weights: str | None = None) -> tuple[nn.Module, int]:
    """Build ``name`` from torchvision (no download), load ``weights`` if given, drop its classifier."""
    if name not in TORCHVISION_MODELS:
        raise PluginError(f"video_classifier: unknown model {name!r} (choose small3d or one of "
                          f"{', '.join(TORCHVISION_MODELS)})")
    video = _import_torchvision_video()
    model = getattr(video, name)(weights=None)
    if weights:
        state = read_weights(weights)
        missing, unexpected = model.load_state_dict(state, strict=False)
        if unexpected or [k for k in missing if not k.startswith(("fc.", "head.", "classifier."))]:
            raise ModelFileError(f"{weights}: does not fit torchvision {name} (missing {list(missing)[:5]}, "
                                 f"unexpected {list(unexpected)[:5]})")
    if name == "r3d_18":
        features = model.fc.in_features
        model.fc = nn.Identity()
    elif name == "s3d":
        features = model.classifier[1].in_channels
        model = _S3DFeatures(model)
    else:
        features = model.head[-1].in_features
        model.head = nn.Identity()
    return model, features


class _S3DFeatures(nn.Module):
    """s3d ends in a 1x1 conv classifier over pooled maps; keep the pooled 1024-d features instead."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.features = model.features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x).mean(dim=(2, 3, 4))


def video_encoder(model: str, in_channels: int, width: int, weights: str | None) -> nn.Module:
    if model == "small3d":
        return SmallVideoNet(in_channels, width)
    if in_channels != 3:
        return SmallVideoNet(in_channels, width)  # flow stream: torchvision backbones expect RGB
    return TorchvisionVideo(model, weights)


class Head(nn.Module):
    """Intermediate fusion: concatenate the features of some streams, one linear classifier."""

    def __init__(self, streams: Sequence[str], n_outputs: int, sensor_channels: Mapping[str, int], model: str,
                 width: int, weights: str | None, dropout: float) -> None:
        super().__init__()
        self.streams = list(streams)
        encoders = {}
        for s in self.streams:
            if s == "rgb":
                encoders[s] = video_encoder(model, 3, width, weights)
            elif s == "flow":
                encoders[s] = video_encoder(model, 2, width, None)
            else:
                if s not in sensor_channels:
                    raise PluginError(f"video_classifier: stream {s!r} is not one of rgb, flow, "
                                      f"{', '.join(sensor_channels) or '(no sensors configured)'}")
                encoders[s] = SensorBranch(sensor_channels[s])
        self.encoders = nn.ModuleDict(encoders)
        features = sum(e.out_features for e in encoders.values())
        self.dropout = nn.Dropout(dropout)
        self.classifier = nn.Linear(features, n_outputs)

    def forward(self, inputs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        feats = torch.cat([self.encoders[s](inputs[s]) for s in self.streams], dim=1)
        return self.classifier(self.dropout(feats))


class ClipClassifier(nn.Module):
    """Heads whose logits are summed (late fusion); returns (heads, batch, outputs) per-head logits.

    Training sums one loss per head, so a late-fused stream learns exactly
    as if trained alone (thesis: "sum of the logits of separately trained
    streams"); prediction uses the sum of the heads' logits.
    """

    def __init__(self, heads: Sequence[Sequence[str]], n_outputs: int, sensor_channels: Mapping[str, int],
                 model: str = "small3d", width: int = 16, weights: str | None = None, dropout: float = 0.2) -> None:
        super().__init__()
        self.heads = nn.ModuleList(Head(h, n_outputs, sensor_channels, model, width, weights, dropout)
                                   for h in heads)

    def forward(self, inputs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        return torch.stack([h(inputs) for h in self.heads])


def head_layout(config: Mapping[str, object]) -> list[list[str]]:
    """Heads from ``variant`` (I3D-A..D) or explicit ``heads``, else one head of ``streams``."""
    variant = config.get("variant")
    if variant:
        if variant not in VARIANTS:
            raise PluginError(f"video_classifier: unknown variant {variant!r} (choose {', '.join(VARIANTS)})")
        return [list(h) for h in VARIANTS[str(variant)]]
    heads = config.get("heads")
    if heads:
        return [list(h) for h in heads]  # type: ignore[union-attr]
    return [list(config.get("streams") or ["rgb"])]  # type: ignore[arg-type]


def streams_of(heads: Sequence[Sequence[str]]) -> list[str]:
    seen: list[str] = []
    for head in heads:
        for s in head:
            if s not in seen:
                seen.append(s)
    return seen
