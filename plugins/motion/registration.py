"""Registration of consecutive frames: what the camera's motion looked like in the image.

Two estimators of the similarity (tx, ty, scale, rotation) mapping frame t-1
onto frame t, both ignoring the robot's own body (masked out first):

- :func:`fourier_mellin` (thesis): the magnitude spectrum is invariant to
  translation and turns rotation and scale into shifts of its log-polar
  image, found by phase correlation; translation then comes from a second
  phase correlation after undoing rotation and scale. Pitfalls handled: the
  spectrum is zero-padded to a square for non-square frames (otherwise its
  log-polar image mixes axes), the sign of the log-scale shift (checked
  against known transforms in the tests), and the 180-degree ambiguity of
  the magnitude spectrum (both candidates are tried, the stronger
  translation peak wins). Confidence: the phase-correlation peak response.
- :func:`from_flow` (fast): a RANSAC similarity fit to the dense backward
  flow on a sparse grid of non-body pixels; confidence: inlier fraction.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np
from taskmon_plugins.motion.similarity import Similarity, fit_similarity_ransac


@lru_cache(maxsize=16)
def _low_pass(h: int, w: int, sigma: float) -> tuple[np.ndarray, float]:
    """Gaussian gain on the rfft2 grid, and its mean over the full spectrum (the peak of a perfect match)."""
    fy = np.fft.fftfreq(h)[:, None]
    gain = np.exp(-(np.fft.rfftfreq(w)[None, :] ** 2 + fy ** 2) / (2 * sigma ** 2))
    full = float(np.exp(-(np.fft.fftfreq(w)[None, :] ** 2 + fy ** 2) / (2 * sigma ** 2)).mean())
    return gain, full


def phase_correlate(a: np.ndarray, b: np.ndarray, sigma: float = 0.15) -> tuple[tuple[float, float], float]:
    """Shift s with b(x) ~ a(x - s), sub-pixel, and the match strength (1 for identical content).

    Our own rather than ``cv2.phaseCorrelate``, whose estimate carries a
    half-pixel bias on some frame sizes in the OpenCV build we use. The
    whitened cross-power spectrum is low-passed with a Gaussian (``sigma``
    in cycles per pixel): interpolation and noise corrupt the phase of the
    highest frequencies, and the filter makes the peak a Gaussian whose
    centre a parabola through the log of three samples finds without the
    bias of fitting a sinc (about 0.01 px instead of 0.1 px).
    """
    h, w = a.shape
    spectrum = np.fft.rfft2(b) * np.conj(np.fft.rfft2(a))
    spectrum /= np.abs(spectrum) + 1e-9
    gain, full_gain = _low_pass(h, w, sigma)
    r = np.fft.irfft2(spectrum * gain, s=a.shape)
    iy, ix = np.unravel_index(int(np.argmax(r)), r.shape)
    r0 = float(r[iy, ix])

    def offset(minus: float, plus: float) -> float:
        lm, l0, lp = (np.log(max(v, 1e-12)) for v in (minus, r0, plus))
        denom = lm - 2 * l0 + lp
        return float(np.clip(0.5 * (lm - lp) / denom, -0.5, 0.5)) if denom < 0 else 0.0

    sx = ix + offset(float(r[iy, (ix - 1) % w]), float(r[iy, (ix + 1) % w]))
    sy = iy + offset(float(r[(iy - 1) % h, ix]), float(r[(iy + 1) % h, ix]))
    if sx > w / 2:
        sx -= w
    if sy > h / 2:
        sy -= h
    return (float(sx), float(sy)), float(r0 / full_gain)


def _fill_masked(image: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    image = image.astype(np.float32)
    if mask is None or not mask.any():
        return image
    out = image.copy()
    keep = ~mask
    out[mask] = float(image[keep].mean()) if keep.any() else 0.0
    return out


def _pad_square(image: np.ndarray, window: np.ndarray) -> np.ndarray:
    h, w = image.shape
    side = max(h, w)
    out = np.zeros((side, side), dtype=np.float32)
    y0, x0 = (side - h) // 2, (side - w) // 2
    centred = (image - image.mean()) * window
    out[y0:y0 + h, x0:x0 + w] = centred
    return out


def _log_polar_spectrum(padded: np.ndarray, angles: int, radii: int) -> np.ndarray:
    spectrum = np.abs(np.fft.fftshift(np.fft.fft2(padded))).astype(np.float32)
    side = padded.shape[0]
    # high-pass emphasis (suppress the dominant low frequencies, as in Reddy & Chatterji)
    f = np.fft.fftshift(np.fft.fftfreq(side)).astype(np.float32)
    cos = np.cos(np.pi * f[:, None]) * np.cos(np.pi * f[None, :])
    spectrum = spectrum * (1.0 - cos) * (2.0 - cos)
    spectrum = np.log1p(spectrum)
    centre = (side / 2.0, side / 2.0)
    return cv2.warpPolar(spectrum, (radii, angles), centre, side / 2.0,
                         cv2.WARP_POLAR_LOG | cv2.INTER_LINEAR)


class FourierMellin:
    """Fourier-Mellin registration with cached windows (one instance per frame size)."""

    def __init__(self, angles: int = 360, radii: int = 0) -> None:
        self.angles = angles
        self.radii = radii
        self._window: np.ndarray | None = None
        self._shape: tuple[int, int] | None = None

    def _window_for(self, shape: tuple[int, int]) -> np.ndarray:
        if self._shape != shape:
            self._window = cv2.createHanningWindow((shape[1], shape[0]), cv2.CV_32F)
            self._shape = shape
        assert self._window is not None
        return self._window

    def __call__(self, previous: np.ndarray, current: np.ndarray,
                 previous_mask: np.ndarray | None = None, current_mask: np.ndarray | None = None) -> Similarity:
        prev = _fill_masked(previous, previous_mask)
        cur = _fill_masked(current, current_mask)
        h, w = prev.shape
        window = self._window_for((h, w))
        pp, pc = _pad_square(prev, window), _pad_square(cur, window)
        side = pp.shape[0]
        radii = self.radii or side
        lp_prev = _log_polar_spectrum(pp, self.angles, radii)
        lp_cur = _log_polar_spectrum(pc, self.angles, radii)
        (d_rho, d_theta), _ = phase_correlate(lp_prev, lp_cur)
        rotation = d_theta * 360.0 / self.angles
        # warpPolar log: rho = radii * ln(r) / ln(maxR); a spectrum shrinks when the image grows
        scale = math.exp(-d_rho * math.log(side / 2.0) / radii)
        best: Similarity | None = None
        centre = ((w - 1) / 2.0, (h - 1) / 2.0)
        mean = float(cur.mean())
        for candidate in (rotation, rotation + 180.0):
            candidate = (candidate + 180.0) % 360.0 - 180.0
            m = cv2.getRotationMatrix2D(centre, -candidate, scale)
            warped = cv2.warpAffine(prev, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            (tx, ty), response = phase_correlate((warped - mean) * window, (cur - mean) * window)
            if best is None or response > best.confidence:
                best = Similarity(tx=float(tx), ty=float(ty), scale=float(scale), rotation=float(candidate),
                                  confidence=float(response))
        assert best is not None
        return best


def from_flow(flow: np.ndarray, body_mask: np.ndarray | None = None, step: int = 8,
              rng: np.random.Generator | None = None, inlier_px: float = 0.5) -> Similarity:
    """Similarity t-1 -> t fitted (RANSAC) to the backward flow on a grid, body pixels excluded."""
    h, w = flow.shape[:2]
    ys, xs = np.mgrid[step // 2:h:step, step // 2:w:step]
    ys, xs = ys.ravel(), xs.ravel()
    if body_mask is not None:
        keep = ~body_mask[ys, xs]
        ys, xs = ys[keep], xs[keep]
    if len(xs) < 8:
        return Similarity(confidence=0.0)
    d = flow[ys, xs].astype(np.float64)
    current = np.c_[xs, ys].astype(np.float64)
    previous = current + d
    return fit_similarity_ransac(previous, current, ((w - 1) / 2.0, (h - 1) / 2.0), iterations=48,
                                 inlier_px=inlier_px, rng=rng or np.random.default_rng(0))
