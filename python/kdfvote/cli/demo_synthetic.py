"""The end-to-end demo: a synthetic scene with a known pose goes render -> field -> vote -> PnP.

No trained network is needed: the fields are the ground truth corrupted the way a network's are
(Gaussian noise on every pixel, a fraction of wild outliers), so the demo shows what the vote and
PnP recover from imperfect fields. :func:`run_demo` returns the keypoint and pose errors (and the
report ``kdfvote demo --fields synthetic`` prints) and writes a PNG; the end-to-end test runs the
same scene.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: LM-O's camera (BOP), 640 x 480.
LMO_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Scene:
    """A rendered object with its pose, keypoints and (corrupted) distance fields."""

    image: np.ndarray  # (H, W, 3) uint8
    mask: np.ndarray  # (H, W) bool
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    points: np.ndarray  # (V, 3) model points (mm)
    keypoints_3d: np.ndarray  # (Kp, 3)
    keypoints_2d: np.ndarray  # (Kp, 2) projected
    distances: np.ndarray  # (Kp, H, W) float32 corrupted fields
    diameter: float


def demo_object():
    """A coloured, subdivided block with a wedge on top (no symmetry), in mm."""
    import trimesh

    base = trimesh.creation.box(extents=(90.0, 60.0, 40.0))
    wedge = trimesh.creation.box(extents=(40.0, 60.0, 30.0))
    # Sunk 1 mm into the base: coplanar faces would z-fight.
    wedge.apply_translation((-25.0, 0.0, 34.0))
    mesh = trimesh.util.concatenate([base, wedge])
    for _ in range(3):
        mesh = mesh.subdivide()
    v = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = v.min(0), v.max(0)
    colors = (0.25 + 0.7 * (v - lo) / (hi - lo)).astype(np.float32)
    from ..data.mesh import Mesh

    return Mesh(v, np.asarray(mesh.faces), colors)


def make_scene(seed: int = 0, *, sigma: float = 1.0, outliers: float = 0.1) -> Scene:
    """Render the demo object in a random pose and corrupt its ground-truth fields."""
    from ..data.render import render
    from ..geometry import random_rotation
    from ..kdf import field
    from ..keypoints import pvnet_keypoints

    rng = np.random.default_rng(seed)
    mesh = demo_object()
    R = random_rotation(rng)
    t = np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(450, 650)])
    out = render(mesh, (R, t), LMO_K, 640, 480, light=(0.3, -0.4, -1.0))
    kps3 = pvnet_keypoints(mesh.vertices)
    cam = kps3 @ R.T + t
    uv = cam @ LMO_K.T
    kps2 = uv[:, :2] / uv[:, 2:]
    clean = np.asarray(field(kps2, 480, 640), dtype=np.float32)
    noisy = clean + rng.normal(0, sigma, clean.shape).astype(np.float32)
    bad = rng.random(clean.shape) < outliers
    noisy[bad] = rng.uniform(0, clean.max(), int(bad.sum()))
    ext = mesh.vertices.max(0) - mesh.vertices.min(0)
    return Scene(
        out.rgb,
        out.mask(0),
        LMO_K,
        R,
        t,
        mesh.vertices,
        kps3,
        kps2,
        np.abs(noisy).astype(np.float32),
        float(np.linalg.norm(ext)),
    )


def run_demo(
    seed: int = 0,
    sigma: float = 1.0,
    outliers: float = 0.1,
    out: str | Path | None = "kdfvote-demo.png",
) -> dict:
    """Run the demo and write the picture; returns the numbers and the printed report.

    Returns:
        ``keypoint_error_median_px``, ``add_mm``, ``proj_px``, ``re_deg``, ``te_mm``,
        ``diameter_mm``, ``seconds`` (vote + PnP), and ``report``: the text ``kdfvote demo
        --fields synthetic`` prints (the scene, a table of true vs voted keypoints, the pose's
        errors, the picture written).
    """
    from .. import viz
    from ..evaluation import metrics
    from ..pipeline import pose_from_fields

    s = make_scene(seed, sigma=sigma, outliers=outliers)
    lines = [
        f"scene: 640x480 render of a {s.diameter:.0f} mm object at {s.t[2]:.0f} mm, "
        f"{int(s.mask.sum())} object pixels; {len(s.keypoints_3d)} keypoints (8 FPS + centre); "
        f"fields with {sigma} px noise and {outliers:.0%} outliers"
    ]
    t0 = time.perf_counter()
    pose = pose_from_fields(s.distances, s.mask, s.K, s.keypoints_3d, weighted=True, seed=seed)
    dt = time.perf_counter() - t0
    err = np.linalg.norm(pose.keypoints_2d - s.keypoints_2d, axis=1)
    lines.append(
        f"{'k':>3} {'true x':>8} {'true y':>8} {'voted x':>8} {'voted y':>8} {'err px':>7} "
        f"{'support':>8}"
    )
    for k in range(len(err)):
        tx, ty = s.keypoints_2d[k]
        vx, vy = pose.keypoints_2d[k]
        lines.append(
            f"{k:>3} {tx:8.2f} {ty:8.2f} {vx:8.2f} {vy:8.2f} {err[k]:7.3f} "
            f"{pose.inlier_ratio[k]:8.1%}"
        )
    res: dict[str, Any] = {
        "keypoint_error_median_px": float(np.median(err)),
        "add_mm": float(metrics.add(pose.R, pose.t, s.R, s.t, s.points)),
        "proj_px": float(metrics.proj(pose.R, pose.t, s.R, s.t, s.K, s.points)),
        "re_deg": float(metrics.re(pose.R, s.R)),
        "te_mm": float(metrics.te(pose.t, s.t)),
        "diameter_mm": s.diameter,
        "seconds": dt,
    }
    ok = res["add_mm"] < 0.1 * s.diameter
    lines.append(
        f"pose: ADD {res['add_mm']:.2f} mm ({res['add_mm'] / s.diameter:.1%} of the diameter: "
        f"{'correct' if ok else 'wrong'} at 10 %), 2D projection {res['proj_px']:.2f} px, "
        f"rotation {res['re_deg']:.2f} deg, translation {res['te_mm']:.2f} mm"
    )
    lines.append(f"vote + PnP took {1e3 * dt:.0f} ms")
    if out is not None:
        path = viz.save_png(out, _picture(s, pose))
        lines.append(
            f"wrote {path} (left: true pose filled magenta, estimate outlined cyan, keypoints "
            f"voted vs true; "
            f"right: keypoint 0's field with its iso-distance rings)"
        )
    log.debug("demo scene %d: ADD %.2f mm", seed, res["add_mm"])
    res["report"] = "\n".join(lines)
    return res


def _picture(s: Scene, pose, size: int = 360) -> np.ndarray:
    """Two titled panels zoomed on the object: the render with the true pose (the silhouette
    filled) against the estimate (its outline), the voted (dots) vs true (rings) keypoints and a
    legend; keypoint 0's field with its iso-distance rings."""
    import cv2

    from .. import viz

    ys, xs = np.nonzero(s.mask)
    half = 0.7 * max(xs.max() - xs.min(), ys.max() - ys.min()) + 20
    x0, y0 = (xs.min() + xs.max()) / 2 - half, (ys.min() + ys.max()) / 2 - half
    scale = size / (2 * half)
    A = np.array([[scale, 0.0, -scale * x0], [0.0, scale, -scale * y0]])
    K = np.vstack([A, [0, 0, 1]]) @ s.K

    def zoom(img, interp=cv2.INTER_LINEAR):
        return cv2.warpAffine(img, A, (size, size), flags=interp)

    def pts(p):
        return p * scale - scale * np.array([x0, y0])

    mesh = demo_object()
    pic = viz.fill_silhouette(zoom(s.image), viz.silhouette(mesh, K, s.R, s.t, size, size))
    pic = viz.draw_outline(pic, viz.silhouette(mesh, K, pose.R, pose.t, size, size))
    pic = viz.draw_keypoints(pic, pts(pose.keypoints_2d), truth=pts(s.keypoints_2d))
    white = (255, 255, 255)
    legend = [(viz.TRUTH, "true pose"), (viz.ESTIMATE, "estimate", "outline")]
    pic = viz.draw_legend(pic, [*legend, (white, "voted", "dot"), (white, "true", "ring")])
    heat = zoom(viz.field_heatmap(s.distances[0], s.mask), cv2.INTER_NEAREST)
    heat = viz.draw_keypoints(heat, pts(pose.keypoints_2d[:1]), truth=pts(s.keypoints_2d[:1]))
    return viz.grid(
        [viz.titled(pic, "pose: true vs estimate"), viz.titled(heat, "field of keypoint 0")],
        cols=2,
    )
