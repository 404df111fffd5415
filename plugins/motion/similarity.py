"""Similarity transforms of the image plane, parametrised about the image centre.

Registration (observed) and kinematics (expected) both describe the camera's
image motion between consecutive frames as a similarity; comparing their
translations gives e_c. Parametrising about the image centre keeps the
translation independent of the rotation, as the Fourier-Mellin estimate is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """x_t - c = scale * R(rotation) (x_{t-1} - c) + (tx, ty); rotation in degrees, c the image centre."""

    tx: float = 0.0
    ty: float = 0.0
    scale: float = 1.0
    rotation: float = 0.0
    confidence: float = 1.0

    def matrix(self, centre: tuple[float, float]) -> np.ndarray:
        """2x3 forward map in absolute pixel coordinates."""
        a = math.radians(self.rotation)
        c, s = self.scale * math.cos(a), self.scale * math.sin(a)
        cx, cy = centre
        lin = np.array([[c, -s], [s, c]])
        offset = np.array([self.tx, self.ty]) + np.array([cx, cy]) - lin @ np.array([cx, cy])
        return np.c_[lin, offset]

    def backward_flow(self, height: int, width: int) -> np.ndarray:
        """(H, W, 2) backward flow this motion induces: position in t-1 minus position in t, per pixel of t."""
        m = np.vstack([self.matrix(((width - 1) / 2, (height - 1) / 2)), [0, 0, 1]])
        inv = np.linalg.inv(m)[:2].astype(np.float32)
        xs, ys = _grid(height, width)
        out = np.empty((height, width, 2), np.float32)
        # (inv - identity) applied to every pixel: the displacement field, without temporaries per axis
        out[..., 0] = (inv[0, 0] - 1.0) * xs + inv[0, 1] * ys + inv[0, 2]
        out[..., 1] = inv[1, 0] * xs + (inv[1, 1] - 1.0) * ys + inv[1, 2]
        return out

    def as_array(self) -> np.ndarray:
        return np.array([self.tx, self.ty, self.scale, self.rotation, self.confidence])


@lru_cache(maxsize=8)
def _grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    return xs, ys


def fit_similarity(src: np.ndarray, dst: np.ndarray, centre: tuple[float, float],
                   weights: np.ndarray | None = None) -> Similarity:
    """Least-squares similarity mapping src -> dst (both (N, 2) absolute pixels), about ``centre``.

    Closed form (Umeyama without reflection): the centred cross-covariance
    gives rotation and scale, the weighted means the translation.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if len(src) < 2:
        return Similarity(confidence=0.0)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / max(w.sum(), 1e-12)
    ms, md = w @ src, w @ dst
    s0, d0 = src - ms, dst - md
    # complex-number form: d0 ~ (a + ib) s0
    zs = s0[:, 0] + 1j * s0[:, 1]
    zd = d0[:, 0] + 1j * d0[:, 1]
    denom = float(np.sum(w * np.abs(zs) ** 2))
    if denom < 1e-12:
        rot = 1.0 + 0j
    else:
        rot = complex(np.sum(w * zd * np.conj(zs)) / denom)
    scale = abs(rot) if abs(rot) > 1e-9 else 1.0
    angle = math.degrees(math.atan2(rot.imag, rot.real))
    # translation about the centre: md - c = rot (ms - c) + t
    c = np.array(centre)
    rs = rot * complex(ms[0] - c[0], ms[1] - c[1])
    t = md - c - np.array([rs.real, rs.imag])
    return Similarity(tx=float(t[0]), ty=float(t[1]), scale=float(scale), rotation=angle)


def fit_similarity_ransac(src: np.ndarray, dst: np.ndarray, centre: tuple[float, float],
                          iterations: int = 64, inlier_px: float = 1.0,
                          rng: np.random.Generator | None = None) -> Similarity:
    """Robust similarity (RANSAC on point pairs, then least squares on the inliers); confidence = inlier fraction.

    Vectorised: a similarity is one complex multiplication plus a complex
    offset, so all hypotheses are scored against all points in one array op.
    """
    n = len(src)
    if n < 2:
        return Similarity(confidence=0.0)
    rng = rng or np.random.default_rng(0)
    c = complex(*centre)
    zs = np.asarray(src, dtype=np.float64) @ np.array([1.0, 1j]) - c
    zd = np.asarray(dst, dtype=np.float64) @ np.array([1.0, 1j]) - c
    i, j = rng.integers(0, n, size=(2, iterations))
    ok = zs[i] != zs[j]
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return Similarity(confidence=0.0)
    rot = (zd[j] - zd[i]) / (zs[j] - zs[i])
    off = zd[i] - rot * zs[i]
    residual = np.abs(rot[:, None] * zs[None, :] + off[:, None] - zd[None, :])
    inliers = residual < inlier_px
    best = inliers[int(np.argmax(inliers.sum(axis=1)))]
    if best.sum() < 2:
        best = np.ones(n, dtype=bool)
    src_a, dst_a = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    model = fit_similarity(src_a[best], dst_a[best], centre)
    final = np.sum((apply(model, src_a, centre) - dst_a) ** 2, axis=1) < inlier_px ** 2
    if final.sum() >= 2:
        model = fit_similarity(src_a[final], dst_a[final], centre)
    return Similarity(model.tx, model.ty, model.scale, model.rotation, confidence=float(final.mean()))


def apply(model: Similarity, points: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
    m = model.matrix(centre)
    return points @ m[:, :2].T + m[:, 2]
