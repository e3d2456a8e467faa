"""Synthetic keypoint distance fields for the vote's tests and benchmarks."""

from __future__ import annotations

import numpy as np


def exact_field(keypoints: np.ndarray, height: int, width: int) -> np.ndarray:
    """(K, H, W) float32 distances from every pixel centre (x=col, y=row) to each keypoint."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    kp = np.asarray(keypoints, dtype=np.float64)
    return np.hypot(xs[None] - kp[:, 0, None, None], ys[None] - kp[:, 1, None, None]).astype(
        np.float32
    )


def corrupt(
    kdf: np.ndarray, rng: np.random.Generator, *, sigma: float = 0.5, outliers: float = 0.2
) -> np.ndarray:
    """Gaussian noise of ``sigma`` px everywhere, and a fraction ``outliers`` of the pixels of each
    field replaced by distances uniform in [0, max of the field]."""
    out = kdf + rng.normal(0.0, sigma, kdf.shape).astype(np.float32)
    bad = rng.random(kdf.shape) < outliers
    top = kdf.reshape(kdf.shape[0], -1).max(1)[:, None, None]
    out = np.where(bad, rng.random(kdf.shape) * top, out)
    return np.abs(out).astype(np.float32)


def disc(height: int, width: int, centre, radius: float) -> np.ndarray:
    ys, xs = np.mgrid[0:height, 0:width]
    return np.hypot(xs - centre[0], ys - centre[1]) < radius


def stick(height: int, width: int, a, b, half_width: float) -> np.ndarray:
    """A thin bar from a to b (the paper's swab-stick case: long, thin, voters nearly collinear)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    s = np.clip(((xs - a[0]) * ab[0] + (ys - a[1]) * ab[1]) / (ab @ ab), 0, 1)
    return np.hypot(xs - (a[0] + s * ab[0]), ys - (a[1] + s * ab[1])) <= half_width


def blob(height: int, width: int, rng: np.random.Generator, n: int = 5) -> np.ndarray:
    """A random union of discs: an irregular object silhouette."""
    m = np.zeros((height, width), bool)
    c0 = rng.uniform([0.3 * width, 0.3 * height], [0.7 * width, 0.7 * height])
    for _ in range(n):
        c = c0 + rng.normal(0, 0.1 * min(height, width), 2)
        m |= disc(height, width, c, rng.uniform(0.05, 0.2) * min(height, width))
    return m
