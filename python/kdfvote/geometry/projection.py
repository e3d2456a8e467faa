"""Projection of model points into the image: the one projection function, in bop_toolkit's
argument order ``project(points, K, R, t)``, and the reprojection error.

A pose is R (3, 3) and t (3,), model-to-camera (``x_cam = R @ x_model + t``); a point projects to
``pi(K (R x + t))``, with pixels (x, y) = (column, row) as in OpenCV and BOP. Float64.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from .._checks import _intrinsics, _points, _pose_stack

__all__ = ["project", "reprojection_errors"]


def _shape(x: Any) -> tuple[int, ...]:
    try:
        return tuple(np.shape(x))
    except (TypeError, ValueError):  # ragged nested lists: not an array of either order
        return ()


def _is_old_order(first: Any, second: Any, third: Any, fourth: Any) -> bool:
    """True for a call in the old argument order, ``project(K, R, t, points)``.

    Unambiguous: in today's order the third argument is R, (3, 3) or (B, 3, 3), never three
    numbers; in the old one it was t, (3,) or (3, 1), and the fourth was the (N, 3) points. A stack
    of old-order poses (R (B, 3, 3), t (B, 3)) puts a 3-D array second, where K (3, 3) stands now.
    """
    s3, s4 = _shape(third), _shape(fourth)
    if len(s4) != 2 or s4[1] != 3:
        return False
    if s3 in ((3,), (3, 1)):
        return True
    s2 = _shape(second)
    stacked_t = (len(s3) == 2 and s3[1] == 3) or (len(s3) == 3 and s3[1:] == (3, 1))
    return _shape(first) == (3, 3) and len(s2) == 3 and s2[1:] == (3, 3) and stacked_t


def _project_poses(pts: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N, 3) points by validated (B, 3, 3), (B, 3) poses -> (B, N, 2): bop_toolkit's
    ``project_pts`` for each pose (divides by the third homogeneous coordinate, no clipping)."""
    cam = np.einsum("bij,nj->bni", R, pts) + t[:, None, :]
    h = cam @ K.T
    return h[..., :2] / h[..., 2:3]


def project(points, K, R, t) -> np.ndarray:
    """Project model points into the image: ``pi(K (R x + t))`` (bop_toolkit's ``project_pts``).

    Args:
        points: (N, 3) model points.
        K: (3, 3) intrinsic matrix.
        R: (3, 3) rotation, or a stack (B, 3, 3).
        t: (3,) or (3, 1) translation, or a stack (B, 3).

    Returns:
        (N, 2) float64 pixel coordinates (x, y), or (B, N, 2) for stacked poses. Points with zero
        depth give inf/NaN (as in bop_toolkit's ``project_pts``, no clipping).

    Raises:
        ValueError: a shape is wrong or ``K`` is not a finite intrinsic matrix.

    A call in the old order ``project(K, R, t, points)`` is recognised (the third argument then
    holds 3 numbers, never a rotation), warned about with a ``DeprecationWarning`` and answered.
    """
    if _is_old_order(points, K, R, t):
        warnings.warn(
            "project(K, R, t, points) is deprecated: kdfvote.geometry.project now takes "
            "bop_toolkit's argument order, project(points, K, R, t)",
            DeprecationWarning,
            stacklevel=2,
        )
        points, K, R, t = t, points, K, R
    # Checked in this order (K, the pose, the points): the first bad argument is the one named.
    Kf = _intrinsics(K)
    Rs, ts, single = _pose_stack(R, t)
    pts = _points(points, "points", 3, finite=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = _project_poses(pts, Kf, Rs, ts)
    return uv[0] if single else uv


def reprojection_errors(K, R, t, object_points, image_points) -> np.ndarray:
    """Per-point reprojection error ``|project(X_i, K, R, t) - x_i|`` in pixels.

    Args:
        K: (3, 3) intrinsic matrix.
        R: (3, 3) rotation.
        t: (3,) translation.
        object_points: (N, 3) model points.
        image_points: (N, 2) observed pixels.

    Returns:
        (N,) float64.
    """
    obj = _points(object_points, "object_points", 3, finite=False)
    img = _points(image_points, "image_points", 2, finite=False)
    if obj.shape[0] != img.shape[0]:
        raise ValueError(
            f"object_points and image_points must hold the same number of points, "
            f"got {obj.shape[0]} and {img.shape[0]}"
        )
    return np.linalg.norm(project(obj, K, R, t) - img, axis=1)
