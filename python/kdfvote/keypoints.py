"""Object keypoints: farthest point sampling, the bounding-box centre, keypoints on a symmetry axis.

KDFNet uses PVNet's keypoint set: 8 farthest-point-sampled model points plus the centre of the 3D
bounding box (K = 9, centre last). Objects with a continuous rotational symmetry get keypoints on
their rotation axis instead (KDFNet, Sec. 3.3): two or more are enough to fix the pose up to the
rotation about that axis.

All functions take model points (N, 3) in the model's units (BOP models: millimetres) and return
float64 arrays.
"""

from __future__ import annotations

import numpy as np

from ._checks import is_int

__all__ = ["axis_keypoints", "bbox_center", "farthest_point_sampling", "pvnet_keypoints"]


def _as_points(points, name: str = "points") -> np.ndarray:
    """(N, 3) finite float64, N >= 1, else ValueError naming ``name``."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one point, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def bbox_center(points) -> np.ndarray:
    """Centre of the axis-aligned 3D bounding box of the points.

    Args:
        points: (N, 3) model points.

    Returns:
        (3,) float64, ``(points.min(0) + points.max(0)) / 2``.

    Raises:
        ValueError: ``points`` is not (N, 3) with N >= 1, or holds NaN or inf.
    """
    pts = _as_points(points)
    return 0.5 * (pts.min(axis=0) + pts.max(axis=0))


def farthest_point_sampling(points, k: int, init: str | int = "center") -> np.ndarray:
    """Pick ``k`` model points, each the farthest from those picked before it.

    Deterministic: ties go to the lowest point index. With ``init="center"`` (PVNet's choice)
    the sampling is seeded by the bounding-box centre: the first pick is the point farthest from
    the centre, and the centre itself is not returned. With ``init="first"`` or an integer index,
    that point is the first pick.

    Args:
        points: (N, 3) model points.
        k: number of points to pick, 1 <= k <= N (duplicates in ``points`` may be picked only
            after every distinct point has been).
        init: ``"center"``, ``"first"`` or the index of the first point.

    Returns:
        (k, 3) float64, the picked points in the order they were picked (rows of ``points``).

    Raises:
        ValueError: bad ``points``, ``k`` outside [1, N], or unknown ``init``.
    """
    pts = _as_points(points)
    n = pts.shape[0]
    if not is_int(k) or not 1 <= k <= n:
        raise ValueError(f"k must be an integer in [1, {n}] (the number of points), got {k!r}")
    return pts[_fps_indices(pts, int(k), init)]


def _fps_indices(pts: np.ndarray, k: int, init: str | int) -> np.ndarray:
    n = pts.shape[0]
    idx = np.empty(k, dtype=np.int64)
    if isinstance(init, str) and init == "center":
        centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        dist = np.sum((pts - centre) ** 2, axis=1)
        first = int(np.argmax(dist))
    elif isinstance(init, str) and init == "first":
        first = 0
    elif is_int(init) and 0 <= init < n:
        first = int(init)
    else:
        raise ValueError(f"init must be 'center', 'first' or an index in [0, {n}), got {init!r}")
    idx[0] = first
    dist = np.sum((pts - pts[first]) ** 2, axis=1)
    for i in range(1, k):
        nxt = int(np.argmax(dist))
        idx[i] = nxt
        np.minimum(dist, np.sum((pts - pts[nxt]) ** 2, axis=1), out=dist)
    return idx


def pvnet_keypoints(points, n_fps: int = 8) -> np.ndarray:
    """PVNet's and KDFNet's keypoint set: ``n_fps`` FPS points, then the bounding-box centre.

    Args:
        points: (N, 3) model points.
        n_fps: number of farthest-point-sampled keypoints (8 gives the usual K = 9).

    Returns:
        (n_fps + 1, 3) float64; row ``n_fps`` (the last) is ``bbox_center(points)``.

    Raises:
        ValueError: bad ``points`` or ``n_fps`` outside [1, N].
    """
    fps = farthest_point_sampling(points, n_fps, init="center")
    return np.vstack([fps, bbox_center(points)[None]])


def axis_keypoints(points, axis, n: int = 2, *, offset=None) -> np.ndarray:
    """Keypoints on the rotation axis of an object with a continuous symmetry.

    The axis is the line ``offset + s * axis``; the keypoints are spaced evenly along the part
    of it that the model spans: from the smallest to the largest projection
    ``(p - offset) . axis / |axis|`` of the model points (both ends included).

    Args:
        points: (N, 3) model points.
        axis: (3,) direction of the axis (any non-zero length; BOP's
            ``symmetries_continuous[i]["axis"]``).
        n: number of keypoints, at least 2 (two fix the pose up to the symmetry).
        offset: (3,) a point on the axis (BOP's ``"offset"``); default: the bounding-box centre.

    Returns:
        (n, 3) float64, ordered along ``axis``.

    Raises:
        ValueError: bad ``points``, a zero or non-finite ``axis`` or ``offset``, ``n < 2``.
    """
    pts = _as_points(points)
    a = np.asarray(axis, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 0:
        raise ValueError(f"axis must be a finite non-zero (3,) vector, got {np.asarray(axis)!r}")
    a = a / np.linalg.norm(a)
    if offset is None:
        o = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    else:
        o = np.asarray(offset, dtype=np.float64)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValueError(f"offset must be a finite (3,) point, got {np.asarray(offset)!r}")
    if not is_int(n) or n < 2:
        raise ValueError(f"n must be an integer >= 2, got {n!r}")
    s = (pts - o) @ a
    steps = np.linspace(s.min(), s.max(), int(n))
    return o[None, :] + steps[:, None] * a[None, :]
