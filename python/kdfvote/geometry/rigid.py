"""Rigid motions in 3D: uniform random rotations, axis-angle to matrix, and the rigid fit of one
point set onto another (Procrustes / Kabsch). Float64, NumPy only."""

from __future__ import annotations

import numpy as np

from .._checks import _points, _rank_ok

__all__ = ["procrustes", "random_rotation"]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A (3, 3) rotation uniform on SO(3), from a uniform unit quaternion drawn from ``rng``."""
    q = rng.standard_normal(4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _rodrigues(rvec: np.ndarray) -> np.ndarray:
    """(3,) axis-angle -> (3, 3) rotation (NumPy; exact for small angles)."""
    theta = float(np.linalg.norm(rvec))
    k = _skew(rvec)
    if theta < 1e-12:
        return np.eye(3) + k
    a = np.sin(theta) / theta
    b = (1.0 - np.cos(theta)) / theta**2
    return np.eye(3) + a * k + b * (k @ k)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def procrustes(src, dst) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fit ``dst ~ R @ src + t`` (Kabsch; no scale; never a reflection).

    Minimises ``sum_i |R src_i + t - dst_i|^2`` over rotations (det R = +1): when the best
    orthogonal fit is a reflection, the sign of the smallest singular direction is flipped.
    Collinear points (two keypoints on a symmetry axis) fix R only up to a rotation about the
    line; then the smallest rotation taking the source line onto the target line is returned.

    Args:
        src: (N, 3) points, N >= 2, not all coincident.
        dst: (N, 3) corresponding points.

    Returns:
        (R (3, 3), t (3,)) float64.

    Raises:
        ValueError: shape mismatch, non-finite values, fewer than 2 points, coincident points.
    """
    a = _points(src, "src", 3)
    b = _points(dst, "dst", 3)
    if a.shape != b.shape:
        raise ValueError(f"src and dst must have the same shape, got {a.shape} and {b.shape}")
    if a.shape[0] < 2:
        raise ValueError(f"src must hold at least 2 points, got {a.shape[0]}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - ca, b - cb
    if not _rank_ok(a, 1):
        raise ValueError("src points are all coincident: no rotation can be fitted")
    if not _rank_ok(a, 2):
        R = _line_rotation(a0, b0)
    else:
        H = a0.T @ b0
        U, _, Vt = np.linalg.svd(H)
        d = np.sign(np.linalg.det(Vt.T @ U.T))
        D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
        R = Vt.T @ D @ U.T
    t = cb - R @ ca
    return R, t


def _line_rotation(a0: np.ndarray, b0: np.ndarray) -> np.ndarray:
    """Smallest rotation taking the direction of centred collinear points a0 to that of b0."""
    u = np.linalg.svd(a0, full_matrices=False)[2][0]
    s = a0 @ u
    # the target direction: least squares b0 ~ s v, so v ~ b0^T s
    v = b0.T @ s
    nv = np.linalg.norm(v)
    if nv == 0:
        return np.eye(3)
    v = v / nv
    axis = np.cross(u, v)
    sin, cos = np.linalg.norm(axis), float(np.dot(u, v))
    if sin < 1e-15:
        if cos > 0:
            return np.eye(3)
        # half turn about any axis perpendicular to u
        perp = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        perp /= np.linalg.norm(perp)
        return 2.0 * np.outer(perp, perp) - np.eye(3)
    return _rodrigues(axis / sin * np.arctan2(sin, cos))
