"""The depth of a pose, or the whole pose, from the object's silhouette: the mesh rendered at the
pose, moved, against the network's own segmentation.

A single camera fixes the depth of a keypoint pose least well: PnP reads it from the size of the
voted constellation, and on the real LM-O crops a few pixels of error in that size are several
per cent of depth, where ADD(-S) allows about one (docs/evaluation.md). The network's mask holds a
second measure of the size: its outline. :func:`fit_depth` keeps the rotation and the point the
object's origin projects to, and scales the translation (``t -> s t``, the object nearer or
farther along its ray) to the ``s`` whose rendered silhouette best matches the mask.
:func:`fit_pose` goes on from there in all six degrees of freedom: the point the origin projects
to, the depth and the rotation, each moved in small steps while the match improves. On the real
LM-O crops the keypoints are several pixels off while the mask's outline is closer
(docs/evaluation.md), so the outline corrects rotation and position as well as depth.

Occlusion: where the network sees one of its other objects (``others``), this object may be
hidden, so a rendered pixel there is not counted against the fit; everywhere else a rendered
pixel off the mask, or a mask pixel off the render, is. The score is that IoU.

The mask may be the network's probabilities rather than their threshold: the score is then the
soft IoU ``sum(p d) / (sum(d) + sum(p (1 - d)))`` of the probabilities ``p`` with the drawn
silhouette ``d`` (the IoU itself for a 0/1 mask). A threshold moves the outline to whole pixels
and weighs a pixel the network is unsure of as much as one it is sure of; the probabilities keep
where between two pixels the outline falls, which at a 128 px crop is a per cent of depth a pixel.
On the LM-O frames this took the shipped model from 27.6 to 29.7 % ADD(-S) (docs/evaluation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DEPTH_SEARCH", "POSE_STEPS", "DepthFit", "PoseFit", "fit_depth", "fit_pose"]

#: The range of depth factors :func:`fit_depth` searches (the pose's depth times 0.8 to 1.25).
DEPTH_SEARCH = (0.8, 1.25)
_COARSE = 21  # log-spaced over DEPTH_SEARCH, 1.0 in the middle: steps of 2.2 %
_FINE = 11  # from the best coarse step's neighbour to its other one: 0.45 % apart

#: :func:`fit_pose`'s first steps: the pixels the point the origin projects to moves along x and
#: along y, the per cent the depth moves, the degrees the object turns about each camera axis.
#: Each is halved when no move improves the match, four times (to 0.125 px, 0.125 %, 0.25 degrees:
#: the soft IoU of a probability mask resolves the outline between pixels).
POSE_STEPS = (2.0, 2.0, 4.0)
_HALVINGS = 4
_MAX_MOVES = 60  # moves in all: a bound on the renders (12 a round), reached by few


@dataclass(frozen=True)
class DepthFit:
    """What :func:`fit_depth` found.

    Attributes:
        scale: the factor the translation is multiplied by (1.0: the pose's own depth).
        iou: the silhouette's IoU with the mask at that depth (soft, for probabilities; pixels
            that may be hidden left out), in [0, 1].
        iou_before: the same at the pose's own depth.
    """

    scale: float
    iou: float
    iou_before: float


@dataclass(frozen=True)
class PoseFit:
    """What :func:`fit_pose` found.

    Attributes:
        R, t: the fitted pose (model to camera).
        iou: its silhouette's IoU with the mask (pixels that may be hidden left out).
        iou_before: the same at the pose it started from.
        moves: the steps the search took (0: the start was kept).
    """

    R: np.ndarray
    t: np.ndarray
    iou: float
    iou_before: float
    moves: int


def _image(x: Any, arg: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{arg}: expected an (H, W) array, got shape {a.shape}")
    return a


def _mask_image(x: Any) -> np.ndarray:
    """``mask`` as float64 weights: a bool mask as 0/1, or probabilities checked to be in [0, 1]."""
    a = _image(x, "mask")
    if a.dtype == bool:
        return a.astype(np.float64)
    if not np.issubdtype(a.dtype, np.floating):
        raise TypeError(f"mask: expected a bool array or float probabilities, got {a.dtype}")
    a = a.astype(np.float64)
    finite = bool(np.isfinite(a).all())
    if not finite or a.min() < 0.0 or a.max() > 1.0:
        got = f"values in [{np.nanmin(a)}, {np.nanmax(a)}]" + ("" if finite else " and NaN or inf")
        raise ValueError(f"mask: expected probabilities in [0, 1], got {got}")
    return a


def _bool_image(x: Any, arg: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    a = _image(x, arg)
    if shape is not None and a.shape != shape:
        raise ValueError(f"{arg}: expected the mask's shape {shape}, got {a.shape}")
    if a.dtype != bool:
        raise TypeError(f"{arg}: expected a bool array, got {a.dtype}")
    return a


def _pose(R: Any, t: Any) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise ValueError(f"R: expected a finite (3, 3) rotation, got shape {R.shape}")
    if t.shape != (3,) or not np.isfinite(t).all() or t[2] <= 0:
        raise ValueError(f"t: expected a finite (3,) translation in front of the camera, got {t}")
    return R, t


def _ious(mesh, R, t, scales, K, mask, free, num_threads) -> np.ndarray:
    return _pose_ious(mesh, [(R, t * s) for s in scales], K, mask, free, num_threads)


def _pose_ious(mesh, poses, K, mask, free, num_threads) -> np.ndarray:
    from .data.render import render_batch

    h, w = mask.shape
    renders = render_batch(mesh, [[p] for p in poses], K, w, h, num_threads=num_threads)
    total = float(mask.sum())
    out = np.empty(len(poses))
    for i, r in enumerate(renders):
        drawn = r.mask(0) & free
        inter = float(mask[drawn].sum())  # the soft IoU: the IoU itself for a 0/1 mask
        union = np.count_nonzero(drawn) + total - inter
        out[i] = inter / union if union > 0 else 0.0
    return out


def _checked(mesh, R, t, K, mask, others):
    from .data.mesh import Mesh
    from .geometry import check_intrinsics

    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh: expected a kdfvote.data.mesh.Mesh, got {type(mesh).__name__}")
    R, t = _pose(R, t)
    K = check_intrinsics(K)
    mask = _mask_image(mask)
    if not mask.any():
        raise ValueError("mask: no object pixel to fit a silhouette to")
    free = (
        np.ones(mask.shape, bool) if others is None else ~_bool_image(others, "others", mask.shape)
    )
    return R, t, K, mask, free


def fit_depth(
    mesh,
    R: Any,
    t: Any,
    K: Any,
    mask: Any,
    others: Any = None,
    *,
    num_threads: int | None = None,
) -> DepthFit:
    """The depth factor ``s`` in :data:`DEPTH_SEARCH` whose silhouette, the mesh rendered at
    ``(R, s t)`` through ``K``, best matches ``mask``.

    Args:
        mesh: the object's :class:`kdfvote.data.mesh.Mesh`, in the pose's units.
        R, t: the pose (model to camera); ``t[2] > 0``.
        K: (3, 3) intrinsics of the image ``mask`` is in.
        mask: (H, W) bool, the pixels the network gives the object; or (H, W) float, the
            network's probabilities that a pixel shows it, in [0, 1] (the soft IoU: see the
            module docstring).
        others: (H, W) bool or None, the pixels it gives another of its objects: where this
            one may be hidden (not counted against a silhouette drawn there).
        num_threads: the renderer's threads (default: all cores).

    Returns:
        A :class:`DepthFit`; ``scale`` 1.0 where no depth in the range beats the pose's own.
        Searched on 21 factors 2.2 % apart, then on 11 from the best one's neighbour to the
        other (0.45 % apart): 32 renders at the mask's size.

    Raises:
        ValueError: bad shapes, a pose behind the camera, an empty mask, probabilities outside
            [0, 1].
        TypeError: a mask neither bool nor float, ``others`` not bool.
    """
    R, t, K, mask, free = _checked(mesh, R, t, K, mask, others)
    lo, hi = (math.log(v) for v in DEPTH_SEARCH)
    coarse = np.exp(np.linspace(lo, hi, _COARSE))
    coarse[_COARSE // 2] = 1.0  # exactly the pose's own depth
    ious = _ious(mesh, R, t, coarse, K, mask, free, num_threads)
    before = float(ious[_COARSE // 2])
    best = int(np.argmax(ious))
    step = (hi - lo) / (_COARSE - 1)
    fine = np.exp(np.clip(math.log(coarse[best]) + np.linspace(-step, step, _FINE), lo, hi))
    fine_ious = _ious(mesh, R, t, fine, K, mask, free, num_threads)
    scale, iou = float(coarse[best]), float(ious[best])
    if fine_ious.max() > iou:
        scale, iou = float(fine[int(np.argmax(fine_ious))]), float(fine_ious.max())
    if iou <= before:  # no better depth: keep the pose's own
        return DepthFit(1.0, before, before)
    return DepthFit(scale, iou, before)


def _turn(axis: int, degrees: float) -> np.ndarray:
    """The rotation by ``degrees`` about camera axis ``axis`` (0 x, 1 y, 2 z)."""
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    i, j = [a for a in range(3) if a != axis]
    out = np.eye(3)
    out[i, i], out[i, j], out[j, i], out[j, j] = c, -s, s, c
    return out


def _moves(R: np.ndarray, uv: np.ndarray, z: float, level: float) -> list[tuple]:
    """The twelve neighbours of (R, uv, z) at ``level`` (1, then halves) of :data:`POSE_STEPS`."""
    px, per_cent, degrees = (v * level for v in POSE_STEPS)
    out = []
    for sign in (-1.0, 1.0):
        out += [(R, uv + (sign * px, 0.0), z), (R, uv + (0.0, sign * px), z)]
        out.append((R, uv, z * (1.0 + sign * per_cent / 100.0)))
        out += [(_turn(a, sign * degrees) @ R, uv, z) for a in range(3)]
    return out


def fit_pose(
    mesh,
    R: Any,
    t: Any,
    K: Any,
    mask: Any,
    others: Any = None,
    *,
    num_threads: int | None = None,
) -> PoseFit:
    """The pose near ``(R, t)`` whose silhouette, the mesh rendered through ``K``, best matches
    ``mask``: :func:`fit_depth` first, then a search over all six degrees of freedom.

    From the depth fit's pose, each round renders the twelve moves of :data:`POSE_STEPS` (the
    point the origin projects to ± a step along x and along y, the depth ± a step, the object
    turned ± a step about each camera axis, about its own origin) and takes the best if it
    improves the IoU; when none does, the steps are halved, four times at most. At most 60
    moves and five rounds that find none (780 renders at the mask's size after the depth fit's
    32); most fits take fewer.

    Args:
        mesh, R, t, K, mask, others, num_threads: as :func:`fit_depth`.

    Returns:
        A :class:`PoseFit`; the starting pose (``moves`` 0) where nothing beats it.

    Raises:
        ValueError: bad shapes, a pose behind the camera, an empty mask, probabilities outside
            [0, 1].
        TypeError: a mask neither bool nor float, ``others`` not bool.
    """
    R, t, K, mask, free = _checked(mesh, R, t, K, mask, others)
    depth = fit_depth(mesh, R, t, K, mask, others, num_threads=num_threads)
    uvw = K @ (t * depth.scale)
    uv, z = uvw[:2] / uvw[2], float(uvw[2])
    best, level, moves = depth.iou, 1.0, 0
    while moves < _MAX_MOVES:
        cand = _moves(R, uv, z, level)
        poses = [(r, zz * np.linalg.solve(K, (p[0], p[1], 1.0))) for r, p, zz in cand]
        ious = _pose_ious(mesh, poses, K, mask, free, num_threads)
        i = int(np.argmax(ious))
        if ious[i] > best:
            best, moves = float(ious[i]), moves + 1
            R, uv, z = cand[i]
        elif level > 0.5**_HALVINGS:
            level /= 2
        else:
            break
    t_out = z * np.linalg.solve(K, (uv[0], uv[1], 1.0))
    return PoseFit(R, t_out, best, depth.iou_before, moves)
