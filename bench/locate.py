"""Benchmark: finding the objects in a whole frame (``PoseEstimator.find_all``, kdfvote.locate).

The shipped "lmo" model on real 640 x 480 LM-O frames (``../shared/data/lmo``; timing only, the
scan's settings were not tuned on them): the median wall time of one scan of a frame (a fresh
scan each time, every window through the network) against, in the same process, one estimate
from a GT box (the crop, the network, the vote and PnP of one object). The ratio is what the
numbers say; the times depend on the machine and on what else runs on it (the load average is
printed). Also per window, the scan's time over one 128² window's network run.

Prints a table; writes bench/results/locate.json (atomically) and bench/results/locate.png
(the frames with each found box, its object id and score; the annotated visible boxes thin and
white).

    python bench/locate.py [--frames 5] [--threads 2] [--data ../shared/data]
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


def _frames(bop, n: int) -> list[dict]:
    """The first ``n`` frames: image, K, ids and their instances (obj_id, bbox_visib)."""
    by_frame: dict[tuple[int, int], dict] = {}
    for i in range(len(bop)):
        scene_id, im_id, _ = bop.key(i)
        if (scene_id, im_id) not in by_frame:
            if len(by_frame) == n:
                break
            K = bop.camera(scene_id, im_id)
            by_frame[scene_id, im_id] = {"scene_id": scene_id, "im_id": im_id, "K": K,
                                         "instances": []}  # fmt: skip
        item = bop[i]
        fr = by_frame[scene_id, im_id]
        fr["image"] = item["image"]
        fr["instances"].append({"obj_id": item["obj_id"], "bbox_visib": item["bbox_visib"]})
    return list(by_frame.values())


def picture(frames, found_per_frame, path: Path) -> None:
    import cv2

    from kdfvote import viz

    panels = []
    for fr, found in zip(frames, found_per_frame, strict=True):
        img = np.ascontiguousarray(fr["image"].copy())
        for inst in fr["instances"]:
            x, y, w, h = (int(v) for v in inst["bbox_visib"])
            cv2.rectangle(img, (x, y), (x + w, y + h), (255, 255, 255), 1)
        for obj, f in found.items():
            x, y, w, h = (int(round(v)) for v in f.box)
            cv2.rectangle(img, (x, y), (x + w, y + h), (0, 255, 255), 2)
            label = f"{obj}: {f.score:.2f}"
            cv2.putText(img, label, (x, max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        (0, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
        panels.append(viz.titled(img, f"scene {fr['scene_id']} frame {fr['im_id']}"))
    viz.save_png(path, viz.grid(panels, cols=min(3, len(panels))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=RESULTS / "locate.json")
    args = ap.parse_args(argv)

    from kdfvote.data.bop import BOPDataset
    from kdfvote.locate import find_objects, windows
    from kdfvote.pipeline import PoseEstimator

    bop = BOPDataset(args.data / "lmo", split="test")
    est = PoseEstimator.pretrained("lmo", obj_id=bop.obj_ids[0], num_threads=args.threads)
    load0 = os.getloadavg()
    rows, found_per_frame, frames = [], [], []
    for fr in _frames(bop, args.frames):
        frames.append(fr)
        image, K = fr["image"], fr["K"]
        sides = est.window_sides((image.shape[1], image.shape[0]), K)
        n_win = len(windows((image.shape[1], image.shape[0]), sides))

        def scan(image=image, sides=sides):
            return find_objects(est.network, image, sides, est.input_size)

        t_scan = median_s(scan, args.repeats)
        found_per_frame.append(scan())
        inst = fr["instances"][0]
        one = est.for_object(int(inst["obj_id"]))
        t_one = median_s(lambda one=one, inst=inst: one.estimate(image, K, roi=inst["bbox_visib"]),
                         args.repeats)  # fmt: skip
        crop = np.zeros((1, *est.input_size, 3), np.uint8)
        t_win = median_s(lambda: est.network.predict_classes(crop), args.repeats)
        rows.append({"scene_id": fr["scene_id"], "im_id": fr["im_id"], "windows": n_win,
                     "sides": [round(s, 1) for s in sides], "scan_s": t_scan,
                     "estimate_with_box_s": t_one, "window_s": t_win,
                     "found": len(found_per_frame[-1])})  # fmt: skip
    ratio = statistics.median(r["scan_s"] / r["estimate_with_box_s"] for r in rows)
    per_window = statistics.median(r["scan_s"] / (r["windows"] * r["window_s"]) for r in rows)
    print("| frame | windows | scan s | one estimate with a box s | ratio | objects found |")
    print("|:--|--:|--:|--:|--:|--:|")
    for r in rows:
        print(f"| {r['scene_id']}/{r['im_id']} | {r['windows']} | {r['scan_s']:.2f} | "
              f"{r['estimate_with_box_s']:.3f} | {r['scan_s'] / r['estimate_with_box_s']:.1f} | "
              f"{r['found']} |")  # fmt: skip
    load1 = os.getloadavg()
    print(
        f"median: a scan is {ratio:.1f}x one estimate with a box, {per_window:.2f}x its windows' "
        f"single-window runs; load average {load0[0]:.2f} before, {load1[0]:.2f} after"
    )
    out = {
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "threads": args.threads,
        "load_before": load0,
        "load_after": load1,
        "scan_over_estimate": ratio,
        "scan_over_windows": per_window,
        "frames": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out, json.dumps(out, indent=1).encode())
    picture(frames, found_per_frame, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
