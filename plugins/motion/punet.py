"""A probabilistic U-Net (Kohl et al. 2018) for future optical flow (thesis section 4.3.3).

A U-Net maps a past flow frame to features; a prior network (past only)
and a posterior network (past and the true future, training only) each
give a Gaussian over a small latent; a sample of it, broadcast over the
image, joins the U-Net features in a head of 1x1 convolutions that outputs
the predicted flow. Training minimises reconstruction MSE + beta * KL(posterior
|| prior); at test time latents come from the prior, with fixed noise so
scores are reproducible.

:data:`THESIS` holds the reference settings (64x64 inputs); :data:`SMALL`
(the default, with 32x32 inputs in the detector) is about 100 times
cheaper, trains on two CPU cores in minutes and predicts a frame in a few
milliseconds, which the online budget needs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F


@dataclass
class PUNetConfig:
    filters: list[int] = field(default_factory=lambda: [8, 16, 32])
    latent: int = 6
    convs_per_block: int = 1
    head_layers: int = 3
    in_channels: int = 2
    beta: float = 10.0
    l2: float = 1e-5
    lr: float = 1e-3
    lr_decay: float = 0.999  # per epoch, exponential
    batch: int = 64
    epochs: int = 8

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any]) -> PUNetConfig:
        known = {k: v for k, v in config.items() if k in cls.__dataclass_fields__}
        return cls(**known)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


THESIS = {"filters": [32, 64, 128, 192], "latent": 6, "convs_per_block": 3, "head_layers": 4, "beta": 10.0,
          "l2": 1e-5, "lr": 1e-4, "lr_decay": 0.999, "batch": 128, "epochs": 50}
SMALL = PUNetConfig().to_json()


def _block(cin: int, cout: int, convs: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(convs):
        layers += [nn.Conv2d(cin if i == 0 else cout, cout, 3, padding=1), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class _Encoder(nn.Module):
    """Conv blocks with average pooling between them; returns every block's output (for skips)."""

    def __init__(self, cin: int, filters: Sequence[int], convs: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList()
        for i, f in enumerate(filters):
            self.blocks.append(_block(cin if i == 0 else filters[i - 1], f, convs))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outs = []
        for i, block in enumerate(self.blocks):
            if i > 0:
                x = F.avg_pool2d(x, 2)
            x = block(x)
            outs.append(x)
        return outs


class _Gaussian(nn.Module):
    """Encoder + global average + 1x1 conv to (mu, log sigma) of the latent."""

    def __init__(self, cin: int, filters: Sequence[int], convs: int, latent: int) -> None:
        super().__init__()
        self.encoder = _Encoder(cin, filters, convs)
        self.out = nn.Conv2d(filters[-1], 2 * latent, 1)
        self.latent = latent

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.encoder(x)[-1].mean(dim=(2, 3), keepdim=True)
        p = self.out(h).flatten(1)
        return p[:, :self.latent], p[:, self.latent:].clamp(-8.0, 4.0)


class ProbabilisticUNet(nn.Module):
    def __init__(self, config: PUNetConfig) -> None:
        super().__init__()
        self.config = config
        f, convs = list(config.filters), config.convs_per_block
        self.encoder = _Encoder(config.in_channels, f, convs)
        self.up = nn.ModuleList()
        for i in range(len(f) - 1, 0, -1):
            self.up.append(_block(f[i] + f[i - 1], f[i - 1], convs))
        self.prior = _Gaussian(config.in_channels, f, convs, config.latent)
        self.posterior = _Gaussian(2 * config.in_channels, f, convs, config.latent)
        head: list[nn.Module] = []
        cin = f[0] + config.latent
        for _ in range(max(config.head_layers - 1, 0)):
            head += [nn.Conv2d(cin, f[0], 1), nn.ReLU(inplace=True)]
            cin = f[0]
        head.append(nn.Conv2d(cin, config.in_channels, 1))
        self.head = nn.Sequential(*head)

    def features(self, past: torch.Tensor) -> torch.Tensor:
        skips = self.encoder(past)
        x = skips[-1]
        for block, skip in zip(self.up, reversed(skips[:-1])):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        return x

    def combine(self, features: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        tiled = z[:, :, None, None].expand(-1, -1, features.shape[2], features.shape[3])
        return self.head(torch.cat([features, tiled], dim=1))

    def loss(self, past: torch.Tensor, future: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(reconstruction MSE, KL(posterior || prior)), batch means."""
        mu_q, ls_q = self.posterior(torch.cat([past, future], dim=1))
        mu_p, ls_p = self.prior(past)
        z = mu_q + torch.exp(ls_q) * torch.randn_like(mu_q)
        pred = self.combine(self.features(past), z)
        mse = F.mse_loss(pred, future)
        var_q, var_p = torch.exp(2 * ls_q), torch.exp(2 * ls_p)
        kl = (ls_p - ls_q + (var_q + (mu_q - mu_p) ** 2) / (2 * var_p) - 0.5).sum(dim=1).mean()
        return mse, kl

    @torch.no_grad()
    def predict(self, past: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """(N, M, C, H, W) predictions for N past frames and M fixed standard-normal draws (M, latent)."""
        n, m = past.shape[0], noise.shape[0]
        feats = self.features(past)
        mu, ls = self.prior(past)
        z = (mu[:, None, :] + torch.exp(ls)[:, None, :] * noise[None]).reshape(n * m, -1)
        feats = feats[:, None].expand(-1, m, -1, -1, -1).reshape(n * m, *feats.shape[1:])
        return self.combine(feats, z).reshape(n, m, *past.shape[1:])
