"""Benchmark: what fitting the pose to the silhouette costs (``PoseEstimator(mesh=...)``,
kdfvote.silhouette): the depth only (``silhouette_fit="depth"``), the whole pose (``"pose"``),
and the whole pose from the crops the shipped model reads (``views``, nine).

The shipped "lmo" model on real LM-O targets (``../shared/data/lmo``; timing, and a picture of
what the fit does): the median wall time of one estimate from a GT box with the object's BOP
model against, in the same process, the same estimate without it (one crop, the network, the
vote and PnP). The ratios are what the numbers say; the times depend on the machine and on what
else runs on it (the load average is printed).

Prints a table; writes bench/results/silhouette.json (atomically) and bench/results/
silhouette.png: per target, the network's mask (grey), the pixels of its other objects (blue),
the silhouette at the keypoint pose (red outline) and at the pose fitted whole (green), with
each one's ADD(-S) error against the annotation (ADD-S for the eggbox and glue), in per cent of
the object's diameter.

    python bench/silhouette.py [--targets 8] [--repeats 3] [--threads 2] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from kdfvote._io import atomic_write

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
FITS = ("depth", "pose", "views")  # the timings set against the plain estimate


def median_s(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def add_percent(pose, item, mesh) -> float:
    """The pose's ADD(-S) error against the annotation (ADD-S for LM-O's symmetric eggbox and
    glue, as ``kdfvote eval`` scores them), in per cent of the object's diameter."""
    from kdfvote.evaluation.metrics import LMO_SYMMETRIC_IDS, add_s

    pts = mesh.vertices[:: max(1, len(mesh.vertices) // 2000)]
    t = np.ravel(item["t"])
    sym = int(item["obj_id"]) in LMO_SYMMETRIC_IDS
    return 100 * float(add_s(pose.R, pose.t, item["R"], t, pts, symmetric=sym)) / mesh.diameter


def panel(est, item, plain, fitted):
    """The crop the network saw: its mask, other objects, the two silhouettes' outlines."""
    import cv2

    from kdfvote import viz
    from kdfvote.data.render import render

    pred, view = est.predict(item["image"], item["K"], roi=item["bbox_visib"])
    img = view["image"].astype(np.float32) * 0.5
    img[pred.mask[0] > est.mask_threshold] = (200, 200, 200)
    if pred.others is not None:
        img[pred.others[0] > 0.5] = (60, 90, 220)
    img = np.ascontiguousarray(img.astype(np.uint8))
    h, w = img.shape[:2]
    for pose, colour in ((plain, (255, 60, 60)), (fitted, (60, 255, 60))):
        sil = render(est.mesh, (pose.R, pose.t), view["K"], w, h).mask(0).astype(np.uint8)
        contours, _ = cv2.findContours(sil, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, colour, 1)
    big = cv2.resize(img, (2 * w, 2 * h), interpolation=cv2.INTER_NEAREST)
    title = (f"obj {item['obj_id']}: ADD(-S) {add_percent(plain, item, est.mesh):.0f} % -> "
             f"{add_percent(fitted, item, est.mesh):.0f} % of d")  # fmt: skip
    return viz.titled(big, title)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=8, help="one per object, this many")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--views", type=int, default=None, help="crops of the last timing (default: the model's)"
    )
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=RESULTS / "silhouette.json")
    args = ap.parse_args(argv)
    if args.targets < 1 or args.repeats < 1:
        ap.error("--targets, --repeats: expected at least 1")

    from kdfvote import viz
    from kdfvote.data.bop import BOPDataset
    from kdfvote.pipeline import VIEW_SHIFTS, PoseEstimator

    if args.views is not None and not 1 <= args.views <= len(VIEW_SHIFTS) + 1:
        ap.error(f"--views: expected a count in 1-{len(VIEW_SHIFTS) + 1}, got {args.views}")

    bop = BOPDataset(args.data / "lmo", split="test", targets="test_targets_bop19.json")
    base = PoseEstimator.pretrained("lmo", obj_id=bop.obj_ids[0], num_threads=args.threads)
    if args.views is None:  # what the shipped model reads (meta["vote"]["views"])
        args.views = base.views
    load0 = os.getloadavg()
    rows, panels, seen = [], [], set()
    for i in range(len(bop)):  # the first target of each object, then of each again
        if len(rows) == args.targets:
            break
        scene_id, im_id, _ = bop.key(i)
        item = bop[i]
        obj = int(item["obj_id"])
        if obj in seen and len(seen) < len(base.model.obj_ids):
            continue
        seen.add(obj)
        plain = base.for_object(obj).with_views(1)  # one crop, whatever the weights store
        mesh = bop.mesh(obj)
        ests = {
            "plain": plain,
            "depth": plain.with_mesh(mesh).with_silhouette_fit("depth"),
            "pose": plain.with_mesh(mesh).with_silhouette_fit("pose"),
        }
        ests["views"] = ests["pose"].with_views(args.views)
        image, K, roi = item["image"], item["K"], item["bbox_visib"]
        try:
            poses = {k: e.estimate(image, K, roi=roi) for k, e in ests.items()}
        except ValueError:  # no object pixel in this crop: nothing to time
            continue
        row = {"scene_id": scene_id, "im_id": im_id, "obj_id": obj}
        for k, e in ests.items():
            row[f"{k}_s"] = median_s(lambda e=e: e.estimate(image, K, roi=roi), args.repeats)
            row[f"{k}_add_percent"] = add_percent(poses[k], item, mesh)
        rows.append(row)
        panels.append(panel(ests["pose"], item, poses["plain"], poses["pose"]))
    ratios = {k: statistics.median(r[f"{k}_s"] / r["plain_s"] for r in rows) for k in FITS}
    print(
        "| target | estimate s | depth fit s | ratio | pose fit s | ratio | "
        f"+ {args.views} views s | ratio | ADD(-S), % of d: keypoints | depth fit | pose fit |"
    )
    print("|:--|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|")
    for r in rows:
        cells = [f"{r['scene_id']}/{r['im_id']} obj {r['obj_id']}", f"{r['plain_s']:.3f}"]
        for k in FITS:
            cells += [f"{r[f'{k}_s']:.3f}", f"{r[f'{k}_s'] / r['plain_s']:.2f}"]
        cells += [f"{r[f'{k}_add_percent']:.0f}" for k in ("plain", "depth", "pose")]
        print("| " + " | ".join(cells) + " |")
    load1 = os.getloadavg()
    print(
        f"median: an estimate with the depth fit is {ratios['depth']:.2f}x one without, with the "
        f"pose fit {ratios['pose']:.2f}x, and that from {args.views} crops {ratios['views']:.2f}x;"
        f" load average {load0[0]:.2f} before, {load1[0]:.2f} after"
    )
    out = {
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "threads": args.threads,
        "load_before": load0,
        "load_after": load1,
        "depth_fit_over_plain": ratios["depth"],
        "pose_fit_over_plain": ratios["pose"],
        "views": args.views,
        "pose_fit_views_over_plain": ratios["views"],
        "targets": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out, json.dumps(out, indent=1).encode())
    viz.save_png(args.out.with_suffix(".png"), viz.grid(panels, cols=4))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
