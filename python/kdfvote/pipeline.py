"""``PoseEstimator``: image -> KDF network -> distance vote -> PnP -> :class:`Pose`.

The second half, fields -> vote -> PnP, is :func:`pose_from_fields`, usable without a network
(e.g. on ground-truth fields, or fields from another model). The ``kdfvote predict`` command
(:mod:`kdfvote.cli.predict`) runs a checkpoint on image files and writes the poses as JSON and the
pictures as PNG.
"""

from __future__ import annotations

import copy
import importlib.util
import logging
import math
import os
import warnings
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from ._checks import is_int
from .geometry import solve_pnp
from .voting import vote

log = logging.getLogger(__name__)

#: ``PoseEstimator(runtime=...)``: what runs the network's forward pass.
RUNTIMES = ("auto", "torch", "onnxruntime")

__all__ = [
    "DEPTH_FACTOR",
    "SILHOUETTE_FITS",
    "VOTE_SETTINGS",
    "Pose",
    "PoseEstimator",
    "UnlikeTrainingWarning",
    "pose_confidence",
    "pose_from_fields",
    "pose_from_keypoints",
    "solver_for",
    "spread_keypoints",
    "supported_keypoints",
    "unlike_training",
]

_DIAGONAL = 0.06 / math.sqrt(2.0)  # each axis's part of a 6 % diagonal shift
#: The shifts of the extra crops of ``PoseEstimator(views=)``, as fractions of the crop's side:
#: right, left, down, up, then the four diagonals, each 6 % (the network trained on crops
#: shifted up to 15 %). ``views=n`` reads the crop around the box and the first n - 1 of these.
VIEW_SHIFTS = (
    (0.06, 0.0), (-0.06, 0.0), (0.0, 0.06), (0.0, -0.06),
    (_DIAGONAL, _DIAGONAL), (-_DIAGONAL, -_DIAGONAL),
    (_DIAGONAL, -_DIAGONAL), (-_DIAGONAL, _DIAGONAL),
)  # fmt: skip

#: Defaults of :func:`pose_from_fields`: a keypoint PnP uses needs this many voters and inliers.
MIN_VOTERS = 5
MIN_INLIERS = 3


@dataclass(frozen=True)
class Pose:
    """A pose estimate and what it came from.

    Attributes:
        R: (3, 3) float64 model-to-camera rotation. t: (3,) float64 translation (model units).
        keypoints_2d: (K, 2) voted keypoints in the input image's pixels.
        inlier_ratio: (K,) vote support of each keypoint.
        covariance: (K, 2, 2) keypoint covariances (with ``refine=True``) or None.
        used: (K,) bool, the keypoints the final PnP fit used (finite, enough vote support,
            a RANSAC inlier, a finite covariance when weighted).
        solver: "pnp" (:func:`kdfvote.geometry.solve_pnp`) or "axis"
            (:func:`kdfvote.geometry.axial.solve_axis_pose`: collinear keypoints, the roll
            canonical).
        confidence: how much the vote supports the pose, in [0, 1]
            (:func:`pose_confidence`): the inlier ratios of the keypoints the fit used, summed
            over all K keypoints and divided by K, so an unused keypoint counts 0. Threshold it
            to drop poses (docs/pipeline.md); ``kdfvote eval`` and ``predict`` write it as the
            BOP CSV's score.
        silhouette_iou: with the estimator's ``mesh``, the IoU of the object's silhouette at
            the pose with the network's mask probabilities (the soft IoU of
            :mod:`kdfvote.silhouette`), after the silhouette fit; None without a mesh.
    """

    R: np.ndarray
    t: np.ndarray
    keypoints_2d: np.ndarray
    inlier_ratio: np.ndarray
    covariance: np.ndarray | None
    used: np.ndarray
    solver: str = "pnp"
    confidence: float = float("nan")
    silhouette_iou: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {}
        for k, v in asdict(self).items():
            out[k] = v if v is None or isinstance(v, str) else np.asarray(v).tolist()
        return out


def solver_for(keypoints_3d: Any) -> str:
    """The pose solver for these model keypoints: "axis" when they are collinear, else "pnp"."""
    from .geometry.axial import is_collinear

    return "axis" if is_collinear(keypoints_3d) else "pnp"


def supported_keypoints(
    res: Any,
    *,
    min_voters: int = MIN_VOTERS,
    min_inliers: int = MIN_INLIERS,
    min_inlier_ratio: float = 0.0,
) -> np.ndarray:
    """(K,) bool: the keypoints of a :class:`kdfvote.VoteResult` with enough vote support.

    A keypoint is supported when it is finite, had at least ``min_voters`` voters, its winning
    hypothesis at least ``min_inliers`` inliers and an inlier ratio of at least
    ``min_inlier_ratio``. (Two voters define a hypothesis and are its inliers by construction, so
    ``min_inliers >= 3`` asks for independent support.)
    """
    _check_support(min_voters, min_inliers, min_inlier_ratio)
    return (
        np.all(np.isfinite(res.keypoints), axis=-1)
        & (np.asarray(res.n_voters) >= min_voters)
        & (np.asarray(res.scores) >= min_inliers)
        & (np.asarray(res.inlier_ratio) >= min_inlier_ratio)
    )


def _check_support(min_voters: Any, min_inliers: Any, min_inlier_ratio: Any) -> None:
    for name, v in (("min_voters", min_voters), ("min_inliers", min_inliers)):
        if not is_int(v) or v < 0:
            raise ValueError(f"{name}: expected an integer >= 0, got {v!r}")
    if isinstance(min_inlier_ratio, bool) or not (
        isinstance(min_inlier_ratio, (int, float, np.number)) and 0 <= min_inlier_ratio <= 1
    ):
        raise ValueError(f"min_inlier_ratio: expected a number in [0, 1], got {min_inlier_ratio!r}")


def pose_from_fields(
    distances: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    keypoints_3d: np.ndarray,
    *,
    weighted: bool = True,
    method: str = "epnp",
    ransac: bool = False,
    min_inlier_ratio: float = 0.0,
    solver: str | None = None,
    min_voters: int = MIN_VOTERS,
    min_inliers: int = MIN_INLIERS,
    onto_axis: bool = True,
    **vote_kwargs: Any,
) -> Pose:
    """Vote the keypoints of (K, H, W) fields over ``mask`` and solve PnP with ``K``.

    Args:
        distances: (Kp, H, W) distances in pixels. mask: (H, W) object mask.
        K: (3, 3) intrinsics of the image the fields are in.
        keypoints_3d: (Kp, 3) model keypoints, in the order of the fields.
        weighted: refine the vote (``refine=True``) and weight PnP by the keypoint covariances.
        method, ransac: passed to :func:`kdfvote.geometry.solve_pnp`.
        min_inlier_ratio: keypoints with less vote support are left out of PnP.
        min_voters, min_inliers: keypoints with fewer voters, or whose winning hypothesis has
            fewer inliers, are left out of PnP (:func:`supported_keypoints`).
        solver: None chooses from ``keypoints_3d``: "axis"
            (:func:`kdfvote.geometry.axial.solve_axis_pose`) when they are collinear, else "pnp";
            or force one.
        onto_axis: with the axis solver, move the keypoints onto ``mask``'s symmetry axis first
            (:func:`pose_from_keypoints`).
        **vote_kwargs: passed to :func:`kdfvote.vote`.
    """
    kps3 = np.asarray(keypoints_3d, dtype=np.float64)
    if hasattr(distances, "detach"):  # a torch tensor, e.g. bf16/fp16 autocast output
        distances = distances.detach().float().cpu().numpy()
    d = np.asarray(distances)
    if d.ndim != 3 or d.shape[0] != len(kps3):
        raise ValueError(
            f"distances: expected shape ({len(kps3)}, H, W) for {len(kps3)} keypoints_3d, "
            f"got {d.shape}"
        )
    res = vote(d, mask, refine=weighted, **vote_kwargs)
    return pose_from_keypoints(
        res,
        K,
        kps3,
        weighted=weighted,
        method=method,
        ransac=ransac,
        min_inlier_ratio=min_inlier_ratio,
        min_voters=min_voters,
        min_inliers=min_inliers,
        solver=solver,
        mask=mask,
        onto_axis=onto_axis,
    )


def pose_from_keypoints(
    res: Any,
    K: np.ndarray,
    keypoints_3d: np.ndarray,
    *,
    weighted: bool = True,
    method: str = "epnp",
    ransac: bool = False,
    min_inlier_ratio: float = 0.0,
    min_voters: int = MIN_VOTERS,
    min_inliers: int = MIN_INLIERS,
    solver: str | None = None,
    mask: Any = None,
    onto_axis: bool = True,
) -> Pose:
    """The pose from a vote's result (:class:`kdfvote.VoteResult` of the distance or direction
    vote): the supported keypoints (:func:`supported_keypoints`), then PnP or, for collinear
    ``keypoints_3d``, the axis solver (``solver=None`` chooses; "pnp" / "axis" force one).
    ``Pose.used`` is what the final fit really used (RANSAC inliers, finite covariances).

    ``mask`` (H, W), the voters' mask in the keypoints' pixels: with the axis solver and
    ``onto_axis`` (default), the keypoints are first moved onto the mask's symmetry axis
    (:func:`kdfvote.geometry.axial.onto_mask_axis`, when the mask is elongated), and
    ``Pose.keypoints_2d`` holds them as the fit used them.

    Raises ``ValueError`` when too few keypoints are supported for the solver, and when the fit
    puts a model keypoint at or behind the camera plane (no real view does; a hallucinated
    object in clutter or noise does)."""
    kps3 = np.asarray(keypoints_3d, dtype=np.float64)
    solver = solver_for(kps3) if solver is None else solver
    if solver not in ("pnp", "axis"):
        raise ValueError(f"solver: expected 'pnp', 'axis' or None, got {solver!r}")
    used = supported_keypoints(
        res, min_voters=min_voters, min_inliers=min_inliers, min_inlier_ratio=min_inlier_ratio
    )
    cov = res.covariance if weighted and res.covariance is not None else None
    if cov is not None and solver == "axis":  # no usable covariance: left out of the fit
        used &= np.all(np.isfinite(cov.reshape(len(cov), -1)), axis=1)
    need = 3 if solver == "axis" else 4
    if used.sum() < need:
        raise ValueError(
            f"pose: only {int(used.sum())} keypoints were found (need {need} for the {solver} "
            "solver); the mask may be too small or the fields unusable"
        )
    cov_used = None if cov is None else cov[used]
    keypoints = np.asarray(res.keypoints, dtype=np.float64)
    if solver == "axis":
        from .geometry.axial import onto_mask_axis, solve_axis_pose

        if mask is not None and onto_axis:
            keypoints = onto_mask_axis(keypoints, mask)
        R, t = solve_axis_pose(kps3[used], keypoints[used], K, weights=cov_used)
    else:
        R, t, fitted = solve_pnp(
            kps3[used],
            keypoints[used],
            K,
            method=method,
            ransac=ransac,
            weights=cov_used,
            return_inliers=True,
        )
        used[np.flatnonzero(used)] = fitted
    _check_in_front(kps3, R, t)
    confidence = pose_confidence(res.inlier_ratio, used)
    return Pose(R, t, keypoints, res.inlier_ratio, res.covariance, used, solver, confidence)


def _check_in_front(keypoints_3d: np.ndarray, R: np.ndarray, t: np.ndarray) -> None:
    """Raise when the fitted pose puts a model keypoint at or behind the camera plane (z <= 0).

    No real view does that, yet PnP and the axis solver fit one to any set of 2D points: a
    network that hallucinates an object in clutter or noise gets a consistent vote, and a fit
    with the object half behind the lens (the 5700-step Lite0 swab model on uniform noise: z
    from -67 to 117 mm), so the vote's confidence alone would let it through."""
    z = (np.asarray(keypoints_3d, np.float64) @ np.asarray(R).T + np.asarray(t).reshape(3))[:, 2]
    behind = ~(z > 0)
    if behind.any():
        zs = ", ".join(f"{v:.1f}" for v in z[behind])
        raise ValueError(
            f"pose: the fit puts {int(behind.sum())} of {len(z)} keypoints at or behind the "
            f"camera (z = {zs}): no such view exists; the image may not show the object, or "
            "its fields are unusable"
        )


def pose_confidence(inlier_ratio: Any, used: Any) -> float:
    """A pose's confidence in [0, 1]: ``sum(inlier_ratio[used]) / K``.

    Each keypoint's inlier ratio is the share of its voters within the inlier threshold of the
    winning hypothesis (:attr:`kdfvote.VoteResult.inlier_ratio`); a keypoint the fit did not use
    (too little support, a RANSAC outlier) counts 0. 1 means every keypoint was used and all its
    voters agreed on it.
    """
    ratio = np.asarray(inlier_ratio, dtype=np.float64).reshape(-1)
    keep = np.asarray(used, dtype=bool).reshape(-1)
    if ratio.shape != keep.shape or not len(ratio):
        raise ValueError(
            f"inlier_ratio, used: expected two (K,) arrays, got {ratio.shape} and {keep.shape}"
        )
    total = float(np.nan_to_num(ratio[keep], nan=0.0).clip(0.0, 1.0).sum())
    return total / len(ratio)


_FROM_MODEL: Any = object()  # "take it from the checkpoint" (None means "no limit")

#: The vote settings :class:`PoseEstimator` takes, by field: keywords of :func:`kdfvote.vote`
#: (``max_distance`` apart) and of :func:`kdfvote.voting.direction.direction_vote`.
VOTE_SETTINGS = {
    "distance": (
        "n_voters",
        "n_triplets",
        "threshold",
        "refine",
        "seed",
        "num_threads",
        "strategy",
    ),
    "direction": ("n_voters", "n_hypotheses", "cos_threshold", "refine", "seed", "num_threads"),
}


class UnlikeTrainingWarning(UserWarning):
    """An image or camera far from what the network was trained on, or a pose at a depth far
    from its training scenes' (:data:`DEPTH_FACTOR`): the pose may be wrong."""


def _check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected True or False, got {value!r}")
    return bool(value)


def _pose_settings(
    weighted: Any,
    method: Any,
    ransac: Any,
    min_inlier_ratio: Any,
    min_voters: Any,
    min_inliers: Any,
    onto_axis: Any,
) -> dict[str, Any]:
    """The keywords of :func:`pose_from_keypoints` a :class:`PoseEstimator` passes, checked."""
    from .geometry.pnp import _METHODS

    if method not in _METHODS:
        raise ValueError(f"method: expected one of {_METHODS}, got {method!r}")
    _check_support(min_voters, min_inliers, min_inlier_ratio)
    return {
        "weighted": _check_bool("weighted", weighted),
        "method": method,
        "ransac": _check_bool("ransac", ransac),
        "min_inlier_ratio": float(min_inlier_ratio),
        "min_voters": int(min_voters),
        "min_inliers": int(min_inliers),
        "onto_axis": _check_bool("onto_axis", onto_axis),
    }


def _vote_settings(
    field: str, given: dict[str, Any], tuned: Any, max_distance: float | None, weighted: bool
) -> dict[str, Any]:
    """The vote's keywords: those given, else those tuned for the network (``meta["vote"]``),
    else the vote's defaults; checked now, by the vote's own checks on a tiny field."""
    keys = VOTE_SETTINGS[field]
    for name, value in given.items():
        if value is not None and name not in keys:
            raise ValueError(
                f"{name}: not a setting of the {field} vote (it takes {', '.join(keys)})"
            )
    kw = {k: v for k, v in dict(tuned or {}).items() if k in keys}
    kw.update({k: v for k, v in given.items() if v is not None})
    if field == "direction":
        from ._checks import _check_int
        from .voting.direction import direction_vote

        kw.setdefault("refine", weighted)
        _check_int("n_voters", kw.get("n_voters", 2), 2)
        _check_int("n_hypotheses", kw.get("n_hypotheses", 1), 1)
        probe = {**kw, "n_voters": 2, "n_hypotheses": 1}
        direction_vote(np.ones((1, 2, 3, 3), np.float32), np.ones((3, 3), bool), **probe)
        return kw
    from .voting import prepare_inputs

    # the network regresses t = ln(D / r): its errors are alike in t, so the winners are
    # refined on log-distance residuals
    kw.setdefault("refine", "log" if weighted else False)
    kw["max_distance"] = max_distance
    prepare_inputs(np.ones((1, 3, 3), np.float32), np.ones((3, 3), bool), **kw)
    return kw


def _object_mesh(mesh: Any) -> Any:
    """``mesh`` as a :class:`kdfvote.data.mesh.Mesh` (read from a path), or None."""
    if mesh is None:
        return None
    from .data.mesh import Mesh, load_mesh

    if isinstance(mesh, (str, os.PathLike)):
        mesh = load_mesh(mesh)
    if not isinstance(mesh, Mesh):
        raise TypeError(
            f"mesh: expected a Mesh, a PLY / OBJ path or None, got {type(mesh).__name__}"
        )
    return mesh


def _keypoint_scale(given: Any, meta: dict[str, Any]) -> float:
    """The factor of :func:`spread_keypoints`: given, else stored with the weights, else 1."""
    name = "keypoint_scale"
    if given is None:
        given, name = (
            (meta.get("vote") or {}).get("keypoint_scale", 1.0),
            "meta['vote']['keypoint_scale']",
        )
    if isinstance(given, bool) or not isinstance(given, (int, float, np.number)):
        raise TypeError(f"{name}: expected a number > 0, got {type(given).__name__}")
    if not (np.isfinite(given) and given > 0):
        raise ValueError(f"{name}: expected a finite number > 0, got {given!r}")
    return float(given)


def spread_keypoints(res: Any, scale: float) -> Any:
    """A vote's result with its keypoints moved away from their centroid by ``scale`` (the
    mean of those it found; the NaN ones stay NaN) and their covariances by ``scale**2``: the
    same constellation, ``scale`` times as large. ``scale == 1`` returns ``res`` itself."""
    if scale == 1.0:
        return res
    kp = np.asarray(res.keypoints, dtype=np.float64)
    found = np.isfinite(kp).all(axis=-1)
    if found.sum() < 2:
        return res
    centre = kp[found].mean(axis=0)
    cov = res.covariance
    return replace(
        res,
        keypoints=centre + (kp - centre) * scale,
        covariance=None if cov is None else np.asarray(cov) * scale**2,
    )


def _views(given: Any, meta: dict[str, Any], crop: str) -> int:
    """How many crops an estimate reads: given, else stored with the weights, else 1."""
    name = "views"
    if given is None:
        given, name = (meta.get("vote") or {}).get("views", 1), "meta['vote']['views']"
    most = len(VIEW_SHIFTS) + 1
    if not is_int(given):
        raise TypeError(f"{name}: expected an integer in [1, {most}], got {type(given).__name__}")
    if not 1 <= given <= most:
        raise ValueError(f"{name}: expected an integer in [1, {most}], got {given!r}")
    if given > 1 and crop == "window":
        raise ValueError(
            f"{name}: {given} views need a network trained on object crops; this one reads "
            "native-scale windows (crop='window'), one view"
        )
    return int(given)


#: What ``PoseEstimator(silhouette_fit=)`` fits to the mask's outline, given a mesh.
SILHOUETTE_FITS = ("depth", "pose")


def _silhouette_fit(given: Any, meta: dict[str, Any]) -> str:
    """What the silhouette fit moves: given, else stored with the weights, else the depth."""
    name = "silhouette_fit"
    if given is None:
        name = "meta['vote']['silhouette_fit']"
        given = (meta.get("vote") or {}).get("silhouette_fit", "depth")
    if given not in SILHOUETTE_FITS:
        raise ValueError(f"{name}: expected one of {SILHOUETTE_FITS}, got {given!r}")
    return str(given)


def _in_crop(res: Any, A_from: Any, A_to: Any) -> Any:
    """A vote's result moved from the pixels of crop ``A_from`` into those of ``A_to``: both
    (2, 3) maps from the image, scale and shift only (``kdfvote.data.augment.crop_around``)."""
    A_from, A_to = np.asarray(A_from, np.float64), np.asarray(A_to, np.float64)
    a = np.diag(A_to[:, :2]) / np.diag(A_from[:, :2])
    kp = (np.asarray(res.keypoints, np.float64) - A_from[:, 2]) * a + A_to[:, 2]
    cov = res.covariance
    cov = None if cov is None else np.asarray(cov, np.float64) * np.outer(a, a)
    return replace(res, keypoints=kp, covariance=cov)


def _map_in_crop(values: Any, A_from: Any, A_to: Any) -> np.ndarray:
    """An (H, W) map of crop ``A_from`` resampled into the pixels of crop ``A_to`` (bilinear;
    NaN where ``A_from`` does not see): see :func:`_in_crop`."""
    import cv2

    A_from, A_to = np.asarray(A_from, np.float64), np.asarray(A_to, np.float64)
    a = np.diag(A_from[:, :2]) / np.diag(A_to[:, :2])
    M = np.array([[a[0], 0.0, A_from[0, 2] - a[0] * A_to[0, 2]],
                  [0.0, a[1], A_from[1, 2] - a[1] * A_to[1, 2]]])  # fmt: skip
    v = np.asarray(values, np.float32)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP  # M maps A_to's pixels to A_from's
    return cv2.warpAffine(v, M, v.shape[::-1], flags=flags, borderValue=float("nan"))


def _mean_in_crop(first: Any, maps: Any, crops: list, A_to: Any) -> np.ndarray:
    """The pixelwise mean of ``first``, an (H, W) map in crop ``A_to``'s pixels, and ``maps``,
    those of ``crops`` resampled into them, over the maps that see each pixel (``first`` sees
    them all)."""
    moved = [_map_in_crop(m, c, A_to) for m, c in zip(maps, crops, strict=True)]
    stack = np.stack([np.asarray(first, np.float32), *moved])
    seen = np.isfinite(stack)
    return np.where(seen, stack, 0.0).sum(axis=0) / np.maximum(seen.sum(axis=0), 1)


def _training_view(meta: dict[str, Any]) -> tuple[tuple[int, int] | None, np.ndarray | None]:
    """``(size (H, W), K)`` of the images the network was trained on, where the metadata tells
    (``meta["camera"]``, or the toy set's scenes); None for what it does not."""
    cam = meta.get("camera") or {}
    config = meta.get("config") or {}
    if cam.get("K") is not None:
        size = cam.get("size")
        hw = (int(size[0]), int(size[1])) if size else None
        return hw, np.asarray(cam["K"], float)
    if config.get("dataset") == "toy" and config.get("scene_size"):
        from .data.toy import SwabDataset

        s = int(config["scene_size"])
        return (s, s), SwabDataset(0, size=s).K
    return None, None


def _training_depths(meta: dict[str, Any]) -> tuple[float, float] | None:
    """``(min, max)`` camera z of the object in the training scenes, where the metadata tells
    (``config["distance"]``, or the toy set's fixed distance); None for what it does not."""
    config = meta.get("config") or {}
    if config.get("distance") is not None:
        lo, hi = (float(d) for d in config["distance"])
        return lo, hi
    if config.get("dataset") == "toy":
        from .data.toy import SwabDataset

        d = SwabDataset(0).distance
        return d, d
    return None


#: Why a network trained on object crops gives no pose without a box: its scan found nothing.
NOT_FOUND = (
    "image: the network found no object in the whole image (scanned with "
    "kdfvote.locate.find_objects); give its box as roi=(x, y, w, h)"
)

#: How far (as a factor) a pose's depth may be from the training depths before it warns: the
#: object then appears at a scale the network never saw, as with a focal length 1.5x off.
DEPTH_FACTOR = 1.5


def unlike_training(
    shape: tuple[int, ...], K: np.ndarray, size: tuple[int, int] | None, K_train: Any
) -> list[str]:
    """Why an (H, W) image seen with ``K`` is far from the training views (``size`` (H, W) and
    ``K_train``, either None when unknown): the reasons, empty when it is alike.

    Far is: a side more than 1.5x off the training size, non-square pixels (fx / fy off 1 by
    more than 10 %), a focal length more than 1.5x off the training one, or a principal point
    outside the middle half of the image.
    """
    h, w = int(shape[0]), int(shape[1])
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    why = []
    if size is not None:
        ratio = max(h / size[0], size[0] / h, w / size[1], size[1] / w)
        if ratio > 1.5:
            why.append(
                f"the image is {w} x {h} px, the network was trained on {size[1]} x {size[0]}"
            )
    if not 1 / 1.1 < fx / fy < 1.1:
        why.append(f"K has fx / fy = {fx / fy:.2f} (non-square pixels)")
    if K_train is not None:
        f0 = float(np.sqrt(K_train[0, 0] * K_train[1, 1]))
        f = float(np.sqrt(abs(fx * fy)))
        if not f0 / 1.5 < f < f0 * 1.5:
            why.append(f"K's focal length is {f:.0f} px, the network was trained at {f0:.0f}")
    if not (0.25 * w <= cx <= 0.75 * w and 0.25 * h <= cy <= 0.75 * h):
        why.append(f"K's principal point ({cx:.0f}, {cy:.0f}) is far from the image centre")
    return why


def _scaled(size: tuple[int, int], s: float) -> tuple[int, int]:
    """An image size (either order) resized by ``s`` (``rescale``), at least 32 px a side."""
    return max(32, round(size[0] * s)), max(32, round(size[1] * s))


class PoseEstimator:
    """A trained network for one object, with the vote and the pose solver after it.

    The defaults come from how the network was trained (its checkpoint's metadata):

    - a distance network votes with the ``max_distance`` it was trained with (the
      distance-limited loss leaves distances beyond it meaningless, so those pixels must not
      vote) and decodes with its ``r``; a direction network votes with
      :func:`kdfvote.voting.direction.direction_vote`;
    - the voters are the pixels of the *predicted* mask (as the paper does);
    - a network trained on object crops (``crop="object"``) sees the image cropped around ``roi``
      (without one, around the box :meth:`find` scans the image for) and resized to its input
      size; one trained on native-scale windows (``crop="window"``)
      sees the whole image (or a window around ``roi``) at the training camera's pixel scale
      (``rescale``);
    - a distance network's winners are refined on log-distance residuals (``refine="log"`` in
      :func:`kdfvote.vote`): it regresses t = ln(D / r), so its errors are alike in t and grow
      with the distance in pixels (the resnet18 swab model on its val split: 97 % of scenes
      within 5 px, median 1.75 px, against 91 % and 2.43 px refined in pixels);
    - collinear keypoints (an object with a symmetry axis) use the axis solver, after the
      keypoints are moved onto the predicted mask's symmetry axis (``onto_axis``);
    - vote settings stored with the weights (``meta["vote"]``, chosen on the validation split)
      are the vote's defaults.

    Every setting is checked here, not at the first estimate. An image or camera far from the
    training views (:func:`unlike_training`) gives an :class:`UnlikeTrainingWarning`, and so does
    a pose more than :data:`DEPTH_FACTOR` off the training depths (where the metadata tells them).
    A fit with a model keypoint at or behind the camera is refused (``ValueError``).

    Args:
        model: a :class:`kdfvote.model.KDFNet` or :class:`kdfvote.export.OnnxKDFNet`
            (``model.checkpoint_meta`` supplies the defaults).
        keypoints_3d: (K, 3) model keypoints (default: the checkpoint's, the object's row of them
            for a network of several objects).
        obj_id: for a network of several objects (``model.obj_ids``, e.g. the shipped "lmo"
            model's eight LM-O objects), the one this estimator poses; :meth:`for_object` gives
            the estimator of another one on the same network.
        input_size: (H, W) to crop and resize to (default: from the checkpoint; None with
            ``crop="window"``).
        rescale: for a network trained on native-scale windows, resize the image (or the
            window around ``roi``) by the training camera's focal length over ``K``'s, so the
            object appears at the scale it was trained at; the fields, the vote and the pose
            are in that view, the keypoints mapped back. A distance network measures in pixels:
            another lens otherwise shows it sizes it never saw. Where the metadata gives the
            training K; focal lengths within 2 % are not resampled. False: the image as it is.
        mask_threshold: mask probability in [0, 1) above which a pixel votes.
        max_distance: the distance vote's limit in pixels; default the one tuned for the
            network on its validation split (``meta["vote"]``), else the limit it was trained
            with (None: all predicted-mask pixels vote).
        r: decode t = log(D / r) with this r (default: the network's).
        bf16: run the network in bf16 autocast on the CPU. None (the default) runs float32: bf16
            is 1.6-2x faster here, but it moves the fields by up to 0.04 in t and the shipped
            swab model's voted keypoints by 0.17 px median (docs/speed.md), so it is opt-in.
        runtime: what runs the forward pass. ``"auto"`` (default): onnxruntime for a KDFNet on
            the CPU in float32 when the ``[onnx]`` extra is installed (the model is exported in
            memory at the first prediction, ~2 s; same fields, ~2x faster), else torch.
            ``"torch"`` or ``"onnxruntime"`` force one. :attr:`model` is the torch network
            either way; :attr:`network` is what runs.
        n_voters, n_triplets, threshold, refine, seed, num_threads, strategy: the distance
            vote's settings (:func:`kdfvote.vote`); n_voters, n_hypotheses, cos_threshold,
            refine, seed, num_threads: the direction vote's. None (default): the one tuned for
            the network (``meta["vote"]``), else the vote's default; ``refine`` defaults to
            ``"log"`` for a distance network (``True`` for a direction one) when ``weighted``.
        solver: "pnp", "axis" or None (chosen from ``keypoints_3d``: :func:`solver_for`).
        weighted, method, ransac, min_inlier_ratio, min_voters, min_inliers, onto_axis: the
            pose's settings (:func:`pose_from_keypoints`). With the axis solver the keypoints
            are moved onto the predicted mask's symmetry axis before the pose
            (``onto_axis=False`` turns that off).
        keypoint_scale: move the voted keypoints away from their centroid by this factor
            before the pose (> 0; 1: as voted). A network's voted keypoints spread less than
            the true ones (a shrunk object reads as a farther one); the factor measured on
            held-out renders of its training recipe is stored with its weights
            (``meta["vote"]["keypoint_scale"]``, ``tools/ship_lmo.py --keypoint-scale``) and is the
            default, else 1.
        mesh: the object's mesh (a :class:`kdfvote.data.mesh.Mesh` or a PLY / OBJ path, in the
            keypoints' units): with it, each pose is moved to where the rendered silhouette
            best matches the network's mask (pixels of its other objects may hide it), as
            ``silhouette_fit`` says. None: the keypoint pose as it is. :meth:`with_mesh` gives
            this estimator with another.
        silhouette_fit: what that fit moves: ``"depth"``, along the line of sight only
            (:func:`kdfvote.silhouette.fit_depth`, 32 renders), or ``"pose"``, the depth and
            then all six degrees of freedom (:func:`kdfvote.silhouette.fit_pose`, up to 812
            renders). Default ``meta["vote"]["silhouette_fit"]`` (the shipped LM-O model's,
            chosen on held-out renders: ``tools/lmo_views.py``), else ``"depth"``.
        views: how many crops of the object an estimate reads (1 to 9): the crop around the box
            and, from 2, ones shifted by 6 % of its side (:data:`VIEW_SHIFTS`). The keypoints
            voted in each are brought into the first one's pixels and averaged
            (:func:`kdfvote.voting.fuse.mean_vote`) before the pose, and the silhouette fit
            compares with their mean mask. Default ``meta["vote"]["views"]`` (the shipped
            LM-O model's, chosen on held-out renders: ``tools/lmo_views.py``), else 1. Each
            view is one more forward pass and vote. A network trained on native-scale windows
            reads one.

    Attributes:
        vote_kwargs: what each vote is called with (settled: tuned values, refinement, limit).
        pose_kwargs: what :func:`pose_from_keypoints` is called with.
    """

    def __init__(
        self,
        model,
        keypoints_3d=None,
        *,
        input_size=_FROM_MODEL,
        rescale: bool = True,
        mask_threshold: float = 0.5,
        max_distance=_FROM_MODEL,
        r: float | None = None,
        bf16: bool | None = None,
        runtime: str = "auto",
        n_voters: int | None = None,
        n_triplets: int | None = None,
        threshold: float | None = None,
        refine: bool | str | None = None,
        seed: int | None = None,
        num_threads: int | None = None,
        strategy: str | None = None,
        n_hypotheses: int | None = None,
        cos_threshold: float | None = None,
        solver: str | None = None,
        weighted: bool = True,
        method: str = "epnp",
        ransac: bool = False,
        min_inlier_ratio: float = 0.0,
        min_voters: int = MIN_VOTERS,
        min_inliers: int = MIN_INLIERS,
        onto_axis: bool = True,
        keypoint_scale: float | None = None,
        mesh: Any = None,
        views: int | None = None,
        silhouette_fit: str | None = None,
        obj_id: int | None = None,
    ) -> None:
        meta = getattr(model, "checkpoint_meta", None) or {}
        from .prediction import object_index

        #: the object this estimator poses, for a network of several (``model.obj_ids``)
        self.obj_id = obj_id
        self._object = object_index(list(getattr(model, "obj_ids", None) or [0]), obj_id)
        self._several = len(getattr(model, "obj_ids", None) or [0]) > 1
        if runtime not in RUNTIMES:
            raise ValueError(f"runtime: expected one of {RUNTIMES}, got {runtime!r}")
        self.model = model.eval()
        self.runtime = runtime
        self._runner: Any = None  # what runs the forward, chosen at the first prediction
        self._onnx_file: str | None = None  # a file with the model's numbers (shipped models)
        self.field = getattr(model, "field", "distance")
        self.keypoints_3d = _model_keypoints(keypoints_3d, meta, self._object)
        self.crop = (meta.get("config") or {}).get("crop", "object")
        if input_size is _FROM_MODEL:
            input_size = None if self.crop == "window" else meta.get("input_size")
        self.input_size = tuple(int(v) for v in input_size) if input_size else None
        self.rescale = _check_bool("rescale", rescale)
        self.max_distance = self._limit(max_distance, meta)
        self.r = None if r is None else float(r)
        self.bf16 = bf16
        self.mask_threshold = _check_mask_threshold(mask_threshold)
        if solver not in (None, "pnp", "axis"):
            raise ValueError(f"solver: expected 'pnp', 'axis' or None, got {solver!r}")
        self.solver = solver or solver_for(self.keypoints_3d)
        self.pose_kwargs = _pose_settings(
            weighted, method, ransac, min_inlier_ratio, min_voters, min_inliers, onto_axis
        )
        given = {"n_voters": n_voters, "n_triplets": n_triplets, "threshold": threshold,
                 "refine": refine, "seed": seed, "num_threads": num_threads, "strategy": strategy,
                 "n_hypotheses": n_hypotheses, "cos_threshold": cos_threshold}  # fmt: skip
        self.vote_kwargs = _vote_settings(
            self.field, given, meta.get("vote"), self.max_distance, bool(weighted)
        )
        self.keypoint_scale = _keypoint_scale(keypoint_scale, meta)
        self.views = _views(views, meta, self.crop)
        self.mesh = _object_mesh(mesh)
        self.silhouette_fit = _silhouette_fit(silhouette_fit, meta)
        self._trained_on = _training_view(meta)
        self._depths = _training_depths(meta)
        self._warned: set[tuple] = set()
        self._object_sizes = _object_sizes(meta)
        self._scans = _Scans()  # shared with for_object's estimators: one scan per frame

    def _limit(self, max_distance: Any, meta: dict[str, Any]) -> float | None:
        """The distance vote's limit: given, else tuned (``meta["vote"]``), else trained."""
        if self.field != "distance":
            if max_distance not in (_FROM_MODEL, None):
                raise ValueError("max_distance: only a distance network's vote takes a limit")
            return None
        if max_distance is _FROM_MODEL:
            config = meta.get("config") or {}
            max_distance = (meta.get("vote") or {}).get("max_distance", config.get("max_distance"))
        if max_distance is None:
            return None
        if isinstance(max_distance, bool) or not (
            isinstance(max_distance, (int, float, np.number)) and float(max_distance) > 0
        ):
            raise ValueError(f"max_distance: expected > 0 pixels or None, got {max_distance!r}")
        return float(max_distance)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, *, device: str = "cpu", **kw: Any):
        """Load a training checkpoint, a compact weights file (:mod:`kdfvote.weights`; both
        need torch) or an exported ``.onnx`` model (:meth:`from_onnx`, no torch)."""
        if os.fspath(path).endswith(".onnx"):
            return cls.from_onnx(path, **kw)
        if not _installed("torch"):
            raise ImportError(
                f"path: {os.fspath(path)} is a torch checkpoint and torch is not installed: "
                "pip install 'kdfvote[torch]', or run an exported model "
                "(kdfvote export CKPT --onnx OUT.onnx) with the [onnx] extra"
            )
        from .model import load_model

        return cls(load_model(path, map_location=device), **kw)

    @classmethod
    def pretrained(cls, name: str = "swab", **kw: Any) -> PoseEstimator:
        """A model shipped with the package (no download): ``"swab"`` (the toy set's swab stick),
        ``"swab-direction"`` (its direction-field twin) or ``"lmo"`` (the eight LM-O objects).

        Each ships as a weights file and its ONNX export, the same numbers: with torch
        installed the estimator holds the torch network (:attr:`model`) and, at
        ``runtime="auto"``, runs the shipped ONNX file through onnxruntime where that is
        installed; without torch (the ``[onnx]`` extra) it runs the ONNX file. See
        :data:`kdfvote.weights.PRETRAINED` for what each was trained on and how well.
        """
        from .weights import pretrained_path

        runtime = kw.get("runtime", "auto")
        if runtime == "onnxruntime" or (runtime == "auto" and not _installed("torch")):
            kw.pop("device", None)
            return cls.from_onnx(pretrained_path(name, "onnx"), **kw)
        est = cls.from_checkpoint(pretrained_path(name), **kw)
        try:
            est._onnx_file = pretrained_path(name, "onnx")
        except ValueError:  # a tree without the export: the model is exported when it runs
            pass
        return est

    def for_object(self, obj_id: int) -> PoseEstimator:
        """This estimator for another object of the same network (a network of several
        objects): the same settings and the same loaded network, that object's fields, mask
        and keypoints."""
        from .prediction import object_index

        other = copy.copy(self)
        other._object = object_index(list(getattr(self.model, "obj_ids", None) or [0]), obj_id)
        other.obj_id = obj_id
        meta = getattr(self.model, "checkpoint_meta", None) or {}
        other.keypoints_3d = _model_keypoints(None, meta, other._object)
        other.solver = solver_for(other.keypoints_3d)
        other.mesh = None  # another object: not this one's mesh (with_mesh gives it its own)
        other._warned = set()
        return other

    @classmethod
    def from_onnx(cls, path: str | os.PathLike, *, providers=None, num_threads=None, **kw: Any):
        """An estimator that runs a model exported with ``kdfvote export --onnx`` through
        onnxruntime (the ``[onnx]`` extra, no torch); the vote and PnP are the same as with
        torch. ``num_threads`` is both onnxruntime's and the vote's (default: theirs)."""
        from .export import OnnxKDFNet

        if kw.get("runtime", "auto") == "torch":
            raise ValueError("runtime: an ONNX model runs with onnxruntime, not 'torch'")
        net = OnnxKDFNet(path, providers=providers, num_threads=num_threads)
        return cls(net, num_threads=num_threads, **kw)

    def _check_view(self, image: np.ndarray, K: np.ndarray, roi: Any) -> None:
        """Warn (once per size and camera) when the image or K is far from the training views."""
        size, K_train = self._trained_on
        if roi is not None or self.input_size is not None:
            size = None  # the network sees a crop: the image's own size does not matter
        key = (image.shape[:2], tuple(np.round(K.ravel(), 3)), roi is None)
        if key in self._warned:
            return
        self._warned.add(key)
        shape = (int(image.shape[0]), int(image.shape[1]))
        s = 1.0 if self.input_size is not None else self._scale_to_training(K)
        # with rescale the network sees the view at the training camera's focal length
        view = _scaled(shape, s) if s != 1.0 else shape
        why = unlike_training(view, np.diag([s, s, 1.0]) @ K, size, K_train)
        if why and s != 1.0:  # say how that view came from the image the caller gave
            f = float(np.sqrt(abs(K[0, 0] * K[1, 1])))
            why[0] = (
                f"K's focal length is {f:.0f} px, so the image was resized by {s:.2f}: {why[0]}"
            )
        if why:
            warnings.warn(
                "image: unlike the network's training views (" + "; ".join(why) + "): its pose "
                "may be wrong; check Pose.confidence, or crop / rescale the image and K",
                UnlikeTrainingWarning,
                stacklevel=4,
            )

    # ------------------------------------------------------------------- finding the object
    def find_all(self, image: np.ndarray, K: np.ndarray) -> dict[int, Any]:
        """Every object of this estimator's network found in the whole ``image`` (H, W, 3
        uint8 RGB) seen with ``K``, by scanning it with windows of the sides the training
        showed the objects at (:func:`kdfvote.locate.find_objects`): ``{obj_id:
        kdfvote.locate.Found}``. A network trained on object crops only. The last few frames'
        scans are kept, shared with :meth:`for_object`'s estimators, so posing each object of
        a frame scans it once."""
        from ._checks import check_intrinsics
        from .locate import find_objects

        if self.input_size is None:
            raise ValueError(
                "image: finding objects needs a network trained on object crops; this one sees "
                "whole images (crop='window')"
            )
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image: expected (H, W, 3) uint8 RGB, got {img.dtype} {img.shape}")
        K = check_intrinsics(K, "K")
        key = self._scans.key(img, K)
        hit = self._scans.get(key)
        if hit is not None:
            return hit
        sides = self.window_sides((img.shape[1], img.shape[0]), K)
        found = find_objects(self.network, img, sides, self.input_size, bf16=self.bf16)
        self._scans.put(key, found)
        return found

    def window_sides(self, image_size: tuple[int, int], K: np.ndarray) -> list[float]:
        """The window sides (px) :meth:`find_all` scans a ``(W, H)`` frame seen with ``K``
        with: :func:`kdfvote.locate.window_sides` for the network's objects (their keypoints'
        extent) at its training distances, where the metadata gives them."""
        from ._checks import check_intrinsics
        from .locate import window_sides

        K = check_intrinsics(K, "K")
        focal = float(np.sqrt(abs(K[0, 0] * K[1, 1])))
        return window_sides(image_size, focal, self._object_sizes, self._depths)

    def find(self, image: np.ndarray, K: np.ndarray) -> Any:
        """This estimator's object found in the whole ``image`` (:meth:`find_all`): a
        :class:`kdfvote.locate.Found` (``.box`` is an ``roi``), or None where it is not seen."""
        ids = list(getattr(self.model, "obj_ids", None) or [0])
        return self.find_all(image, K).get(ids[self._object])

    def _prepare(self, image: np.ndarray, K: np.ndarray, roi) -> dict[str, Any]:
        from ._checks import check_intrinsics

        item: dict[str, Any] = {"image": np.asarray(image), "K": check_intrinsics(K, "K")}
        if item["image"].ndim != 3 or item["image"].shape[2] != 3:
            raise ValueError(f"image: expected (H, W, 3) RGB, got shape {item['image'].shape}")
        h, w = item["image"].shape[:2]
        from .data.augment import warp_item

        if self.input_size is not None:
            if roi is None:  # a crop network sees a crop: find the object's box first
                found = self.find(item["image"], item["K"])
                if found is None:
                    raise ValueError(NOT_FOUND)
                roi = found.box
            self._check_view(item["image"], item["K"], roi)
            return self._crops(item, roi, (self.input_size[1], self.input_size[0]))
        self._check_view(item["image"], item["K"], roi)
        s = self._scale_to_training(item["K"])
        if roi is not None:  # native scale: a window around the box, 30 % larger, mult. of 32
            x, y, bw, bh = (float(v) for v in np.ravel(roi)[:4])
            side = int(np.ceil(max(bw, bh) * s * 1.3 / 32.0) * 32)
            cx, cy = x + bw / 2.0, y + bh / 2.0
            A = np.array(
                [
                    [s, 0.0, np.round((side - 1) / 2.0 - s * cx)],
                    [0.0, s, np.round((side - 1) / 2.0 - s * cy)],
                ]
            )
            return warp_item(item, A, side)
        if s != 1.0:  # the whole image at the training camera's pixel scale
            A = np.array([[s, 0.0, 0.0], [0.0, s, 0.0]])
            return warp_item(item, A, _scaled((w, h), s))
        return item

    def _crops(self, item: dict[str, Any], roi: Any, size: tuple[int, int]) -> dict[str, Any]:
        """The crop around ``roi`` at ``size`` (W, H), 1.3x the box; with :attr:`views`, the
        shifted ones (:data:`VIEW_SHIFTS`) as its ``"views"``."""
        from .data.augment import crop_around

        x, y, bw, bh = (float(v) for v in np.ravel(roi)[:4])
        side = 1.3 * max(bw, bh)

        def crop(dx: float, dy: float) -> dict[str, Any]:
            box = (x + dx * side, y + dy * side, bw, bh)
            return crop_around({**item, "bbox": box}, size, None, scale_range=(1.3, 1.3), jitter=0)

        out = crop(0.0, 0.0)
        if self.views > 1:
            out["views"] = [crop(dx, dy) for dx, dy in VIEW_SHIFTS[: self.views - 1]]
        return out

    def _read(self, pred: Any, index: int, item: dict[str, Any], mask: np.ndarray) -> tuple:
        """The vote on image ``index`` of ``pred`` and, for the silhouette fit (:attr:`mesh`),
        the mask's probabilities it compares with and the other objects' pixels (None: a
        network of one object, or no fit). With the amodal head, the pixels of the object's
        whole silhouette that the mask leaves out are added to those that may hide it
        (something is in front there).
        With the item's extra views, each is the mean of this crop's and theirs in this crop's
        pixels: the keypoints by :func:`kdfvote.voting.fuse.mean_vote`, the probabilities pixel
        by pixel over the views that see the pixel."""
        res = self.vote(pred, mask, index=index)
        views = item.get("views")
        if views:
            from .voting.fuse import mean_vote

            more = self.network.predict_fields(
                np.stack([v["image"] for v in views]), **self._net_kwargs()
            )
            results = [res]
            for j, view in enumerate(views):
                m = more.mask[j] > self.mask_threshold
                if m.any():
                    results.append(
                        _in_crop(self.vote(more, m, index=j), view["crop"], item["crop"])
                    )
            res = mean_vote(results)
        if self.mesh is None:  # no silhouette fit: nothing compares with the masks
            return res, mask, None
        others, amodal = getattr(pred, "others", None), getattr(pred, "amodal", None)
        whole = None
        if not views:
            fit_prob = np.asarray(pred.mask[index], dtype=np.float64)
            others = None if others is None else np.asarray(others[index]) > 0.5
            if amodal is not None:
                whole = amodal[index] > self.mask_threshold
        else:
            crops = [v["crop"] for v in views]
            fit_prob = _mean_in_crop(pred.mask[index], more.mask, crops, item["crop"])
            if not (fit_prob > self.mask_threshold).any():  # a sliver the others do not see
                fit_prob = np.asarray(pred.mask[index], dtype=np.float64)
            if others is not None:
                others = _mean_in_crop(others[index], more.others, crops, item["crop"]) > 0.5
            if amodal is not None:
                whole = _mean_in_crop(amodal[index], more.amodal, crops, item["crop"])
                whole = whole > self.mask_threshold
        if whole is not None:  # where the object is but is not seen: something is in front
            hidden = whole & ~(fit_prob > self.mask_threshold)
            others = hidden if others is None else others | hidden
        # the probabilities, not their threshold: the fit weighs each pixel by them and reads
        # the outline between pixels (kdfvote.silhouette)
        return res, np.clip(fit_prob, 0.0, 1.0), others

    def _scale_to_training(self, K: np.ndarray) -> float:
        """The factor that brings ``K``'s focal length to the training camera's (``rescale``),
        1.0 where it is within 2 %, unknown, or ``rescale`` is off."""
        K_train = self._trained_on[1]
        if not self.rescale or K_train is None:
            return 1.0
        s = float(np.sqrt(K_train[0, 0] * K_train[1, 1] / abs(K[0, 0] * K[1, 1])))
        return 1.0 if abs(s - 1.0) <= 0.02 else s

    def predict(self, image: np.ndarray, K: np.ndarray, *, roi=None) -> tuple[Any, dict]:
        """The network's fields for ``image`` and the (possibly cropped) item they are in."""
        item = self._prepare(image, K, roi)
        return self.network.predict_fields(item["image"], **self._net_kwargs()), item

    @property
    def network(self) -> Any:
        """What runs the forward pass: :attr:`model` itself, or (``runtime``) its onnxruntime
        export, made from the model as it is at the first prediction (a shipped model: its
        shipped ONNX file, the same numbers)."""
        if self._runner is None:
            self._runner = self._choose_runner()
        return self._runner

    def _choose_runner(self) -> Any:
        if _is_onnx(self.model):
            return self.model
        if self.runtime == "torch" or (self.runtime == "auto" and not self._onnx_suits()):
            return self.model
        try:
            from .export import OnnxKDFNet, onnx_bytes

            if self._onnx_file is not None:
                return OnnxKDFNet(self._onnx_file)
            return OnnxKDFNet(onnx_bytes(self.model))
        except ImportError as e:
            if self.runtime == "onnxruntime":
                raise ImportError(
                    "runtime='onnxruntime' needs onnx and onnxruntime: pip install 'kdfvote[onnx]'"
                ) from e
        except Exception as e:  # an export failure: "auto" falls back to torch
            if self.runtime == "onnxruntime":
                raise
            log.warning("onnxruntime export failed (%s); running the network in torch", e)
        return self.model

    def _onnx_suits(self) -> bool:
        """onnxruntime runs the float32 forward ~2x faster than eager torch on the CPU with the
        same fields (``bench/pipeline.py``): use it for a KDFNet on the CPU in float32, where
        onnxruntime (and, to export the model, onnx) are installed."""
        need = ("onnxruntime",) if self._onnx_file is not None else ("onnx", "onnxruntime")
        if self.bf16 or not all(_installed(m) for m in need):
            return False
        from .model import KDFNet

        m = self.model
        plain = (  # a KDFNet as it comes: no subclass or instance overriding its inference
            isinstance(m, KDFNet)
            and type(m).forward is KDFNet.forward
            and type(m).predict_fields is KDFNet.predict_fields
            and "predict_fields" not in vars(m)
        )
        return plain and all(p.device.type == "cpu" for p in m.parameters())

    def _net_kwargs(self) -> dict[str, Any]:
        # only what was set: a stand-in model may take just the images
        kw: dict[str, Any] = {}
        if self.r is not None:
            kw["r"] = self.r
        if self._takes_bf16():
            kw["bf16"] = bool(self.bf16)  # None: float32 (see the class docstring)
        if self._several:
            kw["obj_id"] = self.obj_id
        return kw

    def _takes_bf16(self) -> bool:
        import inspect

        try:
            params = inspect.signature(self.network.predict_fields).parameters
        except (TypeError, ValueError):
            return False
        return "bf16" in params

    def vote(self, pred: Any, mask: np.ndarray, *, index: int = 0) -> Any:
        """Vote the keypoints of image ``index`` of a prediction over ``mask`` (the predicted
        mask, thresholded), with :attr:`vote_kwargs`."""
        if self.field == "direction":
            from .voting.direction import direction_vote

            return direction_vote(pred.directions[index], mask, **self.vote_kwargs)
        return vote(pred.distances[index], mask, **self.vote_kwargs)

    def estimate(self, image: np.ndarray, K: np.ndarray, *, roi=None) -> Pose:
        """Pose of the object in ``image`` (H, W, 3 uint8 RGB) seen with intrinsics ``K``.

        Args:
            roi: (x, y, w, h) box around the object (a detection); see the class docstring for
                what the network sees. Keypoints are voted in that view and returned in the
                original image's pixels; the pose uses the view's intrinsics. None: a network
                trained on object crops finds the box itself (:meth:`find`).

        Raises:
            ValueError: bad input; no object pixel; a crop network that finds no object (give
                ``roi``); a fit that puts keypoints behind the camera.
        """
        pred, item = self.predict(image, K, roi=roi)
        return self.pose_from_prediction(pred, 0, item)

    def pose_from_prediction(self, pred: Any, index: int, item: dict[str, Any]) -> Pose:
        """Vote + pose on image ``index`` of a (batched) prediction, ``item`` the view
        :meth:`predict` returned with it; keypoints back to the original image's pixels.
        ``estimate`` is ``predict`` then this, for callers that also want the fields."""
        mask = pred.mask[index] > self.mask_threshold
        if not mask.any():
            raise ValueError("image: the network found no object pixel (empty mask)")
        res, fit_prob, others = self._read(pred, index, item, mask)
        pose = pose_from_keypoints(
            spread_keypoints(res, self.keypoint_scale),
            item["K"],
            self.keypoints_3d,
            solver=self.solver,
            mask=mask,
            **self.pose_kwargs,
        )
        if self.mesh is not None:
            pose = self._fit_silhouette(pose, item["K"], fit_prob, others)
        self._check_depth(pose)
        if "crop" in item:
            A = np.asarray(item["crop"], dtype=np.float64)
            kp = (pose.keypoints_2d - A[:, 2]) / np.diag(A[:, :2])
            pose = replace(pose, keypoints_2d=kp)
        return pose

    def _fit_silhouette(self, pose: Pose, K: Any, prob: np.ndarray, others: Any) -> Pose:
        """The pose with its depth, or all of it (:attr:`silhouette_fit`), fitted to the mask's
        probabilities ``prob`` (:attr:`mesh`; the soft IoU of :mod:`kdfvote.silhouette`)."""
        from .silhouette import fit_depth, fit_pose

        args = (self.mesh, pose.R, pose.t, K, prob, others)
        if self.silhouette_fit == "pose":
            fit = fit_pose(*args, num_threads=self._threads())
            return replace(pose, R=fit.R, t=fit.t, silhouette_iou=fit.iou)
        depth = fit_depth(*args, num_threads=self._threads())
        return replace(pose, t=pose.t * depth.scale, silhouette_iou=depth.iou)

    def _threads(self) -> int | None:
        return self.vote_kwargs.get("num_threads")

    def with_mesh(self, mesh: Any) -> PoseEstimator:
        """This estimator (the same network and settings) fitting each pose's depth to the
        silhouette of ``mesh`` (see ``mesh`` in the class docstring; None: not at all)."""
        other = copy.copy(self)
        other.mesh = _object_mesh(mesh)
        return other

    def with_silhouette_fit(self, fit: str) -> PoseEstimator:
        """This estimator (the same network and settings) fitting ``fit`` ("depth" or "pose") to
        the silhouette (see ``silhouette_fit`` in the class docstring)."""
        other = copy.copy(self)
        other.silhouette_fit = _silhouette_fit(fit, {})
        return other

    def with_views(self, views: int) -> PoseEstimator:
        """This estimator (the same network and settings) reading ``views`` crops of the object
        (see ``views`` in the class docstring)."""
        other = copy.copy(self)
        other.views = _views(views, {}, self.crop)
        return other

    def _check_depth(self, pose: Pose) -> None:
        """Warn when the pose's depth is more than :data:`DEPTH_FACTOR` off the training
        depths: a hallucinated object in clutter or noise gets a consistent vote and a fit, but
        rarely at a depth the network was trained at. (The shipped swab model's held-out scenes:
        7 of 100 warn, sticks seen nearly end-on, keypoints within 8 px but z up to 3.7x off.)"""
        if self._depths is None:
            return
        lo, hi = self._depths
        z = float(pose.t[2])
        if not lo / DEPTH_FACTOR <= z <= hi * DEPTH_FACTOR:
            trained = f"{lo:.0f}" if lo == hi else f"{lo:.0f}-{hi:.0f}"
            warnings.warn(
                f"pose: the object is at z = {z:.0f}, the network was trained with it at "
                f"{trained} (mm): the pose may be wrong (a false detection, a view unlike the "
                "training scenes, or a long object seen end-on, whose depth is poorly fixed)",
                UnlikeTrainingWarning,
                stacklevel=4,
            )

    __call__ = estimate

    def estimate_many(self, images, Ks, rois=None, *, max_batch: int = 16) -> list:
        """:meth:`estimate` for many (image, K, roi), the network run on batches of crops.

        Args:
            images, Ks: sequences of (H, W, 3) uint8 RGB images and their (3, 3) intrinsics.
            rois: a sequence of (x, y, w, h) boxes or None (no box: see :meth:`estimate`), or None
                for all.
            max_batch: crops per network call at most.

        Returns:
            One entry per input: a :class:`Pose`, or the ``ValueError`` that :meth:`estimate`
            would have raised (no object pixel, too few keypoints, no object found without a
            box): a failure is an entry, not a lost batch. Bad input raises.
        """
        n = len(images)
        if len(Ks) != n or (rois is not None and len(rois) != n):
            raise ValueError(
                f"Ks, rois: expected {n} of each (one per image), got {len(Ks)} "
                f"and {None if rois is None else len(rois)}"
            )
        rois = [None] * n if rois is None else list(rois)
        items: list = [None] * n
        results: list = [None] * n
        for i, (im, K, roi) in enumerate(zip(images, Ks, rois, strict=True)):
            if roi is None and self.input_size is not None:
                found = self.find(im, K)
                if found is None:  # nothing found is this entry's failure, not the batch's
                    results[i] = ValueError(NOT_FOUND)
                    continue
                roi = found.box
            items[i] = self._prepare(im, K, roi)
        by_shape: dict[tuple, list[int]] = {}
        for i, it in enumerate(items):
            if it is not None:
                by_shape.setdefault(it["image"].shape, []).append(i)
        step = max(1, int(max_batch))
        for idx in by_shape.values():
            for b in range(0, len(idx), step):
                chunk = idx[b : b + step]
                pred = self.network.predict_fields(
                    np.stack([items[i]["image"] for i in chunk]), **self._net_kwargs()
                )
                for j, i in enumerate(chunk):
                    try:
                        results[i] = self.pose_from_prediction(pred, j, items[i])
                    except ValueError as e:
                        results[i] = e
        return results


class _Scans:
    """The last few frames' :meth:`PoseEstimator.find_all` results, by the frame's bytes and K."""

    def __init__(self, size: int = 64) -> None:
        self.size = size
        self._items: dict[bytes, dict[int, Any]] = {}

    @staticmethod
    def key(image: np.ndarray, K: np.ndarray) -> bytes:
        import hashlib

        h = hashlib.blake2b(digest_size=16)
        h.update(repr(image.shape).encode())
        h.update(np.ascontiguousarray(image).data)
        h.update(np.ascontiguousarray(K, dtype=np.float64).data)
        return h.digest()

    def get(self, key: bytes) -> dict[int, Any] | None:
        return self._items.get(key)

    def put(self, key: bytes, found: dict[int, Any]) -> None:
        self._items[key] = found
        while len(self._items) > self.size:
            del self._items[next(iter(self._items))]  # the oldest


def _object_sizes(meta: dict[str, Any]) -> list[float] | None:
    """Each object's size (model units): the largest distance between its keypoints (the
    farthest-point keypoints span the surface), for the scan's window sides."""
    kps = (meta.get("object") or {}).get("keypoints_3d")
    if kps is None:
        return None
    a = np.asarray(kps, dtype=np.float64)
    a = a[None] if a.ndim == 2 else a
    if a.ndim != 3 or a.shape[-1] != 3:
        return None
    return [float(np.linalg.norm(k[:, None] - k[None], axis=-1).max()) for k in a]


def _check_mask_threshold(value: Any) -> float:
    if isinstance(value, bool) or not (
        isinstance(value, (int, float, np.number)) and 0 <= value < 1
    ):
        raise ValueError(f"mask_threshold: expected a number in [0, 1), got {value!r}")
    return float(value)


def _installed(module: str) -> bool:
    """Whether ``module`` can be imported (nothing is imported to find out)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken install, or a finder that refuses it
        return False


def _is_onnx(model: Any) -> bool:
    return type(model).__name__ == "OnnxKDFNet" and hasattr(model, "session")


def _model_keypoints(keypoints_3d: Any, meta: dict[str, Any], index: int = 0) -> np.ndarray:
    if keypoints_3d is None:
        keypoints_3d = (meta.get("object") or {}).get("keypoints_3d")
    if keypoints_3d is None:
        raise ValueError("keypoints_3d: not given and not in the model's checkpoint")
    kps = np.asarray(keypoints_3d, dtype=np.float64)
    if kps.ndim == 3:  # a network of several objects: (O, K, 3), this estimator's object's
        kps = kps[index]
    if kps.ndim != 2 or kps.shape[1] != 3 or len(kps) < 3 or not np.all(np.isfinite(kps)):
        raise ValueError(f"keypoints_3d: expected (K, 3) finite values, K >= 3, got {kps.shape}")
    return kps
