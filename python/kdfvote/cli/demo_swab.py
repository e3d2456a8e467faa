"""``kdfvote demo``: the shipped swab network on held-out toy scenes, image -> vote -> pose.

Each scene is rendered fresh (``SwabDataset`` with a seed the training never used), run through
:meth:`kdfvote.pipeline.PoseEstimator.pretrained` ("swab"), and scored against its ground truth:
the keypoint error (voted vs true, px) and the 2D projection error of the swab's mesh between the
estimated and the true pose, both with the canonical roll (the swab's keypoints lie on its axis, so
the roll is not observable; :mod:`kdfvote.geometry.axial`). One PNG per scene, laid out like the
paper's Fig. 5, each panel titled: the image; keypoint 0's ground-truth and predicted distance
field; the voted (dots) vs true (rings) keypoints; the true pose (the mesh's silhouette filled in
magenta) against the estimate (its outline in cyan), with legends.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import is_int

__all__ = ["DEMO_SEED", "run_swab_demo", "scene_errors"]

log = logging.getLogger(__name__)

#: Seed of the demo's scenes: not the training runs' (0) nor the validation split's (2000).
DEMO_SEED = 31337


def scene_errors(
    pose, item: dict[str, Any], mesh_points: np.ndarray, keypoints_3d: np.ndarray
) -> dict[str, float]:
    """Keypoint errors and the roll-invariant 2D projection error of one estimate."""
    from ..evaluation.metrics import proj
    from ..geometry import project
    from ..geometry.axial import canonical_roll

    Rg, tg = canonical_roll(item["R"], item["t"], keypoints_3d)
    Re, te = canonical_roll(pose.R, pose.t, keypoints_3d)
    voted = np.linalg.norm(pose.keypoints_2d - item["keypoints_2d"], axis=1)
    reproj = np.linalg.norm(
        project(keypoints_3d, item["K"], pose.R, pose.t) - item["keypoints_2d"], axis=1
    )
    return {
        "proj_px": float(proj(Re, te, Rg, tg, item["K"], mesh_points)),
        "keypoint_px_median": float(np.median(voted)),
        "keypoint_px_max": float(np.max(voted)),
        "reprojected_keypoint_px_max": float(np.max(reproj)),
    }


def _figure(item, pred, pose, mesh) -> np.ndarray:
    """Five titled panels: the image; keypoint 0's true and predicted field; the voted vs true
    keypoints; the true pose (filled) against the estimate (outlined), with legends."""
    from .. import viz
    from ..kdf import field

    img = item["image"]
    h, w = img.shape[:2]
    gt = field(item["keypoints_2d"][:1], h, w)[0]
    mask = pred.mask[0] > 0.5
    gt_heat = viz.field_heatmap(gt)
    pr_heat = viz.field_heatmap(pred.distances[0][0], mask if mask.any() else None)
    kp = viz.draw_keypoints(img, pose.keypoints_2d, truth=item["keypoints_2d"])
    white = (255, 255, 255)
    kp = viz.draw_legend(kp, [(white, "voted", "dot"), (white, "true", "ring")])
    truth = viz.silhouette(mesh, item["K"], item["R"], item["t"], h, w)
    est = viz.silhouette(mesh, item["K"], pose.R, pose.t, h, w)
    pic = viz.draw_outline(viz.fill_silhouette(img, truth), est, rgb=viz.ESTIMATE, thickness=1)
    pic = viz.draw_legend(pic, [(viz.TRUTH, "true pose"), (viz.ESTIMATE, "estimate", "outline")])
    panels = [
        (img, "image"),
        (gt_heat, "true field, keypoint 0"),
        (pr_heat, "predicted field"),
        (kp, "votes: keypoints"),
        (pic, "pose"),
    ]
    return viz.grid([viz.titled(p, title) for p, title in panels], cols=5)


def run_swab_demo(
    n: int = 4,
    *,
    seed: int = DEMO_SEED,
    out: str | Path | None = "kdfvote-demo",
    estimator=None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the demo on ``n`` scenes: per-scene and mean errors; PNGs written to ``out``.

    Args:
        n: scenes (>= 1). seed: their seed.
        out: folder for ``scene_<i>.png`` (created); None writes no pictures.
        estimator: a :class:`kdfvote.pipeline.PoseEstimator` (default: the shipped swab model).
        progress: a tqdm bar over the scenes.

    Returns:
        ``{"scenes": [per-scene errors], "mean": {...}, "pictures": [paths], "report": text}``;
        ``report`` is the table ``kdfvote demo`` prints (one row per scene, the mean, the
        pictures written).
    """
    import time

    from tqdm.auto import tqdm

    from .. import viz
    from ..data.toy import SwabDataset
    from ..pipeline import PoseEstimator

    if not is_int(n) or n < 1:
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    est = PoseEstimator.pretrained("swab") if estimator is None else estimator
    if hasattr(est, "network"):
        est.network  # noqa: B018 - build the runtime (e.g. the ONNX export) before the timings
    ds = SwabDataset(int(n), seed=seed, size=256)
    folder = None if out is None else Path(out)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    scenes: list[dict[str, Any]] = []
    pictures: list[Any] = []
    lines = [
        f"{len(ds)} held-out swab scenes (seed {seed}, 256 x 256), image -> network -> vote "
        f"-> {est.solver} pose:",
        f"{'scene':>5} {'2D proj px':>11} {'kp median px':>13} {'kp max px':>10} {'ms':>6}",
    ]
    for i, item in enumerate(
        # no bar where stderr is not a terminal (a log file, a pipe): no bar text lands
        # among the report's lines there
        tqdm(ds, total=len(ds), desc="demo", disable=None if progress else True, leave=False)
    ):
        t0 = time.perf_counter()
        try:
            pred, view = est.predict(item["image"], item["K"])
            pose = est.pose_from_prediction(pred, 0, view)
        except ValueError as e:
            lines.append(f"{i:>5} no pose: {e}")
            scenes.append({"error": str(e)})
            continue
        ms = 1e3 * (time.perf_counter() - t0)
        err = scene_errors(pose, item, ds.mesh.vertices, ds.keypoints_3d)
        err["ms"] = ms
        scenes.append(err)
        lines.append(
            f"{i:>5} {err['proj_px']:11.2f} {err['keypoint_px_median']:13.2f} "
            f"{err['keypoint_px_max']:10.2f} {ms:6.0f}"
        )
        log.debug("demo scene %d: 2D projection %.2f px", i, err["proj_px"])
        if folder is not None:
            path = viz.save_png(
                folder / f"scene_{i}.png",
                _figure(item, pred, pose, ds.mesh),
            )
            pictures.append(str(path))
    ok = [s for s in scenes if "error" not in s]
    mean = {k: float(np.mean([s[k] for s in ok])) for k in ok[0]} if ok else {}
    if ok:
        lines.append(
            f" mean {mean['proj_px']:11.2f} {mean['keypoint_px_median']:13.2f} "
            f"{mean['keypoint_px_max']:10.2f} {mean['ms']:6.0f}   ({len(ok)}/{len(scenes)} "
            "scenes with a pose)"
        )
    if pictures:
        lines.append(
            f"wrote {len(pictures)} pictures to {folder}/ (image | keypoint 0: true field | "
            "predicted field | keypoints voted (dots) vs true (rings) | pose true (magenta "
            "fill) vs estimated (cyan outline))"
        )
    return {"scenes": scenes, "mean": mean, "pictures": pictures, "report": "\n".join(lines)}
