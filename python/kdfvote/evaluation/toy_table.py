"""The paper's Table I (``tab:toy``): distance vs direction voting on the swab-stick toy set.

Every number goes through the package's own chain: fields -> vote (:func:`kdfvote.vote` or
:func:`kdfvote.voting.direction.direction_vote`) -> axis pose
(:func:`kdfvote.geometry.axial.solve_axis_pose`, the swab's four keypoints are collinear) -> 2D
projection error on the swab mesh against the ground-truth pose, both with the canonical roll
(:func:`kdfvote.geometry.axial.canonical_roll`), so the unobservable roll about the axis does not
count. A scene counts as correct at ``p`` px when the mean distance between the mesh's vertices
projected with the two poses is below ``p``.

Voters are the ground-truth mask, or the mask with small discs removed around the projected
keypoints (``mask_occluded``), for both methods, as in the paper.

Fields:

- ``"noisy"``: analytic ground-truth fields of both kinds under one noise model that moves circles
  and lines by the same amount. Each pixel's keypoint evidence is displaced by ``n ~ N(0, sigma)``
  px: a distance becomes ``D + n`` (its circle moves by n), a direction is turned by
  ``atan(n / D)`` (its line passes n px from the keypoint). A fraction ``outliers`` of the pixels
  holds garbage instead: a uniform distance in [0, 2 * image size), a uniform direction.
  The displacement's scale is ``sigma + sigma_rel * D`` (default 0.25 px + 1 % of D): a network
  regressing log-distances (KDFNet) or angles (PVNet) errs in proportion to the distance.
- ``"trained"``: the fields of two trained networks, a distance and a direction checkpoint.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .._checks import _check_int, _points
from ..voting import defaults as vote_defaults

if TYPE_CHECKING:
    from ..voting._inputs import Refinement

__all__ = ["PAPER", "ToySettings", "format_table", "noisy_fields", "toy_table"]

log = logging.getLogger(__name__)

#: The paper's Table I, 2D projection accuracy at 1 px (%).
PAPER = {
    "distance": {"mask": 95.5, "occluded": 95.6},
    "direction": {"mask": 93.2, "occluded": 75.1},
}

THRESHOLDS = (1.0, 2.0, 5.0)

#: The table's columns: the distance vote, the direction vote at two inlier cosines.
METHODS = ("distance", "direction", "direction_tight")

#: The paper's inlier threshold of the distance vote (px).
PAPER_THRESHOLD = vote_defaults.THRESHOLD


@dataclass
class ToySettings:
    """What :func:`toy_table` measures with (stored in its JSON).

    Attributes:
        fields: "noisy" (analytic fields + noise) or "trained" (checkpoints).
        n: number of validation scenes (``SwabDataset.split("val")``, or ``seed``).
        seed: scenes' seed (None: the validation split's).
        size: scene side in pixels.
        sigma, sigma_rel: the "noisy" fields' displacement scale ``sigma + sigma_rel * D`` px.
        outliers: fraction of garbage pixels.
        cos_threshold: the direction vote's inlier cosine (PVNet's default 0.99).
        tight_cos_threshold: a tighter one, reported beside it (the gap depends on it).
        n_voters, n_triplets: the distance vote's settings (the paper's).
        threshold: the distance vote's inlier threshold; None: the paper's 0.4 px for "noisy",
            for "trained" the one tuned for the network on its val split (its ``meta["vote"]``,
            what ``PoseEstimator`` uses), else 0.4.
        refine: refine both votes' winners: least squares over their inliers, and for trained
            distance fields on log-distance residuals (``refine="log"``, what ``PoseEstimator``
            does: the network regresses ln D).
        max_distance: the distance vote's limit (None: every mask pixel votes); "trained" takes
            the network's when this is None (tuned, else the training limit).
        weighted: weight the axis pose by the votes' keypoint covariances (``PoseEstimator``'s
            default; needs ``refine``).
        onto_axis: move the voted keypoints onto the voters' mask axis before the axis pose
            (``pose_from_keypoints(onto_axis=)``, ``PoseEstimator``'s default); False: the
            voted keypoints as they are.
        distance_ckpt, direction_ckpt: the networks of "trained": checkpoint or weights files,
            or shipped names (``"swab"``, ``"swab-direction"``).
        vote_seed: the votes' seed.
    """

    fields: str = "noisy"
    n: int = 200
    seed: int | None = None
    size: int = 256
    sigma: float = 0.25
    sigma_rel: float = 0.01
    outliers: float = 0.1
    cos_threshold: float = vote_defaults.COS_THRESHOLD
    tight_cos_threshold: float = 0.999
    n_voters: int = vote_defaults.N_VOTERS
    n_triplets: int = vote_defaults.N_TRIPLETS
    threshold: float | None = None
    max_distance: float | None = None
    refine: bool = True
    weighted: bool = True
    onto_axis: bool = True
    distance_ckpt: str | None = None
    direction_ckpt: str | None = None
    vote_seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def noisy_fields(
    keypoints: np.ndarray,
    height: int,
    width: int,
    rng: np.random.Generator,
    *,
    sigma: float,
    outliers: float,
    sigma_rel: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Distance (K, H, W) and direction (K, 2, H, W) fields under one noise model.

    See the module docstring: each pixel's evidence is displaced by the same ``n ~ N(0, sigma)``
    px in both representations, and the same pixels are outliers in both.
    """
    if not (sigma >= 0 and np.isfinite(sigma)):
        raise ValueError(f"sigma: expected a finite number >= 0, got {sigma!r}")
    if not (sigma_rel >= 0 and np.isfinite(sigma_rel)):
        raise ValueError(f"sigma_rel: expected a finite number >= 0, got {sigma_rel!r}")
    if not 0 <= outliers < 1:
        raise ValueError(f"outliers: expected a fraction in [0, 1), got {outliers!r}")
    height = _check_int("height", height, 1)
    width = _check_int("width", width, 1)
    kp = _points(keypoints, "keypoints", 2)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    dx = kp[:, 0, None, None] - xs[None]
    dy = kp[:, 1, None, None] - ys[None]
    d = np.hypot(dx, dy)
    n = rng.normal(0.0, 1.0, d.shape) * (sigma + sigma_rel * d)
    dist = np.abs(d + n)
    ang = np.arctan2(dy, dx) + np.arctan2(n, np.maximum(d, 1e-9))
    bad = rng.random(d.shape) < outliers
    dist[bad] = rng.uniform(0, 2 * max(height, width), int(bad.sum()))
    ang[bad] = rng.uniform(-np.pi, np.pi, int(bad.sum()))
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return dist.astype(np.float32), dirs.astype(np.float32)


def _proj_error(R, t, item, pts, kps3) -> float:
    from ..geometry.axial import canonical_roll
    from .metrics import proj

    Rg, tg = canonical_roll(item["R"], item["t"], kps3)
    Re, te = canonical_roll(R, t, kps3)
    return float(proj(Re, te, Rg, tg, item["K"], pts))


@dataclass(frozen=True)
class _VoteSetup:
    """The votes' settings as run: the settings resolved against the trained networks."""

    threshold: float
    max_distance: float | None
    distance_refine: bool | Refinement
    weighted: bool
    onto_axis: bool


def _pose_error(res, item, pts, kps3, setup: _VoteSetup, mask) -> float:
    from ..pipeline import pose_from_keypoints

    try:
        pose = pose_from_keypoints(
            res,
            item["K"],
            kps3,
            weighted=setup.weighted,
            solver="axis",
            mask=mask,
            onto_axis=setup.onto_axis,
        )
    except ValueError:  # too few keypoints found: a miss
        return float("inf")
    return _proj_error(pose.R, pose.t, item, pts, kps3)


def _check_settings(s: ToySettings) -> None:
    if s.fields not in ("noisy", "trained"):
        raise ValueError(f"fields: expected 'noisy' or 'trained', got {s.fields!r}")
    _check_int("n", s.n, 1)
    _check_int("size", s.size, 16)
    _check_int("n_voters", s.n_voters, 3)
    _check_int("n_triplets", s.n_triplets, 1)
    _check_int("vote_seed", s.vote_seed, 0)
    if s.seed is not None:
        _check_int("seed", s.seed, 0)


def _networks(s: ToySettings) -> dict[str, Any]:
    """The distance and direction networks of ``fields="trained"`` (none for "noisy")."""
    if s.fields != "trained":
        return {}
    from ..model import load_model
    from ..weights import pretrained_path, shipped_name

    nets: dict[str, Any] = {}
    for kind, path in (("distance", s.distance_ckpt), ("direction", s.direction_ckpt)):
        if path is None:
            raise ValueError(f"{kind}_ckpt: --fields trained needs a {kind} checkpoint")
        name = shipped_name(path)
        nets[kind] = load_model(path if name is None else pretrained_path(name))
        if getattr(nets[kind], "field", "distance") != kind:
            raise ValueError(f"{kind}_ckpt: {path} holds a {nets[kind].field} network")
    return nets


def _vote_setup(s: ToySettings, nets: Mapping[str, Any]) -> _VoteSetup:
    """The distance vote's limit and threshold (the trained network's own, as
    ``PoseEstimator`` takes them, where not given), refinement and pose weighting."""
    max_distance, threshold = s.max_distance, s.threshold
    if "distance" in nets:
        meta = nets["distance"].checkpoint_meta
        tuned = meta.get("vote") or {}
        if max_distance is None:
            max_distance = tuned.get("max_distance", (meta.get("config") or {}).get("max_distance"))
        if threshold is None:
            threshold = tuned.get("threshold")
    refine: bool | Refinement = False
    if s.refine:
        refine = "log" if s.fields == "trained" else "distance"
    return _VoteSetup(
        threshold=PAPER_THRESHOLD if threshold is None else float(threshold),
        max_distance=max_distance,
        distance_refine=refine,
        weighted=s.weighted and s.refine,
        onto_axis=s.onto_axis,
    )


def _scene_fields(item, s: ToySettings, nets, rng) -> tuple[np.ndarray, np.ndarray]:
    """One scene's distance (K, H, W) and direction (K, 2, H, W) fields."""
    if s.fields == "noisy":
        h, w = item["mask"].shape
        return noisy_fields(
            item["keypoints_2d"],
            h,
            w,
            rng,
            sigma=s.sigma,
            sigma_rel=s.sigma_rel,
            outliers=s.outliers,
        )
    dist = nets["distance"].predict_fields(item["image"]).distances[0]
    dirs = nets["direction"].predict_fields(item["image"]).directions[0]
    return dist, dirs


def _scene_errors(item, dist, dirs, voters, s: ToySettings, setup: _VoteSetup, ds) -> dict:
    """The three methods' roll-invariant projection errors (px) of one scene over ``voters``
    (inf where no pose came out)."""
    from ..voting import vote
    from ..voting.direction import direction_vote

    pts, kps3 = ds.mesh.vertices, ds.keypoints_3d
    if not voters.any():
        return {m: float("inf") for m in METHODS}
    res = vote(
        dist,
        voters,
        n_voters=s.n_voters,
        n_triplets=s.n_triplets,
        threshold=setup.threshold,
        max_distance=setup.max_distance,
        seed=s.vote_seed,
        refine=setup.distance_refine,
    )
    out = {"distance": _pose_error(res, item, pts, kps3, setup, voters)}
    for m, cos in (("direction", s.cos_threshold), ("direction_tight", s.tight_cos_threshold)):
        res = direction_vote(
            dirs,
            voters,
            n_voters=s.n_voters,
            n_hypotheses=s.n_triplets * 3,
            cos_threshold=cos,
            seed=s.vote_seed,
            refine=s.refine,
        )
        out[m] = _pose_error(res, item, pts, kps3, setup, voters)
    return out


def _summary(errors: dict, s: ToySettings, setup: _VoteSetup) -> dict[str, Any]:
    """Accuracies at 1, 2 and 5 px, median errors, the paper's numbers and the settings."""
    at_px: dict[str, Any] = {}
    for p in THRESHOLDS:
        at_px[f"{p:g}"] = {
            m: {c: float(np.mean(np.asarray(v) < p)) for c, v in cols.items()}
            for m, cols in errors.items()
        }
    out: dict[str, Any] = dict(at_px["1"])
    out["at_px"] = at_px
    out["median_px"] = {
        m: {c: float(np.median(v)) for c, v in cols.items()} for m, cols in errors.items()
    }
    out["paper"] = PAPER
    settings_d = asdict(s)
    settings_d["max_distance"] = setup.max_distance
    settings_d["threshold"] = setup.threshold
    settings_d["n_hypotheses_direction"] = s.n_triplets * 3
    settings_d["distance_refine"] = setup.distance_refine
    out["settings"] = settings_d
    return out


def toy_table(settings: ToySettings, *, progress: bool = True) -> dict[str, Any]:
    """Measure the table; returns the JSON-ready dict (see :func:`format_table`).

    Steps: check the settings; load the networks ("trained"); resolve the votes' settings; per
    validation scene, its fields, then for each voter set (the mask, the occluded mask) the
    three methods' errors; the summary.

    Returns:
        ``{"distance": {"mask": a, "occluded": b}, "direction": {...}, "direction_tight": {...},
        "at_px": {"1": {...}, "2": {...}, "5": {...}}, "median_px": {...}, "paper": PAPER,
        "settings": {...}}``; accuracies are fractions in [0, 1].
    """
    from tqdm.auto import tqdm

    from ..data.toy import SwabDataset

    s = settings
    _check_settings(s)
    nets = _networks(s)
    setup = _vote_setup(s, nets)
    ds = (
        SwabDataset.split("val", s.n, size=s.size)
        if s.seed is None
        else SwabDataset(s.n, seed=s.seed, size=s.size)
    )
    errors: dict[str, dict[str, list[float]]] = {m: {"mask": [], "occluded": []} for m in METHODS}
    rng = np.random.default_rng(np.random.SeedSequence([s.vote_seed, 7]))
    for item in tqdm(ds, total=len(ds), desc="toy-table", disable=not progress):
        dist, dirs = _scene_fields(item, s, nets, rng)
        for column, key in (("mask", "mask"), ("occluded", "mask_occluded")):
            for m, e in _scene_errors(item, dist, dirs, item[key], s, setup, ds).items():
                errors[m][column].append(e)
    return _summary(errors, s, setup)


def format_table(result: dict[str, Any]) -> str:
    """The result as a Markdown table beside the paper's numbers (%)."""
    s = result["settings"]
    rows = [
        "| voters | distance (ours) | direction, cos > "
        f"{s['cos_threshold']:g} | direction, cos > {s['tight_cos_threshold']:g} "
        "| paper: KDFNet | paper: PVNet |",
        "|---|---|---|---|---|---|",
    ]
    names = {"mask": "GT mask", "occluded": "GT mask + keypoint occlusions"}
    for col, name in names.items():
        cells = [
            f"{100 * result[m][col]:.1f}" for m in ("distance", "direction", "direction_tight")
        ]
        rows.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {PAPER['distance'][col]:.1f} | {PAPER['direction'][col]:.1f} |"
        )
    what = (
        f"noisy analytic fields (noise {s['sigma']:g} px + {100 * s['sigma_rel']:g} % of D, "
        f"{100 * s['outliers']:g} % outliers)"
        if s["fields"] == "noisy"
        else "trained networks"
    )
    if not s.get("onto_axis", True):
        what += ", voted keypoints (no onto_axis)"
    lines = [
        f"2D projection accuracy at 1 px, {s['n']} swab scenes of {s['size']} px, {what}:",
        "",
        *rows,
        "",
        "At 2 px / 5 px: "
        + "; ".join(
            f"{m} {100 * result['at_px'][p][m]['mask']:.1f} / "
            f"{100 * result['at_px'][p][m]['occluded']:.1f} @{p} px"
            for p in ("2", "5")
            for m in ("distance", "direction")
        ),
    ]
    return "\n".join(lines)


def dumps(result: dict[str, Any]) -> str:
    return json.dumps(result, indent=2, default=float)
