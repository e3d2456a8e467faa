"""Keypoint distance fields: ground truth, the log parameterisation and its inverse.

A KDF for keypoint k stores, at the centre of every pixel, the Euclidean distance in pixels to the
projected keypoint (paper Sec. III-A). The centre of pixel [row i, col j] is (x=j, y=i). The
network regresses ``t = log(D / r)`` rather than D; :func:`encode` and :func:`decode` convert.

Every function takes NumPy arrays or torch tensors and returns the same type (torch results stay
on the input's device).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._checks import _is_torch

__all__ = ["DEFAULT_R", "MIN_DISTANCE", "decode", "encode", "field", "radius_for_size"]

#: r for 256x256 inputs, as in the paper.
DEFAULT_R: float = 16.0

#: Distances are clamped to at least this many pixels before the log (see :func:`encode`).
MIN_DISTANCE: float = 1e-3


def _check_r(r: float) -> float:
    r = float(r)
    if not (r > 0 and math.isfinite(r)):
        raise ValueError(f"r: expected a finite positive number, got {r}")
    return r


def field(keypoints: Any, height: int, width: int) -> Any:
    """Ground-truth keypoint distance fields.

    Args:
        keypoints: (K, 2) or (B, K, 2) keypoints (x, y) in pixels, NumPy or torch. Keypoints may lie
            outside the image (the field is still defined); a NaN keypoint gives a NaN field.
        height: H, image height in pixels.
        width: W, image width in pixels.

    Returns:
        (K, H, W) or (B, K, H, W) float32 distances in pixels from each pixel centre (x=j, y=i) to
        each keypoint; a NumPy array for NumPy input, a tensor on the keypoints' device for torch.

    Raises:
        ValueError: keypoints not (K, 2) / (B, K, 2), or H, W not positive.
    """
    height, width = int(height), int(width)
    if height <= 0 or width <= 0:
        raise ValueError(f"height, width: expected positive sizes, got {height}x{width}")
    shape = tuple(keypoints.shape) if hasattr(keypoints, "shape") else np.shape(keypoints)
    if len(shape) not in (2, 3) or shape[-1] != 2:
        raise ValueError(f"keypoints: expected shape (K, 2) or (B, K, 2), got {shape}")
    if _is_torch(keypoints):
        import torch

        kp = keypoints.detach().to(torch.float32)
        ys = torch.arange(height, dtype=torch.float32, device=kp.device)
        xs = torch.arange(width, dtype=torch.float32, device=kp.device)
        dx = xs.view(1, width) - kp[..., 0, None, None]  # (..., K, 1, W)
        dy = ys.view(height, 1) - kp[..., 1, None, None]  # (..., K, H, 1)
        return torch.sqrt(dx * dx + dy * dy)
    pts = np.asarray(keypoints, dtype=np.float64)
    rows = np.arange(height, dtype=np.float64).reshape(height, 1)
    cols = np.arange(width, dtype=np.float64).reshape(1, width)
    return np.hypot(cols - pts[..., 0, None, None], rows - pts[..., 1, None, None]).astype(
        np.float32
    )


def encode(distance: Any, r: float = DEFAULT_R, *, min_distance: float = MIN_DISTANCE) -> Any:
    """The paper's parameterisation ``t = log(max(D, min_distance) / r)``.

    The clamp keeps t finite where a keypoint falls exactly on a pixel centre (D = 0). We clamp at
    1e-3 px: the round trip ``decode(encode(D))`` then changes D by less than 1e-3 px, 400 times
    below the vote's default inlier threshold (0.4 px), so a ground-truth field voted after the
    round trip finds the same keypoint; and the clamped target, log(1e-3 / 16) = -9.7 at r = 16,
    is met by a soft-L1 loss in its linear part, so the few pixels within a hair of a keypoint give
    bounded gradients and cannot dominate training.

    Args:
        distance: distances in pixels (any shape), NumPy or torch; must not be negative.
        r: the scale r > 0 (16 at 256x256; see :func:`radius_for_size`).
        min_distance: the clamp in pixels (> 0).

    Returns:
        t, same shape; float32 NumPy for NumPy input, a tensor of the input's float dtype for torch.
    """
    r = _check_r(r)
    if not min_distance > 0:
        raise ValueError(f"min_distance: expected > 0, got {min_distance}")
    if _is_torch(distance):
        import torch

        d = distance if distance.is_floating_point() else distance.to(torch.float32)
        return torch.log(d.clamp_min(min_distance) / r)
    d = np.asarray(distance, dtype=np.float32)
    return np.log(np.maximum(d, np.float32(min_distance)) / np.float32(r)).astype(np.float32)


def decode(t: Any, r: float = DEFAULT_R) -> Any:
    """Inverse of :func:`encode`: ``D = r * exp(t)`` in pixels.

    Args:
        t: parameterised distances (any shape), NumPy or torch.
        r: the r that was used to encode (the one the network was trained with).

    Returns:
        Distances in pixels, same shape and type as t (float32 for NumPy).
    """
    r = _check_r(r)
    if _is_torch(t):
        return r * t.exp()
    d = np.exp(np.asarray(t, dtype=np.float32))
    d *= np.float32(r)  # in place: a frame's four fields are 1 MB
    return d


def radius_for_size(height: int, width: int) -> float:
    """The r for a ``height x width`` input: ``sqrt(max(H, W) * 1 px)``; exactly 16 at 256x256.

    The paper picks r near the geometric mean of the smallest and largest distances, so that the
    parameterised range [log(d_min / r), log(d_max / r)] is symmetric about zero, and uses r = 16 at
    256x256. That is sqrt(d_min * d_max) with d_min = 1 px (a neighbouring pixel) and d_max = the
    long side of the image (the largest distance between a keypoint on an image edge and a pixel
    along it; the diagonal would give 19 at 256x256, not the paper's 16). So r = 8 at 64x64,
    11.3 at 128x128, 22.6 at 512x512.

    Args:
        height: H in pixels (> 0).
        width: W in pixels (> 0).

    Returns:
        r as a float.
    """
    height, width = int(height), int(width)
    if height <= 0 or width <= 0:
        raise ValueError(f"height, width: expected positive sizes, got {height}x{width}")
    return math.sqrt(max(height, width))
