"""The PVNet-style direction vote: the baseline KDFNet compares against (Sec. IV, Table I).

Every object pixel predicts the unit vector towards the keypoint; pairs of voters give
hypotheses where their lines cross; a voter supports h when its vector points at h within
``acos(cos_threshold)``. Same voters as :func:`kdfvote.vote` for the same seed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _core
from .._checks import _as_numpy, _check_int, _check_numeric, _mask_u8
from . import defaults
from ._inputs import VoteResult

__all__ = ["direction_field", "direction_vote"]


def direction_field(keypoints: np.ndarray, height: int, width: int) -> np.ndarray:
    """(K, 2, H, W) float32 unit vectors from every pixel centre towards each keypoint (K, 2);
    (0, 0) at a pixel exactly on its keypoint."""
    height = _check_int("height", height, 1)  # a float would silently add a row
    width = _check_int("width", width, 1)
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    dx = kp[:, 0, None, None] - xs[None]
    dy = kp[:, 1, None, None] - ys[None]
    n = np.hypot(dx, dy)
    n = np.where(n > 0, n, 1.0)
    return np.stack([dx / n, dy / n], axis=1).astype(np.float32)


def direction_vote(
    directions: Any,
    mask: Any,
    *,
    n_voters: int = defaults.N_VOTERS,
    n_hypotheses: int = defaults.N_HYPOTHESES,
    cos_threshold: float = defaults.COS_THRESHOLD,
    seed: int = defaults.SEED,
    num_threads: int | None = None,
    refine: bool = False,
) -> VoteResult:
    """Find keypoints from direction fields by RANSAC over line intersections.

    Args:
        directions: (K, 2, H, W) or (B, K, 2, H, W) vectors (x, y), need not be normalised.
        mask: (H, W) or (B, H, W), nonzero = object pixel.
        n_voters: voters per keypoint (>= 2). n_hypotheses: voter pairs (>= 1).
        cos_threshold: inlier cosine, in (-1, 1) (PVNet: 0.99).
        refine: move the winner to the least-squares point of its inlier lines (two rounds) and
            report its covariance ``s2 * inv(sum n n^T)`` (n the lines' normals, s2 the residual
            variance). Where the inlier lines are nearly parallel (a thin object seen along its
            length) the point is unconstrained: the winner is kept and its covariance is NaN.

    The winner follows the distance vote's rule: the most inliers, then the least sum of squared
    residuals (each inlier's distance from the hypothesis to its line), then the lowest index.

    Returns:
        :class:`kdfvote.VoteResult` (``covariance`` (K, 2, 2) with ``refine``, else None).
    """
    n_voters = _check_int("n_voters", n_voters, 2)
    n_hypotheses = _check_int("n_hypotheses", n_hypotheses, 1)
    seed = _check_int("seed", seed, 0)
    if isinstance(cos_threshold, (bool, np.bool_)) or not isinstance(
        cos_threshold, (int, float, np.integer, np.floating)
    ):
        raise TypeError(f"cos_threshold: expected a number in (-1, 1), got {cos_threshold!r}")
    if not -1.0 < float(cos_threshold) < 1.0:
        raise ValueError(f"cos_threshold: expected a number in (-1, 1), got {cos_threshold}")
    d, m = _as_numpy(directions, "directions"), _as_numpy(mask, "mask")
    _check_numeric("directions", d.dtype)
    _check_numeric("mask", m.dtype)
    batched = d.ndim == 5
    if d.ndim not in (4, 5) or d.shape[-3] != 2:
        raise ValueError(
            f"directions: expected shape (K, 2, H, W) or (B, K, 2, H, W), got {d.shape}"
        )
    if m.ndim != d.ndim - 2:
        want = "(B, H, W)" if batched else "(H, W)"
        raise ValueError(
            f"mask: expected shape {want} for directions of shape {d.shape}, got {m.shape}"
        )
    if num_threads is not None:
        num_threads = _check_int("num_threads", num_threads, 1)
    if not isinstance(refine, (bool, np.bool_)):  # one refinement here ("log" is the distances')
        raise TypeError(f"refine: expected a bool, got {refine!r}")
    if not batched:
        d, m = d[None], np.asarray(m)[None]
    d = np.ascontiguousarray(d, dtype=np.float32)
    m = _mask_u8(m)
    kps, scores, counts, cov = _core.direction_vote(
        d,
        m,
        n_voters=n_voters,
        n_hypotheses=n_hypotheses,
        cos_threshold=float(cos_threshold),
        seed=seed,
        num_threads=num_threads,
        refine=bool(refine),
    )
    ratio = np.where(counts > 0, scores / np.maximum(counts, 1), 0.0)
    parts = (kps, scores, counts, ratio)
    if not batched:
        parts = tuple(p[0] for p in parts)
        cov = None if cov is None else cov[0]
    return VoteResult(*parts, covariance=cov)
