"""Procedural textures, drawn once per trial from its random generator.

Texture matters beyond looks: optical flow (and so every motion detector)
needs image gradients on the background to see the camera move. Each
texture has structure at several scales (planks, tiles, stripes) plus fine
grain, and its colours vary per trial (nominal variability).
"""

from __future__ import annotations

import cv2
import numpy as np


def _grain(rng: np.random.Generator, h: int, w: int, sigma: float, blur: int = 0) -> np.ndarray:
    g = rng.normal(0.0, sigma, size=(h, w)).astype(np.float32)
    if blur:
        g = cv2.GaussianBlur(g, (0, 0), blur)
    return g


def _finish(img: np.ndarray) -> np.ndarray:
    return np.clip(img, 0, 255).astype(np.uint8)


def wood_floor(rng: np.random.Generator, h: int = 420, w: int = 480) -> np.ndarray:
    """Planks along the texture's columns, each a slightly different tone, with grain and seams."""
    base = np.array([150, 105, 70], dtype=np.float32) * rng.uniform(0.8, 1.15)
    img = np.empty((h, w, 3), dtype=np.float32)
    plank = int(rng.integers(28, 40))
    for x0 in range(0, w, plank):
        tone = rng.uniform(0.82, 1.12)
        img[:, x0:x0 + plank] = base * tone
    streaks = _grain(rng, h, w, 10.0, 0)
    streaks = cv2.GaussianBlur(streaks, (0, 0), sigmaX=0.6, sigmaY=6.0)
    img += streaks[..., None]
    img[:, ::plank] *= 0.55
    for x0 in range(0, w, plank):  # staggered plank ends
        y = int(rng.integers(0, h))
        img[y:y + 2, x0:x0 + plank] *= 0.6
    img += _grain(rng, h, w, 4.0)[..., None]
    return _finish(img)


def tiled_floor(rng: np.random.Generator, h: int = 420, w: int = 480) -> np.ndarray:
    """Grey warehouse tiles with grout lines and stains."""
    base = rng.uniform(120, 170)
    img = np.full((h, w, 3), base, dtype=np.float32)
    img += _grain(rng, h, w, 18.0, 8)[..., None]
    tile = int(rng.integers(50, 70))
    img[::tile, :] *= 0.6
    img[:, ::tile] *= 0.6
    img += _grain(rng, h, w, 5.0)[..., None]
    return _finish(img)


def wallpaper(rng: np.random.Generator, h: int = 330, w: int = 480) -> np.ndarray:
    """Painted wall with soft vertical stripes, a skirting board and grain."""
    hue = rng.uniform(0, 1)
    base = np.array([205, 200, 185], dtype=np.float32) + 30 * np.array([np.cos(6.28 * hue), np.cos(6.28 * hue + 2),
                                                                         np.cos(6.28 * hue + 4)])
    img = np.tile(base, (h, w, 1)).astype(np.float32)
    period = rng.uniform(18, 34)
    stripes = 12 * (np.sin(np.arange(w) * 2 * np.pi / period) > 0.3)
    img -= stripes[None, :, None]
    img += _grain(rng, h, w, 14.0, 10)[..., None]
    img += _grain(rng, h, w, 4.0)[..., None]
    img[-12:] = np.array([235, 235, 230]) * rng.uniform(0.8, 1.0)  # skirting at the bottom (floor side)
    # a picture frame and a light switch: strong corners for flow
    y0, x0 = int(h * rng.uniform(0.15, 0.3)), int(w * rng.uniform(0.1, 0.6))
    ph, pw = int(h * 0.25), int(w * 0.18)
    img[y0:y0 + ph, x0:x0 + pw] = np.array([60, 50, 40])
    img[y0 + 5:y0 + ph - 5, x0 + 5:x0 + pw - 5] = rng.uniform(60, 220, size=3)
    img[y0 + 5 + ph // 3: y0 + ph - 5, x0 + 5:x0 + pw - 5] *= 0.7
    return _finish(img)


def wood_panel(rng: np.random.Generator, h: int = 200, w: int = 320) -> np.ndarray:
    """Shelf back panel: warm wood with horizontal grain."""
    base = np.array([170, 125, 80], dtype=np.float32) * rng.uniform(0.75, 1.1)
    img = np.tile(base, (h, w, 1)).astype(np.float32)
    grain = cv2.GaussianBlur(_grain(rng, h, w, 14.0), (0, 0), sigmaX=8.0, sigmaY=0.7)
    img += grain[..., None]
    img += _grain(rng, h, w, 3.0)[..., None]
    return _finish(img)


_BANK: dict[tuple[str, int, tuple], np.ndarray] = {}
VARIANTS = 4


def pick(rng: np.random.Generator, kind: str, *shape: int) -> np.ndarray:
    """A texture of ``kind`` (a function name above) for one trial.

    Drawing a texture costs tens of milliseconds, so each process keeps a
    small bank per kind (variants drawn from fixed seeds, hence the same in
    every process) and a trial picks a variant and shifts it: trials still
    differ, and the choice comes from the trial's generator, so the same
    seed gives the same texture.
    """
    variant = int(rng.integers(0, VARIANTS))
    key = (kind, variant, shape)
    if key not in _BANK:
        maker = {"wood_floor": wood_floor, "tiled_floor": tiled_floor, "wallpaper": wallpaper,
                 "wood_panel": wood_panel}[kind]
        _BANK[key] = maker(np.random.default_rng(np.random.SeedSequence([0x7E47, variant, len(kind)])), *shape)
    tex = _BANK[key]
    shift = int(rng.integers(0, tex.shape[1]))
    return np.ascontiguousarray(np.roll(tex, shift, axis=1))
