"""Maintainers: a swab model on held-out scenes over black, grey, coloured and photographic
backgrounds (issue 18's check that the model has not learned the toy's black).

    python tools/swab_backgrounds.py swab --photos DIR [--n 60] [--seed 4242] \
        [--out bench/results/swab_backgrounds.json] [--png docs/images/swab_backgrounds.png]

The model is a shipped name (``swab``) or a checkpoint/weights file. Scenes are
``SwabDataset(n, seed)`` (never the training or validation seeds); each is posed four times with
everything outside the swab's mask replaced by: black (the set as rendered), mid-grey (128), one
random saturated colour per scene, a window of one of the photographs in ``--photos`` (use
photographs the model was not trained over). A scene counts when every keypoint reprojected
with the estimated pose lies within 5 px of the truth (the swab bar: >= 90 % of scenes, median
< 2 px). Writes the table as JSON and a picture: truth filled, estimate outlined.

``--conditions PNG`` also poses every scene over its photograph as a user's camera might show
it (:data:`CONDITIONS`): darker and brighter, sensor noise, strong JPEG, a larger image with the
swab off-centre, and another focal length (the image resized, K scaled with it); errors in that
image's own pixels. Its table joins the JSON, its picture goes to PNG.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

BACKGROUNDS = ("black", "grey", "coloured", "photo")
#: What a user's camera changes, applied to the scene over its photograph (``condition``).
CONDITIONS = ("darker x0.5", "brighter x1.6", "noise sd 12", "jpeg q20", "384x320", "zoom 1.25")


def background(kind: str, rng: np.random.Generator, size: int, photos) -> np.ndarray:
    """A (size, size, 3) uint8 background of ``kind``."""
    import cv2

    if kind == "black":
        return np.zeros((size, size, 3), np.uint8)
    if kind == "grey":
        return np.full((size, size, 3), 128, np.uint8)
    if kind == "coloured":
        hsv = np.array([[[rng.integers(0, 180), rng.integers(150, 256), rng.integers(120, 256)]]])
        rgb = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0]
        return np.broadcast_to(rgb, (size, size, 3)).copy()
    return photos.sample(rng, size, size)


def condition(kind: str, img: np.ndarray, K: np.ndarray, rng, photos):
    """``(image, K)``: the 256 x 256 scene ``img`` seen with ``K``, changed as ``kind`` says."""
    import cv2

    f = img.astype(np.float32)
    if kind == "darker x0.5":
        return (f * 0.5).astype(np.uint8), K
    if kind == "brighter x1.6":
        return np.clip(f * 1.6, 0, 255).astype(np.uint8), K
    if kind == "noise sd 12":
        return np.clip(f + rng.normal(0, 12, img.shape), 0, 255).astype(np.uint8), K
    if kind == "jpeg q20":
        ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 20])
        if not ok:
            raise RuntimeError("OpenCV could not encode a JPEG")
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy(), K
    if kind == "384x320":  # the scene inside a larger photograph, off-centre
        canvas = photos.sample(rng, 384, 320)
        x, y = int(rng.integers(0, 384 - 256 + 1)), int(rng.integers(0, 320 - 256 + 1))
        canvas[y : y + 256, x : x + 256] = img
        K2 = K.copy()
        K2[0, 2] += x
        K2[1, 2] += y
        return canvas, K2
    if kind == "zoom 1.25":  # a longer lens: the image and K scaled by 1.25
        S = np.diag([1.25, 1.25, 1.0])
        return cv2.resize(img, (320, 320), interpolation=cv2.INTER_LINEAR), S @ K
    raise ValueError(f"kind: expected one of {CONDITIONS}, got {kind!r}")


def estimator(model: str):
    from kdfvote.pipeline import PoseEstimator
    from kdfvote.weights import PRETRAINED

    if model in PRETRAINED:
        return PoseEstimator.pretrained(model)
    return PoseEstimator.from_checkpoint(model)


def over(kind: str, item: dict, ds, photos, seed: int) -> np.ndarray:
    """Scene ``item``'s swab over a ``kind`` background, the same one for every call."""
    rng = np.random.default_rng([seed, int(item["index"]), BACKGROUNDS.index(kind)])
    return np.where(item["mask"][..., None], item["image"], background(kind, rng, ds.size, photos))


def worst_error(est, img: np.ndarray, item: dict, ds) -> tuple[object, float]:
    """``(pose, largest reprojected keypoint error)`` of ``img`` seen as ``item`` says (its K
    and true keypoints); ``(None, inf)`` where no pose comes (the scene counts as wrong)."""
    from kdfvote.cli.demo_swab import scene_errors

    try:
        pose = est.estimate(img, item["K"])
    except ValueError:
        return None, np.inf
    err = scene_errors(pose, item, ds.mesh.vertices, ds.keypoints_3d)
    return pose, float(err["reprojected_keypoint_px_max"])


def measure(est, ds, photos, seed: int, progress: bool = True) -> tuple[dict, list]:
    """Per background: the scenes' largest reprojected keypoint errors; and the first scenes'
    composites with their poses (for the picture)."""
    from tqdm import tqdm

    errors: dict[str, list[float]] = {k: [] for k in BACKGROUNDS}
    shown = []
    for item in tqdm(ds, total=len(ds), desc="scenes", disable=not progress):
        i = int(item["index"])
        for kind in BACKGROUNDS:
            img = over(kind, item, ds, photos, seed)
            pose, err = worst_error(est, img, item, ds)
            errors[kind].append(err)
            if i < 4:
                shown.append((kind, i, img, item, pose, err))
    return errors, shown


def measure_conditions(est, ds, photos, seed: int, progress: bool = True) -> tuple[dict, list]:
    """Per :data:`CONDITIONS` row: the scenes' largest reprojected keypoint errors over their
    photograph (the same one as ``measure``'s), in the changed image's pixels; and the first
    scenes (for the picture)."""
    from tqdm import tqdm

    from kdfvote.geometry import project

    errors: dict[str, list[float]] = {k: [] for k in CONDITIONS}
    shown = []
    for item in tqdm(ds, total=len(ds), desc="conditions", disable=not progress):
        i = int(item["index"])
        scene = over("photo", item, ds, photos, seed)
        for kind in CONDITIONS:
            rng = np.random.default_rng([seed, i, len(BACKGROUNDS) + CONDITIONS.index(kind)])
            img, K = condition(kind, scene, item["K"], rng, photos)
            kp = project(ds.keypoints_3d, K, item["R"], item["t"])  # the truth in this image
            seen = {**item, "K": K, "keypoints_2d": kp}
            pose, err = worst_error(est, img, seen, ds)
            errors[kind].append(err)
            if i < 2:  # two scenes a row: the noisy and JPEG panels make a large PNG
                shown.append((kind, i, img, seen, pose, err))
    return errors, shown


def summary(errors: dict) -> dict:
    out = {}
    for kind, errs in errors.items():
        e = np.asarray(errs)
        out[kind] = {
            "n": len(e),
            "within_5px": float(np.mean(e < 5)),
            "median_max_px": float(np.median(e)),
        }
    return out


def picture(shown: list, table: dict, mesh, kinds=BACKGROUNDS) -> np.ndarray:
    import cv2

    from kdfvote import viz

    legend = [(viz.TRUTH, "truth", "fill"), (viz.ESTIMATE, "estimate", "outline")]
    panels = []
    for kind in kinds:
        for _, i, img, item, pose, err in (s for s in shown if s[0] == kind):
            truth = viz.silhouette(mesh, item["K"], item["R"], item["t"], *img.shape[:2])
            out = viz.fill_silhouette(img, truth)
            if pose is not None:
                out = viz.draw_pose(out, item["K"], pose.R, pose.t, mesh=mesh)
            if not panels:
                out = viz.draw_legend(out, legend)
            t = table[kind]
            title = f"{kind} ({100 * t['within_5px']:.0f}% <= 5 px), scene {i}: {err:.1f} px"
            if out.shape[:2] != (256, 256):  # one panel size in the grid; the title says the rest
                h, w = out.shape[:2]
                k = 256 / max(h, w)
                out = cv2.resize(out, (round(w * k), round(h * k)), interpolation=cv2.INTER_AREA)
                out = cv2.copyMakeBorder(
                    out, 0, 256 - out.shape[0], 0, 256 - out.shape[1], cv2.BORDER_CONSTANT
                )
            panels.append(viz.titled(out, title))
    return viz.grid(panels, cols=len(panels) // len(kinds))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", help="a shipped name (swab) or a checkpoint / weights file")
    ap.add_argument("--photos", required=True, help="photographs the model was not trained over")
    ap.add_argument("--n", type=int, default=60, help="held-out scenes")
    ap.add_argument("--seed", type=int, default=4242, help="the scenes' seed (not train/val)")
    ap.add_argument("--out", type=Path, default=None, help="JSON table")
    ap.add_argument("--png", type=Path, default=None, help="picture")
    ap.add_argument("--conditions", type=Path, default=None, help="lighting/camera picture")
    args = ap.parse_args(argv)

    from kdfvote._io import atomic_write
    from kdfvote.data.backgrounds import PhotoBackgrounds
    from kdfvote.data.toy import SPLIT_SEEDS, SwabDataset

    if args.seed in SPLIT_SEEDS.values():
        ap.error(f"--seed: {args.seed} is a training/validation seed; pick a held-out one")
    photos = PhotoBackgrounds(args.photos)
    est = estimator(args.model)
    ds = SwabDataset(args.n, seed=args.seed, size=256)
    errors, shown = measure(est, ds, photos, args.seed)
    table = summary(errors)
    for kind, row in table.items():
        print(f"{kind:9s} {100 * row['within_5px']:5.1f} % within 5 px, "
              f"median {row['median_max_px']:.2f} px")  # fmt: skip
    result = {"model": args.model, "seed": args.seed, "photos": str(args.photos), "table": table}
    if args.conditions is not None:
        c_errors, c_shown = measure_conditions(est, ds, photos, args.seed)
        result["conditions"] = summary(c_errors)
        for kind, row in result["conditions"].items():
            print(f"photo, {kind:14s} {100 * row['within_5px']:5.1f} % within 5 px, "
                  f"median {row['median_max_px']:.2f} px")  # fmt: skip
    if args.out is not None:
        atomic_write(args.out, json.dumps(result, indent=1) + "\n")
    from kdfvote import viz

    if args.png is not None:
        viz.save_png(args.png, picture(shown, table, ds.mesh))
    if args.conditions is not None:
        pic = picture(c_shown, result["conditions"], ds.mesh, CONDITIONS)
        viz.save_png(args.conditions, pic)
    return 0


if __name__ == "__main__":
    sys.exit(main())
