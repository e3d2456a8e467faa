"""``kdfvote toy``: render samples of the swab-stick toy set (:mod:`kdfvote.data.toy`) to PNG."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ._args import add_no_progress

EXTRAS = ("geometry",)  # OpenCV writes the PNGs, trimesh builds the swab


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=8, help="samples to write")
    p.add_argument("--split", choices=("train", "val"), default="val")
    p.add_argument("--seed", type=int, default=None, help="overrides the split's seed")
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--out", default="toy-samples", help="output folder")
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    """Write ``NNNNNN.png`` (image | mask | mask + keypoint occlusions, keypoints marked in red
    on the image) and ``NNNNNN.json`` (K, R, t, keypoints) for the first ``--n`` items."""
    import cv2
    import numpy as np
    from tqdm.auto import tqdm

    from .._io import atomic_write
    from ..data.toy import SwabDataset

    if args.seed is None:
        ds = SwabDataset.split(args.split, args.n, size=args.size)
    else:
        ds = SwabDataset(args.n, seed=args.seed, size=args.size)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    for it in tqdm(ds, total=len(ds), desc="toy", disable=not args.progress, leave=False):
        img = it["image"].copy()
        for x, y in it["keypoints_2d"]:
            cv2.circle(img, (int(round(x)), int(round(y))), 2, (255, 0, 0), -1, cv2.LINE_AA)
        masks = [
            np.repeat(it[k][..., None], 3, 2).astype(np.uint8) * 255
            for k in ("mask", "mask_occluded")
        ]
        panel = np.hstack([img, *masks])
        ok, buf = cv2.imencode(".png", panel[..., ::-1])
        if not ok:
            raise RuntimeError("cannot encode PNG")
        atomic_write(out / f"{it['index']:06d}.png", buf.tobytes())
        meta = {k: np.asarray(it[k]).tolist() for k in ("K", "R", "t", "keypoints_2d")}
        meta["keypoints_3d"] = ds.keypoints_3d.tolist()
        atomic_write(out / f"{it['index']:06d}.json", json.dumps(meta, indent=1).encode())
    print(f"wrote {len(ds)} samples ({ds!r}) to {out}/")
    return 0
