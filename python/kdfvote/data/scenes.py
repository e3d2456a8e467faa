"""Synthetic keypoint distance fields and object masks, with no renderer and no network.

The one home of the scenes that ``kdfvote demo --fields-only``, ``kdfvote bench``, the benchmarks
in ``bench/`` and the tests vote on. Everything here needs only NumPy.

- :func:`exact_field`: the exact (K, H, W) field of given keypoints.
- :func:`corrupt`: a network-like corruption of a field (Gaussian noise and wild outliers).
- :func:`disc`, :func:`stick`, :func:`blob`: object masks (a disc; the paper's swab-stick case, a
  long thin bar; an irregular union of discs).
- :func:`synthetic_scene`: a random mask, keypoints inside and outside the image, and a corrupted
  field, in one call (the CLI's demo and quick benchmark).

Example::

    import numpy as np
    from kdfvote.data.scenes import blob, corrupt, exact_field

    rng = np.random.default_rng(0)
    kps = np.array([[20.0, 30.0], [40.0, 12.0], [70.0, 50.0]])
    kdf = corrupt(exact_field(kps, 64, 64), rng, sigma=0.5, outliers=0.2)
    mask = blob(64, 64, rng)
"""

from __future__ import annotations

import numpy as np

__all__ = ["blob", "corrupt", "disc", "exact_field", "stick", "synthetic_scene"]


def exact_field(keypoints: np.ndarray, height: int, width: int) -> np.ndarray:
    """(K, H, W) float32 distances from every pixel centre (x=col, y=row) to each keypoint.

    Args:
        keypoints: (K, 2) (x, y) pixels; they may lie outside the image.
        height, width: the field's size.
    """
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    kp = np.asarray(keypoints, dtype=np.float64)
    return np.hypot(xs[None] - kp[:, 0, None, None], ys[None] - kp[:, 1, None, None]).astype(
        np.float32
    )


def corrupt(
    kdf: np.ndarray, rng: np.random.Generator, *, sigma: float = 0.5, outliers: float = 0.2
) -> np.ndarray:
    """Gaussian noise of ``sigma`` px everywhere, and a fraction ``outliers`` of the pixels of each
    field replaced by distances uniform in [0, max of the field]; (K, H, W) float32, >= 0."""
    out = kdf + rng.normal(0.0, sigma, kdf.shape).astype(np.float32)
    bad = rng.random(kdf.shape) < outliers
    top = kdf.reshape(kdf.shape[0], -1).max(1)[:, None, None]
    out = np.where(bad, rng.random(kdf.shape) * top, out)
    return np.abs(out).astype(np.float32)


def disc(height: int, width: int, centre, radius: float) -> np.ndarray:
    """(H, W) bool: the pixels whose centre lies within ``radius`` of ``centre`` (x, y)."""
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
    """A random union of ``n`` discs: an irregular object silhouette, (H, W) bool."""
    m = np.zeros((height, width), bool)
    c0 = rng.uniform([0.3 * width, 0.3 * height], [0.7 * width, 0.7 * height])
    for _ in range(n):
        c = c0 + rng.normal(0, 0.1 * min(height, width), 2)
        m |= disc(height, width, c, rng.uniform(0.05, 0.2) * min(height, width))
    return m


def synthetic_scene(
    size: int, n_keypoints: int, sigma: float, outliers: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random object mask, keypoints inside and outside the image, and a corrupted field.

    The mask is a union of six discs near the image centre; the keypoints are uniform in
    [-0.25, 1.25] x size on both axes; every distance gets N(0, sigma) noise, and a fraction
    ``outliers`` of them is replaced by a uniform value in [0, the largest distance].

    Returns:
        ``(kdf, mask, keypoints)``: (K, size, size) float32, (size, size) bool, (K, 2) float64.
    """
    # The draws' order is fixed: ``kdfvote demo --fields-only`` prints the same numbers for a seed.
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float64)
    mask = np.zeros((size, size), bool)
    c0 = rng.uniform(0.35 * size, 0.65 * size, 2)
    for _ in range(6):
        c = c0 + rng.normal(0, 0.08 * size, 2)
        mask |= np.hypot(xs - c[0], ys - c[1]) < rng.uniform(0.06, 0.18) * size
    kps = rng.uniform(-0.25 * size, 1.25 * size, (n_keypoints, 2))
    kdf = np.hypot(xs[None] - kps[:, 0, None, None], ys[None] - kps[:, 1, None, None])
    kdf = kdf + rng.normal(0, sigma, kdf.shape)
    bad = rng.random(kdf.shape) < outliers
    kdf[bad] = rng.uniform(0, kdf.max(), bad.sum())
    return np.abs(kdf).astype(np.float32), mask, kps
