"""Maintainers: how close must the LM-O model's keypoints be for the ADD(-S) bar?

    python tools/lmo_keypoint_budget.py [--root ../shared/data/lmo] [--every 1] \
        [--errors 1 2 3 4 6 8 12 22] [--mark "real crops=22.4" ...] \
        [--out docs/images/lmo_keypoint_budget.png]

The shipped model's 3D keypoints of each BOP'19 target, projected by its ground-truth pose into
the 128 px crop the estimator cuts around the visible box, moved by isotropic Gaussian noise whose
median 2D error is ``e`` px (the unit of the learning curve in docs/evaluation.md), then fitted
with the estimator's PnP (RANSAC, 3 px): the ADD(-S) accuracy that keypoints of that error give,
per object and averaged, printed as a table and drawn as a curve beside the 30 % bar, with the
model's own errors (``--mark``) as vertical lines. No network runs; the noise is seeded.
"""

from __future__ import annotations

import argparse
import io
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CROP = 128  # the shipped model's input size


def accuracies(root: Path, errors: list[float], every: int, seed: int = 0) -> dict:
    """{error: {obj_id: ADD(-S) accuracy in percent}} over every ``every``-th target."""
    from tqdm import tqdm

    from kdfvote.data.augment import crop_around
    from kdfvote.data.bop import BOPDataset
    from kdfvote.evaluation.metrics import LMO_SYMMETRIC_IDS, add_s
    from kdfvote.evaluation.run import gt_box
    from kdfvote.geometry import project
    from kdfvote.geometry.pnp import solve_pnp
    from kdfvote.pipeline import PoseEstimator

    ds = BOPDataset(root, targets="test_targets_bop19.json", masks=False)
    est = PoseEstimator.pretrained("lmo", obj_id=1)
    rng = np.random.default_rng(seed)
    hits: dict[float, dict[int, list[bool]]] = {e: defaultdict(list) for e in errors}
    for i in tqdm(range(0, len(ds), every), desc="targets", unit="target"):
        it = ds[i]
        obj = int(it["obj_id"])
        kp3 = est.for_object(obj).keypoints_3d
        box = gt_box(it)[0]  # the evaluation's oracle box
        if box[2] <= 0 or box[3] <= 0:  # not visible at all: no crop, counts as wrong
            for e in errors:
                hits[e][obj].append(False)
            continue
        crop = crop_around(
            {"image": it["image"], "K": it["K"], "bbox": box},
            CROP,
            None,
            scale_range=(1.3, 1.3),
            jitter=0.0,
        )
        truth = project(kp3, crop["K"], it["R"], it["t"])
        points, diameter = ds.model_points(obj), ds.diameter(obj)
        for e in errors:
            # per-coordinate sigma of a 2D error whose median (Rayleigh) is e
            noisy = truth + rng.normal(0.0, e / np.sqrt(2.0 * np.log(2.0)), truth.shape)
            try:
                R, t = solve_pnp(kp3, noisy, crop["K"], ransac=True, ransac_threshold=3.0)
            except RuntimeError:  # RANSAC found no consensus: a failed estimate
                hits[e][obj].append(False)
                continue
            err = add_s(R, t, it["R"], it["t"], points, symmetric=obj in LMO_SYMMETRIC_IDS)
            hits[e][obj].append(bool(err < 0.1 * diameter))
    return {
        e: {o: 100.0 * float(np.mean(v)) for o, v in sorted(by_obj.items())}
        for e, by_obj in hits.items()
    }


def picture(table: dict, out: Path, names: Mapping[int, str], marks: dict[str, float]) -> None:
    """ADD(-S) against the keypoint error: the mean, each object faint, the 30 % bar, the
    marked errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kdfvote._io import atomic_write

    errors = sorted(table)
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=120)
    for o in next(iter(table.values())):
        ax.plot(errors, [table[e][o] for e in errors], lw=0.8, alpha=0.45, label=names.get(o, o))
    mean = [np.mean(list(table[e].values())) for e in errors]
    ax.plot(errors, mean, "k-o", lw=2.2, ms=4, label="mean")
    ax.axhline(30.0, color="tab:red", ls="--", lw=1)
    ax.text(errors[-1], 31.5, "issue's bar: 30 %", color="tab:red", ha="right", fontsize=8)
    for label, px in marks.items():
        ax.axvline(px, color="tab:blue", ls=":", lw=1)
        ax.text(px, 60, f"{label} \n{px:g} px ", color="tab:blue", fontsize=8, ha="right")
    ax.set_xlabel(f"median keypoint error, px of the {CROP} px crop")
    ax.set_ylabel("ADD(-S) accuracy, %")
    ax.set_ylim(0, 100)
    ax.set_title("LM-O targets: ground-truth keypoints + noise, through PnP", fontsize=10)
    ax.legend(fontsize=7, ncol=3, frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(out, buf.getvalue())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=ROOT.parent / "shared" / "data" / "lmo")
    p.add_argument("--every", type=int, default=1, help="every N-th target (default 1: all)")
    p.add_argument("--errors", type=float, nargs="+", default=[1, 2, 3, 4, 6, 8, 12, 22])
    p.add_argument(
        "--mark",
        action="append",
        default=[],
        metavar="LABEL=PX",
        help="a median error to draw as a vertical line (the model's own), repeatable",
    )
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "lmo_keypoint_budget.png")
    args = p.parse_args(argv)
    if args.every < 1:
        p.error(f"--every: expected a positive integer, got {args.every}")
    if not args.errors or min(args.errors) < 0:
        p.error(f"--errors: expected non-negative pixel errors, got {args.errors}")
    if not (args.root / "test_targets_bop19.json").is_file():
        p.error(f"--root: expected a BOP dataset with test_targets_bop19.json, got {args.root}")
    marks = {}
    for m in args.mark:
        label, _, px = m.rpartition("=")
        try:
            marks[label or m] = float(px)
        except ValueError:
            p.error(f"--mark: expected LABEL=PX with PX a number, got {m!r}")
    table = accuracies(args.root, sorted(set(args.errors)), args.every)
    from kdfvote.evaluation.report import LMO_OBJECTS as names

    objs = list(next(iter(table.values())))
    print("| median error (px) | " + " | ".join(names.get(o, str(o)) for o in objs) + " | mean |")
    print("|--:|" + "--:|" * (len(objs) + 1))
    for e, row in table.items():
        cells = " | ".join(f"{row[o]:.0f}" for o in objs)
        print(f"| {e:g} | {cells} | {np.mean(list(row.values())):.1f} |")
    picture(table, args.out, names, marks)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
