"""Benchmark: the headless Rust rasterizer (``kdfvote.data.render``) on LM-O models, this machine.

Times (median and min wall ms of ``--repeats`` after a warm-up, and median process CPU ms, on this
machine; the load average is printed because other processes sharing the cores inflate wall times):

- one 640x480 frame of the largest LM-O model (obj 5, "can", ~46k triangles) at its annotated
  pose in the first frame and at random poses, on 1 thread and on all threads;
- one 640x480 frame of all annotated objects of an LM-O frame (7-8 models, one z-buffer);
- ``render_batch`` of 32 frames of the largest model (ms per frame, parallel over images);
- the data pipelines built on it: a 256x256 toy swab item, a BOP frame's rendered masks, a 640x480
  synthetic LM-O training item (render + occluders + background).

Prints a table; writes bench/results/render.json (atomically).

    python bench/render.py [--repeats 20] [--data ../shared/data]
    python bench/render.py --figures     # docs/images/toy_sample.png, lmo_masks.png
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

from kdfvote import _core
from kdfvote._io import atomic_write
from kdfvote.data.bop import BOPDataset
from kdfvote.data.render import render, render_batch
from kdfvote.data.synth import SynthDataset
from kdfvote.data.toy import SwabDataset
from kdfvote.geometry import random_rotation
from kdfvote.viz import save_png

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"


def timed(fn, repeats: int) -> tuple[float, float, float]:
    """(median wall, min wall, median process CPU) time of ``fn()`` in ms, after a warm-up.

    CPU time (all threads of this process) is less sensitive than wall time to other processes
    competing for the cores; on one thread it is the work itself.
    """
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return statistics.median(wall), min(wall), statistics.median(cpu)


def figures(bop: BOPDataset, out: Path) -> None:
    """docs/images: a toy sample (image, mask, occluded mask) and an LM-O frame with its masks."""
    import cv2

    toy = SwabDataset.split("val", 2)
    rows = []
    for it in toy.items([0, 1]):
        panels = [it["image"]]
        for key in ("mask", "mask_occluded"):
            panels.append(np.repeat(it[key][..., None], 3, axis=2).astype(np.uint8) * 255)
        sep = np.full((256, 4, 3), 90, np.uint8)
        rows.append(np.hstack([panels[0], sep, panels[1], sep, panels[2]]))
    grid = np.vstack([rows[0], np.full((4, rows[0].shape[1], 3), 90, np.uint8), rows[1]])
    save_png(out / "toy_sample.png", grid)

    scene_id, im_id = bop.frames[0]
    fr = bop.render_masks(scene_id, im_id, (640, 480))
    image = bop._frame(scene_id, im_id)["image"].astype(np.float32)
    over = image.copy()
    palette = np.array(
        [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
         [145, 30, 180], [70, 240, 240], [240, 50, 230]], np.float32
    )  # fmt: skip
    for k in range(len(fr["mask"])):
        c = palette[k % len(palette)]
        v = fr["mask_visib"][k]
        over[v] = 0.45 * over[v] + 0.55 * c
    over = over.astype(np.uint8)
    for k in range(len(fr["mask"])):
        c = tuple(int(x) for x in palette[k % len(palette)])
        cs, _ = cv2.findContours(
            fr["mask"][k].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
        )
        cv2.drawContours(over, cs, -1, c, 1, cv2.LINE_AA)
        x, y, w, h = (int(v) for v in bop._info[scene_id][im_id][k]["bbox_obj"])
        cv2.rectangle(over, (x, y), (x + w, y + h), (255, 255, 255), 1)
    save_png(out / "lmo_masks.png", np.hstack([image.astype(np.uint8), over]))
    print(f"wrote {out / 'toy_sample.png'} and {out / 'lmo_masks.png'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--figures", action="store_true", help="only write the docs/images PNGs")
    args = ap.parse_args(argv)
    bop = BOPDataset(args.data / "lmo")
    if args.figures:
        figures(bop, REPO / "docs" / "images")
        return 0
    scene_id, im_id = bop.frames[0]
    K = bop.camera(scene_id, im_id)
    anns = [bop._annotation(scene_id, im_id, g) for g in range(len(bop._gt[scene_id][im_id]))]
    big = max(bop.obj_ids, key=lambda o: len(bop.mesh(o).faces))
    mesh = bop.mesh(big)
    gt = next(a for a in anns if a["obj_id"] == big)
    rng = np.random.default_rng(0)
    rand_poses = [(random_rotation(rng), gt["t"]) for _ in range(32)]
    threads = _core.default_threads()
    load0 = os.getloadavg()
    rows = []

    def add(name, times, per=1):
        med, best, cpu = (v / per for v in times)
        rows.append({"case": name, "ms_median": med, "ms_min": best, "cpu_ms_median": cpu})

    add(
        f"640x480 obj {big} ({len(mesh.faces)} tris), GT pose, {threads} threads",
        timed(lambda: render(mesh, (gt["R"], gt["t"]), K, 640, 480), args.repeats),
    )
    add(
        f"640x480 obj {big}, GT pose, 1 thread",
        timed(lambda: render(mesh, (gt["R"], gt["t"]), K, 640, 480, num_threads=1), args.repeats),
    )
    it = iter(range(10**9))
    add(
        f"640x480 obj {big}, random rotations, {threads} threads",
        timed(lambda: render(mesh, rand_poses[next(it) % 32], K, 640, 480), args.repeats),
    )
    meshes = [bop.mesh(a["obj_id"]) for a in anns]
    n_tris = sum(len(m.faces) for m in meshes)
    add(
        f"640x480 all {len(anns)} objects of frame {im_id} ({n_tris} tris)",
        timed(lambda: render(meshes, [(a["R"], a["t"]) for a in anns], K, 640, 480), args.repeats),
    )
    add(
        f"render_batch 32 x 640x480 obj {big}, per frame",
        timed(lambda: render_batch(mesh, [[p] for p in rand_poses], K, 640, 480), 3),
        per=32,
    )
    toy = SwabDataset(10_000)
    j = iter(range(10**9))
    add("toy swab item 256x256 (render + masks)", timed(lambda: toy[next(j)], args.repeats))
    k = iter(range(10**9))
    frames = bop.frames
    add(
        "BOP frame masks (scene + each instance alone)",
        timed(lambda: bop.render_masks(*frames[next(k) % len(frames)], (640, 480)), 5),
    )
    synth = SynthDataset(bop, big, 10_000, keypoints_3d=bop.model_points(big)[:8])
    m = iter(range(10**9))
    add("synth LM-O item 640x480 (0-3 occluders)", timed(lambda: synth[next(m)], 10))

    load = os.getloadavg()
    print(f"load average before: {load0[0]:.2f}, after: {load[0]:.2f} ({os.cpu_count()} CPUs)")
    print(f"{'case':<62} {'median ms':>10} {'min ms':>8} {'cpu ms':>8}")
    for r in rows:
        print(
            f"{r['case']:<62} {r['ms_median']:10.2f} {r['ms_min']:8.2f} {r['cpu_ms_median']:8.2f}"
        )
    out = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "rayon_threads": threads,
            "load_average_before_after": [load0[0], load[0]],
        },
        "largest_model": {"obj_id": big, "triangles": int(len(mesh.faces))},
        "results": rows,
    }
    atomic_write(RESULTS / "render.json", json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS / 'render.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
