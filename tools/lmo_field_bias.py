"""Maintainers: how the LM-O model's distance fields err, by the distance they should read.

    python tools/lmo_field_bias.py [--root ../shared/data/lmo] [--backgrounds DIR] [--n 48] \
        [--out docs/images/lmo_field_bias.png]

Renders ``--n`` crops of the eight LM-O meshes the way the shipped model was trained (the
recipe in its checkpoint: LINEMOD camera, 500-1300 mm, in-plane within 45 degrees), over the
photographs in ``--backgrounds`` (pass a folder the model did not train over), runs the shipped
network on each and compares its distances with the true ones (each object pixel's distance to
the projected keypoint, px of the 128 px crop), in bands of the true distance up to the 64 px the
fields are trained within. It prints the median and mean signed error per band and draws the
median against the true distance. No LM-O frame is read.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BANDS = [(0, 8), (8, 16), (16, 24), (24, 32), (32, 40), (40, 48), (48, 56), (56, 64)]


def signed_errors(root: Path, backgrounds: Path, n: int, seed: int = 999) -> dict:
    """{(lo, hi): signed errors (predicted - true distance, px) of the pixels in that band}."""
    from tqdm import tqdm

    from kdfvote.pipeline import PoseEstimator
    from kdfvote.training import TrainConfig
    from kdfvote.training.mesh_source import mesh_source

    base = PoseEstimator.pretrained("lmo", obj_id=1)
    # the shipped model's own training recipe (camera, depths, in-plane range, input size), with
    # the meshes read from ``root`` and the photographs from ``backgrounds``
    recipe = dict(base.network.checkpoint_meta["config"])
    recipe.update(
        meshes=[str(root / "models" / Path(m).name) for m in recipe["meshes"]],
        backgrounds=str(backgrounds),
        dataset_size=n,
        seed=seed,
        pretrained=None,
        resume=None,
    )
    crops = mesh_source(TrainConfig.from_dict(recipe).validate())
    out: dict[tuple[int, int], list[np.ndarray]] = {b: [] for b in BANDS}
    for i in tqdm(range(len(crops)), desc="crops", unit="crop"):
        item = crops[i]
        est = base.for_object(int(item["obj_id"]))
        pred = est.network.predict_fields(item["image"], **est._net_kwargs())  # as it estimates
        ys, xs = np.nonzero(np.asarray(item["mask"]) > 0)
        for k, (u, v) in enumerate(np.asarray(item["keypoints_2d"])):
            true = np.hypot(xs - u, ys - v)
            err = np.asarray(pred.distances[0, k])[ys, xs] - true
            for lo, hi in BANDS:
                sel = (true >= lo) & (true < hi)
                out[(lo, hi)].append(err[sel])
    return {b: np.concatenate(v) if v else np.zeros(0) for b, v in out.items()}


def picture(errors: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kdfvote._io import atomic_write

    mid = [0.5 * (lo + hi) for lo, hi in errors]
    q = {
        p: [np.percentile(e, p) if e.size else np.nan for e in errors.values()]
        for p in (25, 50, 75)
    }
    fig, ax = plt.subplots(figsize=(5.5, 3.4), dpi=120)
    ax.axhline(0, color="0.6", lw=0.8)
    ax.fill_between(mid, q[25], q[75], color="tab:blue", alpha=0.2, label="quartiles")
    ax.plot(mid, q[50], "o-", color="tab:blue", label="median")
    ax.set_xlabel("true distance to the keypoint, px of the 128 px crop")
    ax.set_ylabel("predicted - true, px")
    ax.set_title("shipped LM-O model on held-out synthetic crops", fontsize=10)
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(out, buf.getvalue())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=ROOT.parent / "shared" / "data" / "lmo")
    p.add_argument(
        "--backgrounds", type=Path, default=ROOT.parent / "shared" / "data" / "backgrounds"
    )
    p.add_argument("--n", type=int, default=48, help="number of crops (default 48)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "lmo_field_bias.png")
    args = p.parse_args(argv)
    if args.n < 1:
        p.error(f"--n: expected a positive integer, got {args.n}")
    if not any((args.root / "models").glob("obj_*.ply")):
        p.error(f"--root: expected a BOP dataset with models/obj_*.ply, got {args.root}")
    if not args.backgrounds.is_dir():
        p.error(f"--backgrounds: no such folder: {args.backgrounds}")
    errors = signed_errors(args.root, args.backgrounds, args.n)
    print("| true distance (px) | median error | mean error | pixels |")
    print("|:--|--:|--:|--:|")
    for (lo, hi), e in errors.items():
        if e.size:
            print(f"| {lo}-{hi} | {np.median(e):+.2f} | {e.mean():+.2f} | {e.size} |")
    picture(errors, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
