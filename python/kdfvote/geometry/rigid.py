"""Rigid motions in 3D: uniform random rotations, axis-angle to matrix, and the rigid fit of one
point set onto another (Procrustes / Kabsch). Float64, NumPy only."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import _array, _points, _rank_ok

__all__ = ["ROTATION_ATOL", "check_rotations", "procrustes", "random_rotation"]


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


#: How far from orthonormal a matrix checked as a rotation may be: ``max |R^T R - I|``. Rounded
#: annotations are that far off: LM-O's ``cam_R_m2c`` up to 2e-3; a scaled matrix or a
#: reflection is far beyond it.
ROTATION_ATOL = 1e-2


def check_rotations(R: Any, name: str = "R") -> np.ndarray:
    """``R`` as (3, 3) or (B, 3, 3) float64 rotation matrices, or a ValueError naming ``name``.

    Finite, orthonormal to :data:`ROTATION_ATOL` (``max |R^T R - I|``) and proper (det > 0): a
    scaled matrix, a reflection or a NaN matrix is not a rotation, and every formula that reads
    ``R`` as one (``re``'s trace, ``exp([w]) R``) would answer with a plausible number.
    """
    arr = _array(R, name)
    if arr.shape[-2:] != (3, 3) or arr.ndim not in (2, 3):
        raise ValueError(f"{name} must have shape (3, 3) or (B, 3, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    stack = arr.reshape(-1, 3, 3)
    off = np.abs(np.einsum("bji,bjk->bik", stack, stack) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(stack)
    bad = ~(off <= ROTATION_ATOL) | ~(det > 0)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        where = name if arr.ndim == 2 else f"{name}[{i}]"
        raise ValueError(
            f"{where} must be a rotation matrix (orthonormal to {ROTATION_ATOL:g}, det +1), got "
            f"max |R^T R - I| = {off[i]:.3g}, det = {det[i]:.3g}"
        )
    return arr


def procrustes(src, dst) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fit ``dst ~ R @ src + t`` (Kabsch; no scale; never a reflection).

    Minimises ``sum_i |R src_i + t - dst_i|^2`` over rotations (det R = +1): when the best
    orthogonal fit is a reflection, the sign of the smallest singular direction is flipped.
    Collinear points (two keypoints on a symmetry axis) fix R only up to a rotation about the
    line; then the smallest rotation taking the source line onto the target line is returned.
    Both sets are centred and divided by one common scale first, so coordinates of any
    magnitude (1e-200 or 1e200) give the same rotation.

    Args:
        src: (N, 3) points, N >= 2, not all coincident.
        dst: (N, 3) corresponding points, spanning as many dimensions as ``src`` (a line for a
            line, a plane or more for a plane).

    Returns:
        (R (3, 3), t (3,)) float64.

    Raises:
        ValueError: shape mismatch, non-finite values, fewer than 2 points; coincident points in
            ``src`` or ``dst``; ``dst`` collinear where ``src`` spans a plane (the rotation about
            the line would be a guess).
    """
    a = _points(src, "src", 3)
    b = _points(dst, "dst", 3)
    if a.shape != b.shape:
        raise ValueError(f"src and dst must have the same shape, got {a.shape} and {b.shape}")
    if a.shape[0] < 2:
        raise ValueError(f"src must hold at least 2 points, got {a.shape[0]}")
    n = a.shape[0]
    ca, cb = (a / n).sum(axis=0), (b / n).sum(axis=0)  # a mean that cannot overflow
    with np.errstate(over="ignore", invalid="ignore"):
        a0, b0 = a - ca, b - cb
    if not (np.all(np.isfinite(a0)) and np.all(np.isfinite(b0))):
        raise ValueError("src, dst: the points' spread overflows float64 (coordinates too large)")
    scale = max(float(np.abs(a0).max()), float(np.abs(b0).max()))
    if scale > 0:
        a0, b0 = a0 / scale, b0 / scale  # one common factor: the same rotation, no overflow
    for name, pts in (("src", a0), ("dst", b0)):
        if not _rank_ok(pts, 1):
            raise ValueError(f"{name} points are all coincident: no rotation can be fitted")
    planar = _rank_ok(a0, 2)
    if planar and not _rank_ok(b0, 2):
        raise ValueError(
            "dst points are collinear while src spans a plane: not a rigid motion of src, and "
            "the rotation about the line is undetermined"
        )
    if not planar:
        R = _line_rotation(a0, b0)
    else:
        H = a0.T @ b0
        U, _, Vt = np.linalg.svd(H)
        d = np.sign(np.linalg.det(Vt.T @ U.T))
        D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
        R = Vt.T @ D @ U.T
    with np.errstate(over="ignore", invalid="ignore"):
        t = cb - R @ ca
    if not np.all(np.isfinite(t)):
        raise ValueError("src, dst: the translation overflows float64 (coordinates too large)")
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
