"""Maintainers: the shipped LM-O model on the real frames under other light and other cameras.

    python tools/lmo_conditions.py [--root ../shared/data/lmo] [--limit 30] \
        [--json bench/results/lmo_conditions.json]

``kdfvote eval --pretrained lmo --boxes gt`` on the BOP'19 targets (the first ``--limit`` per
object), each frame as shot and changed the way another user's camera would change it:

- darker / brighter: the pixel values times 0.6 / 1.5 (clipped), an under- or over-exposed shot;
- half / double resolution: the frame resized to 320 x 240 / 1280 x 960 (area / bilinear), its
  K and boxes scaled with it: another sensor behind the same lens.

ADD(-S) is in millimetres whatever the resolution; the 2D projection error is in the changed
frame's pixels (5 px at half resolution is 10 px of the original). Printed as a table and
written as JSON. Nothing is trained on these frames.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _exposure(gain: float) -> Callable[[dict[str, Any]], dict[str, Any]]:
    def change(item: dict[str, Any]) -> dict[str, Any]:
        image = np.asarray(item["image"], np.float32) * gain
        return {**item, "image": np.clip(image, 0, 255).round().astype(np.uint8)}

    return change


def _resolution(factor: float) -> Callable[[dict[str, Any]], dict[str, Any]]:
    import cv2

    def change(item: dict[str, Any]) -> dict[str, Any]:
        image = np.asarray(item["image"])
        h, w = image.shape[:2]
        size = (round(w * factor), round(h * factor))
        interp = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
        out = {**item, "image": cv2.resize(image, size, interpolation=interp)}
        # pixel centres map as u' = f (u + 0.5) - 0.5
        S = np.array([[factor, 0, 0.5 * factor - 0.5], [0, factor, 0.5 * factor - 0.5], [0, 0, 1]])
        out["K"] = S @ np.asarray(item["K"], np.float64)
        for key in ("bbox", "bbox_visib"):
            if item.get(key) is not None:
                out[key] = [float(v) * factor for v in item[key]]
        return out

    return change


CONDITIONS: dict[str, Callable[[dict[str, Any]], dict[str, Any]] | None] = {
    "as shot": None,
    "darker (x0.6)": _exposure(0.6),
    "brighter (x1.5)": _exposure(1.5),
    "half resolution (320 x 240)": _resolution(0.5),
    "double resolution (1280 x 960)": _resolution(2.0),
}


def run(root: Path, limit: int | None) -> dict[str, dict[str, Any]]:
    """{condition: the ``kdfvote eval --json`` summary} of the shipped model."""
    from kdfvote.data.bop import BOPDataset
    from kdfvote.evaluation.run import evaluate, summarize
    from kdfvote.pipeline import PoseEstimator
    from kdfvote.weights import PRETRAINED_OBJECTS

    ids = list(PRETRAINED_OBJECTS["lmo"])
    first = PoseEstimator.pretrained("lmo", obj_id=ids[0])
    # as kdfvote eval runs it (--silhouette): each pose's depth fitted to its BOP model
    models = root / "models"
    estimators = {i: first.for_object(i).with_mesh(models / f"obj_{i:06d}.ply") for i in ids}

    class Changed(BOPDataset):
        change: Callable[[dict[str, Any]], dict[str, Any]] | None = None

        def __getitem__(self, i: int) -> dict[str, Any]:
            item = super().__getitem__(i)
            return item if self.change is None else self.change(item)

    out = {}
    for name, change in CONDITIONS.items():
        ds = Changed(root, targets="test_targets_bop19.json", masks=False)
        ds.change = change
        records = evaluate(estimators, ds, boxes="gt", limit=limit, progress=True)
        out[name] = summarize(records, ids, {"condition": name, "limit": limit})
        m = out[name]["mean"]
        print(
            f"{name}: ADD(-S) {m['add_s_accuracy']:.1f} %, 2D proj. {m['proj_accuracy']:.1f} %, "
            f"depth error {m['depth_error']:+.1f} % (n = {m['n']})",
            flush=True,
        )
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=ROOT.parent / "shared" / "data" / "lmo")
    p.add_argument("--limit", type=int, default=30, help="targets per object (default 30)")
    p.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "lmo_conditions.json")
    a = p.parse_args(argv)
    if a.limit is not None and a.limit < 1:
        p.error(f"--limit: expected a count >= 1, got {a.limit}")
    if not (a.root / "test_targets_bop19.json").is_file():
        p.error(f"--root: {a.root} holds no test_targets_bop19.json (a BOP LM-O folder)")
    results = run(a.root, a.limit)
    print("\n| condition | ADD(-S) | 2D proj. 5 px | depth error (median) |\n|:--|--:|--:|--:|")
    for name, s in results.items():
        m = s["mean"]
        print(
            f"| {name} | {m['add_s_accuracy']:.1f} | {m['proj_accuracy']:.1f} | "
            f"{m['depth_error']:+.1f} % |"
        )
    from kdfvote._io import atomic_write

    atomic_write(a.json, json.dumps(results, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
