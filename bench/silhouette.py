"""Benchmark: what fitting the depth to the silhouette costs (``PoseEstimator(mesh=...)``,
kdfvote.silhouette), and reading five crops on top of it (``views=5``).

The shipped "lmo" model on real LM-O targets (``../shared/data/lmo``; timing, and a picture of
what the fit does): the median wall time of one estimate from a GT box with the object's BOP
model against, in the same process, the same estimate without it (one crop, the network, the
vote and PnP), and the fitted estimate from five crops (``--views``) against the same plain one.
The ratios are what the numbers say; the times depend on the machine and on what else runs on
it (the load average is printed).

Prints a table; writes bench/results/silhouette.json (atomically) and bench/results/
silhouette.png: per target, the network's mask (grey), the pixels of its other objects (blue),
the silhouette at the keypoint pose's depth (red outline) and at the fitted one (green), with
each depth's error against the annotation.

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


def median_s(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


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
    z = float(np.ravel(item["t"])[2])
    for pose, colour in ((plain, (255, 60, 60)), (fitted, (60, 255, 60))):
        sil = render(est.mesh, (pose.R, pose.t), view["K"], w, h).mask(0).astype(np.uint8)
        contours, _ = cv2.findContours(sil, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, colour, 1)
    big = cv2.resize(img, (2 * w, 2 * h), interpolation=cv2.INTER_NEAREST)
    title = (f"obj {item['obj_id']}: depth {100 * (plain.t[2] / z - 1):+.1f} % -> "
             f"{100 * (fitted.t[2] / z - 1):+.1f} %")  # fmt: skip
    return viz.titled(big, title)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=8, help="one per object, this many")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--views", type=int, default=5, help="crops of the third timing")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=RESULTS / "silhouette.json")
    args = ap.parse_args(argv)
    if args.targets < 1 or args.repeats < 1:
        ap.error("--targets, --repeats: expected at least 1")

    from kdfvote import viz
    from kdfvote.data.bop import BOPDataset
    from kdfvote.pipeline import VIEW_SHIFTS, PoseEstimator

    if not 1 <= args.views <= len(VIEW_SHIFTS) + 1:
        ap.error(f"--views: expected a count in 1-{len(VIEW_SHIFTS) + 1}, got {args.views}")

    bop = BOPDataset(args.data / "lmo", split="test", targets="test_targets_bop19.json")
    base = PoseEstimator.pretrained("lmo", obj_id=bop.obj_ids[0], num_threads=args.threads)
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
        fitted = plain.with_mesh(bop.mesh(obj))
        viewed = fitted.with_views(args.views)
        image, K, roi = item["image"], item["K"], item["bbox_visib"]
        try:
            p0, p1 = plain.estimate(image, K, roi=roi), fitted.estimate(image, K, roi=roi)
        except ValueError:  # no object pixel in this crop: nothing to time
            continue
        t0 = median_s(lambda plain=plain: plain.estimate(image, K, roi=roi), args.repeats)
        t1 = median_s(lambda fitted=fitted: fitted.estimate(image, K, roi=roi), args.repeats)
        t2 = median_s(lambda viewed=viewed: viewed.estimate(image, K, roi=roi), args.repeats)
        z = float(np.ravel(item["t"])[2])
        rows.append({"scene_id": scene_id, "im_id": im_id, "obj_id": obj, "plain_s": t0,
                     "silhouette_s": t1, "views_s": t2, "depth_error_plain": float(p0.t[2] / z - 1),
                     "depth_error_silhouette": float(p1.t[2] / z - 1),
                     "silhouette_iou": p1.silhouette_iou})  # fmt: skip
        panels.append(panel(fitted, item, p0, p1))
    ratio = statistics.median(r["silhouette_s"] / r["plain_s"] for r in rows)
    views_ratio = statistics.median(r["views_s"] / r["plain_s"] for r in rows)
    print(
        f"| target | estimate s | with the silhouette s | ratio | + {args.views} views s | ratio "
        "| depth error: keypoints | fitted |"
    )
    print("|:--|--:|--:|--:|--:|--:|--:|--:|")
    for r in rows:
        print(f"| {r['scene_id']}/{r['im_id']} obj {r['obj_id']} | {r['plain_s']:.3f} | "
              f"{r['silhouette_s']:.3f} | {r['silhouette_s'] / r['plain_s']:.2f} | "
              f"{r['views_s']:.3f} | {r['views_s'] / r['plain_s']:.2f} | "
              f"{100 * r['depth_error_plain']:+.1f} % | "
              f"{100 * r['depth_error_silhouette']:+.1f} % |")  # fmt: skip
    load1 = os.getloadavg()
    print(
        f"median: an estimate with the silhouette fit is {ratio:.2f}x one without, and from "
        f"{args.views} crops {views_ratio:.2f}x; load average {load0[0]:.2f} before, "
        f"{load1[0]:.2f} after"
    )
    out = {
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "threads": args.threads,
        "load_before": load0,
        "load_after": load1,
        "silhouette_over_plain": ratio,
        "views": args.views,
        "views_over_plain": views_ratio,
        "targets": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out, json.dumps(out, indent=1).encode())
    viz.save_png(args.out.with_suffix(".png"), viz.grid(panels, cols=4))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
