"""Accuracy of the vote with and without ``refine=True`` on noisy synthetic fields.

σ = 0.5 px Gaussian noise on every pixel and 20 % of the pixels replaced by random distances, on
several kinds of scene (keypoints inside and outside the image). Prints median / 90th-percentile
keypoint errors and writes bench/results/refine.json.

    python bench/refine.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from vote import RESULTS  # bench/vote.py (the script's folder is on sys.path)

import kdfvote
from kdfvote._io import atomic_write
from kdfvote.data.scenes import blob, corrupt, disc, exact_field, stick


def scenes():
    rng = np.random.default_rng(0)
    s = 256
    kps = np.concatenate(
        [rng.uniform(20, 236, (8, 2)), [[-100, 50], [400, 300], [128, -200], [-50, -50]]]
    )
    axis = np.array([[40, 60], [100, 103.3], [160, 146.7], [220, 190]], float)
    yield "disc r=60", disc(s, s, (128, 128), 60), kps
    yield "blob", blob(s, s, rng), kps
    yield "stick 5 px wide", stick(s, s, (40, 60), (220, 190), 2.5), kps
    yield "stick, kps on axis", stick(s, s, (40, 60), (220, 190), 2.5), axis
    yield (
        "640x480 blob",
        blob(480, 640, rng),
        np.concatenate([rng.uniform(0, [640, 480], (8, 2)), [[-300, 200], [900, -100]]]),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args(argv)
    rows = []
    print(
        f"{'scene':<20} {'voters':>7} {'median px':>10} {'refined':>8} {'p90 px':>8} {'refined':>8}"
    )
    for name, mask, kps in scenes():
        h, w = mask.shape
        kdf = exact_field(kps, h, w)
        plain, refined = [], []
        for seed in range(args.seeds):
            noisy = corrupt(kdf, np.random.default_rng(seed))
            for out, ref in ((plain, False), (refined, True)):
                r = kdfvote.vote(noisy, mask, seed=seed, refine=ref)
                out.append(np.linalg.norm(r.keypoints - kps, axis=1))
        plain, refined = np.concatenate(plain), np.concatenate(refined)
        row = {
            "scene": name,
            "voters": int(min(mask.sum(), 4096)),
            "median": float(np.median(plain)),
            "median_refined": float(np.median(refined)),
            "p90": float(np.percentile(plain, 90)),
            "p90_refined": float(np.percentile(refined, 90)),
        }
        rows.append(row)
        print(
            f"{name:<20} {row['voters']:>7} {row['median']:10.3f} {row['median_refined']:8.3f} "
            f"{row['p90']:8.3f} {row['p90_refined']:8.3f}"
        )
    atomic_write(RESULTS / "refine.json", json.dumps({"seeds": args.seeds, "rows": rows}, indent=2))
    print(f"wrote {RESULTS / 'refine.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
