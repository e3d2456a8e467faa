"""Maintainers: how many crops (``PoseEstimator(views=)``) an LM-O model should read, and what
its silhouette fit should move (``silhouette_fit=``), chosen on held-out renders, never on LM-O
frames.

    python tools/lmo_views.py [MODEL] [--backgrounds /work/bg/test] [--n 160] [--views 1,3,5] \
        [--fits depth,pose] [--occlude] [--json FILE]

MODEL is a training checkpoint or ``lmo``, the shipped model (the default). The renders are the
model's own training recipe (read from its checkpoint, as ``tools/lmo_probe.py`` draws them)
over photographs it did not train over, each drawn on a canvas twice as wide as a training crop
(the object's box 2.6x, not 1.1-1.5x), so that the estimator cuts its crops out of a larger
image as it does out of a camera frame. Each render is posed from its object's box (the visible
one) with every count of ``--views`` and every fit of ``--fits`` (the silhouette fit against
the BOP models under ``--root``). With ``--occlude`` each render is first partly hidden behind a
piece of another held-out photograph (:func:`occlude`: 10-70 % of the object), as LM-O's objects
are behind things the network has no class for. Printed and written: per count and fit, the
median keypoint error (px of the canvas, the keypoints as the pose used them), the ADD(-S) share
(10 % of the diameter; ADD-S for the eggbox and the glue), the relative depth error's quartiles
(estimated over true distance minus 1, %; also per object in the JSON) and the seconds per
estimate. The count and the fit stored with the weights are ``tools/ship_lmo.py --views N
--silhouette-fit FIT``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CANVAS = 256  # px: twice the shipped model's 128 px input
SYMMETRIC = (10, 11)  # eggbox, glue: ADD-S, as kdfvote eval scores LM-O


def renders(config: dict, root: Path, backgrounds: Path, n: int):
    """The recipe's held-out renders on the wide canvas (seed 999, as the probe's)."""
    from kdfvote.training import TrainConfig
    from kdfvote.training.mesh_source import mesh_source

    recipe = {**config, "dataset_size": n, "seed": 999, "pretrained": None, "resume": None}
    recipe["meshes"] = [str(root / "models" / Path(m).name) for m in config["meshes"]]
    recipe["backgrounds"] = str(backgrounds)
    crops = mesh_source(TrainConfig.from_dict(recipe).validate())
    crops.size, crops.scale_range, crops.crop_jitter = CANVAS, (2.6, 2.6), 0.0
    return crops


def occlude(item: dict, rng: np.random.Generator, photos) -> dict:
    """``item`` with a piece of a held-out photograph over part of its object, as an object the
    network has no class for hides it (the benchvise in LM-O): an ellipse or polygon of texture
    whose centre is on the object, redrawn until 30-90 % of the object stays in view. ``mask``,
    ``bbox`` and ``visib_fract`` follow what is still visible."""
    import cv2

    seen = item["mask"]
    ys, xs = np.nonzero(seen)
    side = max(np.ptp(xs), np.ptp(ys), 8)
    h, w = seen.shape
    for _ in range(20):
        cover = np.zeros((h, w), np.uint8)
        j = int(rng.integers(len(xs)))
        c = (int(xs[j]), int(ys[j]))
        if rng.random() < 0.5:
            axes = tuple(int(v) for v in rng.uniform(0.25, 0.6, 2) * side)
            cv2.ellipse(cover, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        else:
            r = int(0.5 * side)
            pts = np.array(c) + rng.integers(-r, r + 1, size=(int(rng.integers(3, 7)), 2))
            cv2.fillPoly(cover, [pts.astype(np.int32)], 1)
        left = seen & ~cover.astype(bool)
        frac = left.sum() / seen.sum()
        if 0.3 <= frac <= 0.9:
            break
    else:
        return item
    image = item["image"].copy()
    hidden = cover.astype(bool)
    image[hidden] = photos.sample(rng, w, h)[hidden]
    ys, xs = np.nonzero(left)
    box = np.array([xs.min(), ys.min(), np.ptp(xs), np.ptp(ys)], float)
    vis = float(item.get("visib_fract", 1.0)) * frac
    return {**item, "image": image, "mask": left, "bbox": box, "visib_fract": vis}


def measure(estimators, crops, settings: list[tuple], root: Path, occluders=None) -> dict[str, Any]:
    """Per setting ``(views, fit)``: the median keypoint error, the ADD(-S) share and the
    seconds per estimate; each render occluded first (:func:`occlude`) when ``occluders`` are
    photographs."""
    from tqdm import tqdm

    from kdfvote.data.mesh import load_mesh
    from kdfvote.evaluation.metrics import add_s

    meshes = {i: load_mesh(root / "models" / f"obj_{i:06d}.ply") for i in estimators}
    points = {i: m.vertices[:: max(1, len(m.vertices) // 2000)] for i, m in meshes.items()}
    rows: dict[tuple, list[dict[str, float]]] = {k: [] for k in settings}
    for i in tqdm(range(len(crops)), desc="held-out renders", unit="render"):
        item = crops[i]
        if occluders is not None:
            item = occlude(item, np.random.default_rng(1000 + i), occluders)
        o = int(item["obj_id"])
        for v, f in settings:
            est = estimators[o].with_mesh(meshes[o]).with_views(v).with_silhouette_fit(f)
            start = time.perf_counter()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    pose = est.estimate(item["image"], item["K"], roi=item["bbox"])
            except ValueError:
                rows[v, f].append(
                    {"obj_id": o, "error": np.inf, "add": 0.0, "s": np.nan, "depth": np.nan}
                )
                continue
            s = time.perf_counter() - start
            e = np.hypot(*(pose.keypoints_2d - item["keypoints_2d"]).T)
            e = e[np.isfinite(e)]
            dist = add_s(pose.R, pose.t, item["R"], item["t"], points[o], symmetric=o in SYMMETRIC)
            good = float(dist) < 0.1 * meshes[o].diameter
            err = float(np.median(e)) if e.size else np.inf
            depth = float(pose.t[2] / item["t"][2] - 1)  # along the optical axis
            rows[v, f].append(
                {"obj_id": o, "error": err, "add": float(good), "s": s, "depth": depth}
            )
    return {
        f"{v} {f}": {
            "n": len(r),
            "median_px": float(np.median([x["error"] for x in r])),
            "add_s": float(100 * np.mean([x["add"] for x in r])),
            "seconds": float(np.nanmedian([x["s"] for x in r])),
            "depth_pct": _depth_pct(r),
            "depth_pct_per_object": {
                str(o): _depth_pct([x for x in r if x["obj_id"] == o])
                for o in sorted({x["obj_id"] for x in r})
            },
        }
        for (v, f), r in rows.items()
    }


def _depth_pct(rows: list[dict[str, float]]) -> list[float]:
    """The 25th, 50th and 75th percentiles of the relative depth error (%, estimated over true
    distance along the optical axis, minus 1) over the estimates that were made."""
    d = [x["depth"] for x in rows if np.isfinite(x["depth"])]
    return [float(v) for v in np.percentile(d, [25, 50, 75]) * 100] if d else [np.nan] * 3


def _strict(value: Any) -> Any:
    """``value`` with NaN and inf (a setting with no estimate) as null: strict JSON."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def main(argv=None) -> int:
    data = ROOT.parent / "shared" / "data"
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", nargs="?", default="lmo", help="a checkpoint, or lmo (the shipped)")
    p.add_argument("--root", type=Path, default=data / "lmo", help="the folder of models/")
    p.add_argument("--backgrounds", type=Path, required=True, help="held-out photographs")
    p.add_argument("--n", type=int, default=160, help="renders")
    p.add_argument("--views", default="1,3,5", help="the counts to compare, e.g. 1,3,5")
    p.add_argument("--fits", default="depth", help="the silhouette fits to compare: depth,pose")
    p.add_argument(
        "--occlude", action="store_true", help="hide each object partly behind a photograph"
    )
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    try:
        counts = sorted({int(v) for v in a.views.split(",")})
    except ValueError:
        p.error(f"--views: expected counts such as 1,3,5, got {a.views!r}")
    if a.n < 8:
        p.error(f"--n: expected at least 8 renders, got {a.n}")
    if not a.backgrounds.is_dir():
        p.error(f"--backgrounds: no such folder: {a.backgrounds}")
    fits = [f for f in a.fits.split(",") if f]
    from kdfvote.pipeline import SILHOUETTE_FITS

    if not fits or not set(fits) <= set(SILHOUETTE_FITS):
        p.error(f"--fits: expected some of {','.join(SILHOUETTE_FITS)}, got {a.fits!r}")
    sys.path.insert(0, str(ROOT / "tools"))
    from lmo_probe import load

    estimators, config = load(a.model)
    for v in counts:  # a bad count before any render
        try:
            estimators[next(iter(estimators))].with_views(v)
        except (TypeError, ValueError) as e:
            p.error(f"--views: {e}")
    out = {"model": a.model, "n": a.n, "canvas": CANVAS, "backgrounds": str(a.backgrounds),
           "occlude": a.occlude}  # fmt: skip
    crops = renders(config, a.root, a.backgrounds, a.n)
    occluders = None
    if a.occlude:
        from kdfvote.data.backgrounds import PhotoBackgrounds

        occluders = PhotoBackgrounds(a.backgrounds)
    settings = [(v, f) for v in counts for f in fits]
    out["views"] = measure(estimators, crops, settings, a.root, occluders)
    print(
        "| views | fit | median keypoint error | ADD(-S) | depth error quartiles | s per estimate |"
    )
    print("|--:|:--|--:|--:|--:|--:|")
    for k, s in out["views"].items():
        v, f = k.split()
        q = "/".join(f"{x:+.2f}" for x in s["depth_pct"])
        px, add, sec = f"{s['median_px']:.2f} px", f"{s['add_s']:.1f} %", f"{s['seconds']:.2f}"
        print(f"| {v} | {f} | {px} | {add} | {q} % | {sec} |")
    if a.json is not None:
        from kdfvote._io import atomic_write

        atomic_write(a.json, json.dumps(_strict(out), indent=1, allow_nan=False))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
