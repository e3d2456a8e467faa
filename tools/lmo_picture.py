"""Maintainers: the README's picture of real LM-O frames posed by the shipped "lmo" model.

    python tools/lmo_picture.py [--root ../shared/data/lmo] [--frames 3 36 64 119] \
        [--out docs/images/lmo_poses.png]

Each frame: every annotated LM-O object posed from its visible box (oracle boxes, as in the
table), the ground truth filled and the estimate outlined (``kdfvote.viz``), one panel per frame
with the frame id and how many objects were within ADD(-S) 10 %.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=ROOT.parent / "shared" / "data" / "lmo")
    p.add_argument("--frames", type=int, nargs="+", default=[3, 36, 64, 119])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "lmo_poses.png")
    args = p.parse_args(argv)
    from kdfvote import viz
    from kdfvote.data.bop import BOPDataset
    from kdfvote.evaluation.metrics import LMO_SYMMETRIC_IDS, add_s
    from kdfvote.pipeline import PoseEstimator

    ds = BOPDataset(args.root)
    est = PoseEstimator.pretrained("lmo", obj_id=1)
    by_frame = defaultdict(list)
    for i in range(len(ds)):
        scene, im, gt = ds.key(i)
        if im in args.frames:
            by_frame[im].append(i)
    panels = []
    for im in sorted(by_frame):
        items = [ds[i] for i in by_frame[im]]
        img, good, n = items[0]["image"], 0, 0
        for it in items:
            o = it["obj_id"]
            if o not in est.model.obj_ids or it["bbox_visib"][2] <= 0:
                continue
            n += 1
            mesh = ds.mesh(o)
            img = viz.fill_silhouette(
                img, viz.silhouette(mesh, it["K"], it["R"], it["t"], 480, 640)
            )
            try:
                # as kdfvote eval runs it (--silhouette): the depth fitted to the model
                one = est.for_object(o).with_mesh(mesh)
                pose = one.estimate(it["image"], it["K"], roi=it["bbox_visib"])
            except ValueError:
                continue
            img = viz.draw_outline(img, viz.silhouette(mesh, it["K"], pose.R, pose.t, 480, 640))
            sym = o in LMO_SYMMETRIC_IDS
            err = float(add_s(pose.R, pose.t, it["R"], it["t"], ds.model_points(o), symmetric=sym))
            good += err < 0.1 * ds.diameter(o)
        img = viz.draw_legend(img, [(viz.TRUTH, "truth"), (viz.ESTIMATE, "estimate", "outline")])
        panels.append(viz.titled(img, f"LM-O frame {im}: {good}/{n} objects within ADD(-S) 10 %"))
    out = viz.save_png(args.out, viz.grid(panels, cols=2))
    print("wrote", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
