"""Maintainers: an LM-O model's keypoints and masks, on held-out renders and on the real crops.

    python tools/lmo_probe.py [MODEL] [--root ../shared/data/lmo] [--backgrounds DIR] \
        [--synthetic 160] [--every 3] [--json FILE]

MODEL is a training checkpoint (``runs/lmo/checkpoint.pt``) or ``lmo``, the shipped model (the
default). Between training and ``kdfvote eval`` this is the quick look at what moved:

- synthetic: ``--synthetic`` crops rendered with the model's own training recipe (read from its
  checkpoint) over the photographs in ``--backgrounds``, which should be ones it did not train
  over (``tools/train_gpu.py --stage`` holds out every eighth);
- real: every ``--every``-th BOP'19 target of ``--root``, cut around its ``bbox_visib`` as
  ``kdfvote eval --boxes gt`` cuts it.

For each crop: the median distance of the 9 voted keypoints from the true ones (px of the 128 px
crop, over the keypoints the vote found; the plain keypoints, so a symmetric object such as the
eggbox may read far off in a pose ADD-S accepts) and the IoU of the predicted mask with the
visible one (``mask_visib`` for real crops). A crop where the network finds no object pixel, or
the vote no keypoint, counts as missed (error infinite). The last column ("true mask") votes the
same fields over the true visible mask instead of the predicted one: what the fields give with a
perfect segmentation. "spread" is the voted constellation's size against the true one (the
median over the crops of the least-squares slope of their offsets from their centroid; under 1
the object reads smaller, so farther): its inverse on held-out renders is the shipped model's
``keypoint_scale`` (``tools/ship_lmo.py --keypoint-scale``). Prints the medians, the share
within 5 px and per object, and writes them as JSON. Nothing is trained here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load(model):
    """{obj_id: PoseEstimator} for the shipped model, a checkpoint or a loaded network, and its
    training config."""
    from kdfvote.pipeline import PoseEstimator
    from kdfvote.weights import PRETRAINED_OBJECTS

    ids = list(PRETRAINED_OBJECTS["lmo"])
    if model == "lmo":
        base = PoseEstimator.pretrained("lmo", obj_id=ids[0])
    elif isinstance(model, str):
        base = PoseEstimator.from_checkpoint(model, obj_id=ids[0])
    else:
        base = PoseEstimator(model, obj_id=ids[0], runtime="torch")
    meta = base.model.checkpoint_meta if hasattr(base.model, "checkpoint_meta") else {}
    meta = meta or base.network.checkpoint_meta
    return {i: base.for_object(i) for i in ids}, dict(meta["config"])


def voted(est, pred, mask: np.ndarray) -> np.ndarray | None:
    """The keypoints voted over ``mask``, as voted (no ``keypoint_scale``; None: no mask)."""
    return np.asarray(est.vote(pred, mask).keypoints, np.float64) if mask.any() else None


def keypoint_error(kp: np.ndarray | None, true: np.ndarray) -> float:
    """Median px distance of voted keypoints from ``true`` (inf: none found)."""
    if kp is None:
        return float("inf")
    err = np.hypot(*(kp - true).T)
    err = err[np.isfinite(err)]  # a keypoint with under 3 voters is NaN; PnP goes on without it
    return float(np.median(err)) if err.size else float("inf")


def spread(kp: np.ndarray | None, true: np.ndarray) -> float:
    """How large the voted constellation is against the true one: the least-squares slope of
    the voted keypoints' offsets from their centroid on the true ones' (1: the same size; NaN:
    under 3 found). :func:`kdfvote.pipeline.spread_keypoints` by its inverse undoes it."""
    if kp is None:
        return float("nan")
    found = np.isfinite(kp).all(axis=1)
    if found.sum() < 3:
        return float("nan")
    dp, dq = kp[found] - kp[found].mean(0), true[found] - true[found].mean(0)
    return float((dp * dq).sum() / max((dq * dq).sum(), 1e-9))


def crop_result(est, pred, crop_K, R, t, visible: np.ndarray) -> dict[str, float]:
    """One crop: the keypoint error over the predicted mask and over the true visible one (what
    the fields alone give), and the mask IoU."""
    from kdfvote.geometry import project

    mask = pred.mask[0] > est.mask_threshold
    inter, union = np.logical_and(mask, visible).sum(), np.logical_or(mask, visible).sum()
    true = project(est.keypoints_3d, crop_K, R, t)
    kp = voted(est, pred, mask)
    return {
        "error": keypoint_error(kp, true),
        "error_true_mask": keypoint_error(voted(est, pred, visible), true),
        "iou": float(inter / union) if union else 0.0,
        "spread": spread(kp, true),
    }


def synthetic(estimators, config: dict, root: Path, backgrounds: Path, n: int) -> list[dict]:
    from tqdm import tqdm

    from kdfvote.training import TrainConfig
    from kdfvote.training.mesh_source import mesh_source

    recipe = {**config, "dataset_size": n, "seed": 999, "pretrained": None, "resume": None}
    recipe["meshes"] = [str(root / "models" / Path(m).name) for m in config["meshes"]]
    recipe["backgrounds"] = str(backgrounds)
    crops = mesh_source(TrainConfig.from_dict(recipe).validate())
    rows = []
    for i in tqdm(range(len(crops)), desc="synthetic crops", unit="crop"):
        item = crops[i]
        est = estimators[int(item["obj_id"])]
        pred = est.network.predict_fields(item["image"], **est._net_kwargs())  # as it estimates
        res = crop_result(est, pred, item["K"], item["R"], item["t"], item["mask"] > 0)
        rows.append({"obj_id": int(item["obj_id"]), **res})
    return rows


def real(estimators, root: Path, every: int) -> list[dict]:
    from tqdm import tqdm

    from kdfvote.data.augment import warp_item
    from kdfvote.data.bop import BOPDataset

    ds = BOPDataset(root, targets="test_targets_bop19.json")
    rows = []
    for i in tqdm(range(0, len(ds), every), desc="real crops", unit="crop"):
        item = ds[i]
        est = estimators.get(int(item["obj_id"]))
        if est is None or item.get("bbox_visib") is None:
            continue
        pred, view = est.predict(item["image"], item["K"], roi=item["bbox_visib"])
        size = pred.mask.shape[-1], pred.mask.shape[-2]
        visible = warp_item({"image": item["image"], "mask_visib": item["mask_visib"]},
                            view["crop"], size)["mask_visib"] > 0  # fmt: skip
        res = crop_result(est, pred, view["K"], item["R"], item["t"], visible)
        rows.append({"obj_id": int(item["obj_id"]), **res})
    return rows


def summary(rows: list[dict]) -> dict[str, Any]:
    def stats(sel: list[dict]) -> dict[str, Any]:
        e = np.array([r["error"] for r in sel])
        return {
            "n": len(sel),
            "median_px": float(np.median(e)),
            "median_px_true_mask": float(np.median([r["error_true_mask"] for r in sel])),
            "within_5px": float(100 * np.mean(e < 5)),
            "missed": int(np.sum(~np.isfinite(e))),
            "mask_iou": float(np.mean([r["iou"] for r in sel])),
            "spread": float(np.nanmedian([r["spread"] for r in sel])),
        }

    ids = sorted({r["obj_id"] for r in rows})
    return {
        "all": stats(rows),
        "per_object": {str(i): stats([r for r in rows if r["obj_id"] == i]) for i in ids},
    }


def table(out: dict[str, Any]) -> str:
    """The summaries as a Markdown table, a row per crop set and per object."""
    lines = [
        "| crops | n | median keypoint error | within 5 px | missed | mask IoU | true mask "
        "| spread |",
        "|:--|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for name in ("synthetic", "real"):
        if name not in out:
            continue
        for key, s in [("all", out[name]["all"]), *out[name]["per_object"].items()]:
            label = name if key == "all" else f"  obj {key}"
            lines.append(
                f"| {label} | {s['n']} | {s['median_px']:.1f} px | {s['within_5px']:.1f} % | "
                f"{s['missed']} | {s['mask_iou']:.2f} | {s['median_px_true_mask']:.1f} px | "
                f"{s['spread']:.3f} |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    data = ROOT.parent / "shared" / "data"
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", nargs="?", default="lmo", help="a checkpoint, or lmo (the shipped)")
    p.add_argument("--root", type=Path, default=data / "lmo")
    p.add_argument("--backgrounds", type=Path, default=data / "backgrounds")
    p.add_argument("--synthetic", type=int, default=160, help="rendered crops (0: none)")
    p.add_argument("--every", type=int, default=3, help="every N-th real target (0: none)")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    if a.synthetic < 0 or a.every < 0:
        p.error("--synthetic, --every: expected counts >= 0")
    if a.model != "lmo" and not Path(a.model).is_file():
        p.error(f"MODEL: expected a checkpoint file or 'lmo', got {a.model!r}")
    if a.every and not (a.root / "test_targets_bop19.json").is_file():
        p.error(f"--root: {a.root} holds no test_targets_bop19.json (a BOP LM-O folder)")
    if a.synthetic and not a.backgrounds.is_dir():
        p.error(f"--backgrounds: no such folder: {a.backgrounds}")
    estimators, config = load(a.model)
    out: dict[str, Any] = {"model": a.model}
    if a.synthetic:
        rows = synthetic(estimators, config, a.root, a.backgrounds, a.synthetic)
        out["synthetic"] = summary(rows)
    if a.every:
        out["real"] = summary(real(estimators, a.root, a.every))
    print(table(out))
    if a.json is not None:
        from kdfvote._io import atomic_write

        atomic_write(a.json, json.dumps(out, indent=1))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
