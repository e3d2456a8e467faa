"""Pose from a rectified stereo pair (KeyPose / TOD): triangulate the keypoints, then fit the
model keypoints to them rigidly (:func:`kdfvote.geometry.rigid.procrustes`)."""

from __future__ import annotations

import numpy as np

from .._checks import _points, _positive
from .rigid import procrustes

__all__ = ["stereo_pose", "triangulate_stereo"]


def triangulate_stereo(uv_left, uv_right, fx, fy, cx, cy, baseline) -> np.ndarray:
    """3D points from a rectified stereo pair (KeyPose / TOD convention).

    With disparity ``d = u_l - u_r``: ``Z = fx * baseline / d``, ``X = (u_l - cx) Z / fx``,
    ``Y = (v_l - cy) Z / fy``, in the left camera's frame and the baseline's units. The right
    image's v is not used (rectified: it equals the left one).

    Args:
        uv_left: (N, 2) pixels (u, v) in the left image.
        uv_right: (N, 2) pixels in the right image (only u is used).
        fx, fy: focal lengths in pixels (> 0).
        cx, cy: principal point in pixels.
        baseline: distance between the camera centres (> 0), e.g. metres for TOD.

    Returns:
        (N, 3) float64 points in the left camera frame.

    Raises:
        ValueError: shape mismatch, non-finite values, non-positive focal length or baseline,
            or a non-positive disparity.
    """
    left = _points(uv_left, "uv_left", 2)
    right = _points(uv_right, "uv_right", 2)
    if left.shape != right.shape:
        raise ValueError(
            f"uv_left and uv_right must have the same shape, got {left.shape} and {right.shape}"
        )
    fx_, fy_, b = _positive(fx, "fx"), _positive(fy, "fy"), _positive(baseline, "baseline")
    try:
        cx_, cy_ = float(cx), float(cy)  # a complex cx is a TypeError here, not truncated
    except (TypeError, ValueError):
        raise ValueError(f"cx and cy must be finite real numbers, got {cx!r}, {cy!r}") from None
    if not (np.isfinite(cx_) and np.isfinite(cy_)):
        raise ValueError(f"cx and cy must be finite, got {cx!r}, {cy!r}")
    d = left[:, 0] - right[:, 0]
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0])
        raise ValueError(
            f"disparity uv_left[:, 0] - uv_right[:, 0] must be positive, got {d[i]} at point {i}"
        )
    z = fx_ * b / d
    x = (left[:, 0] - cx_) * z / fx_
    y = (left[:, 1] - cy_) * z / fy_
    return np.stack([x, y, z], axis=1)


def stereo_pose(
    uv_left, uv_right, model_keypoints, fx, fy, cx, cy, baseline
) -> tuple[np.ndarray, np.ndarray]:
    """KeyPose's pose from stereo keypoints: triangulate, then fit the model keypoints rigidly.

    Args:
        uv_left: (N, 2) keypoints in the left image.
        uv_right: (N, 2) the same keypoints in the right image.
        model_keypoints: (N, 3) the keypoints in the model frame (the baseline's units).
        fx, fy, cx, cy: left camera intrinsics in pixels.
        baseline: stereo baseline (> 0).

    Returns:
        (R (3, 3), t (3,)) float64, model to left camera: ``X_cam ~ R @ model_keypoints + t``.

    Raises:
        ValueError: as :func:`triangulate_stereo` and :func:`procrustes`, or when
            ``model_keypoints`` does not hold one point per image keypoint.
    """
    pts = triangulate_stereo(uv_left, uv_right, fx, fy, cx, cy, baseline)
    model = _points(model_keypoints, "model_keypoints", 3)
    if model.shape[0] != pts.shape[0]:
        raise ValueError(
            f"model_keypoints must hold one point per image keypoint ({pts.shape[0]}), "
            f"got {model.shape[0]}"
        )
    return procrustes(model, pts)
