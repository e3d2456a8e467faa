"""Maintainers: turn a trained swab checkpoint into the shipped weights file.

    python tools/ship_swab.py runs/swab-distance/checkpoint.pt \
        --log runs/swab-distance/metrics.jsonl [runs/swab-cycle2/metrics.jsonl ...] \
        --out python/kdfvote/pretrained/swab.pt

1. picks the distance vote's inlier threshold and limit (``--thresholds`` x ``--max-distances``)
   on the validation split (``SwabDataset.split("val")``, never the test seeds): the pair with
   the most scenes whose reprojected keypoints are all within 5 px, then the lowest median;
2. measures the int8/float16 weights' accuracy on the same split (what users get);
3. writes the weights (:func:`kdfvote.weights.save_weights`, int8) with those settings as the vote's
   defaults (``meta["vote"]``) and the training facts (``meta["trained"]``: steps, images, wall
   time from the logs, summed over a first run and the cycles that went on from its weights, the
   command, the val accuracy).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np


def val_accuracy(est, n: int) -> dict:
    from kdfvote.cli.demo_swab import scene_errors
    from kdfvote.data.toy import SwabDataset

    ds = SwabDataset.split("val", n)
    worst, proj = [], []
    for item in ds:
        try:
            pose = est.estimate(item["image"], item["K"])
        except ValueError:
            worst.append(np.inf)
            proj.append(np.inf)
            continue
        e = scene_errors(pose, item, ds.mesh.vertices, ds.keypoints_3d)
        worst.append(e["reprojected_keypoint_px_max"])
        proj.append(e["proj_px"])
    w, p = np.asarray(worst), np.asarray(proj)
    return {
        "n": n,
        "within_5px": float(np.mean(w < 5)),
        "median_max_px": float(np.median(w)),
        "proj_at_1px": float(np.mean(p < 1)),
        "proj_at_2px": float(np.mean(p < 2)),
        "proj_at_5px": float(np.mean(p < 5)),
        "proj_median_px": float(np.median(p)),
    }


def _batch_size(log: Path, default: int) -> int:
    """The batch of the run that wrote ``log``: its ``config.json`` beside it, else ``default``."""
    config = log.parent / "config.json"
    if config.exists():
        return int(json.loads(config.read_text()).get("batch_size") or default)
    return default


def log_facts(paths: list[Path] | None, batch_size: int) -> dict:
    """Steps, images, final losses and the training time the JSONL logs record, summed over the
    runs (one log per run, in order: a first run and the cycles that started from its weights).
    Each row covers ``window`` steps of the run's batch (from its ``config.json``, else
    ``batch_size``) at ``images_per_s``; a resumed run logs again the steps since its checkpoint,
    so the last row of each step counts."""
    runs = []
    for path in paths or []:
        if path.exists():
            rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
            if rows:
                rows = list({r["step"]: r for r in rows}.values())
                runs.append((rows, _batch_size(path, batch_size)))
    if not runs:
        return {}
    secs = sum(
        r["window"] * batch / max(r["images_per_s"], 1e-9) for rows, batch in runs for r in rows
    )
    return {
        "steps": sum(rows[-1]["step"] for rows, _ in runs),
        "steps_per_run": [rows[-1]["step"] for rows, _ in runs],
        "images": sum(rows[-1]["step"] * batch for rows, batch in runs),
        "final_loss": runs[-1][0][-1]["loss"],
        "final_loss_kdf": runs[-1][0][-1]["loss_kdf"],
        "train_hours_from_log": secs / 3600,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--log", type=Path, nargs="+", default=None, help="the runs' metrics.jsonl, in order"
    )
    ap.add_argument("--n", type=int, default=100, help="validation scenes")
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.4, 0.8, 1.5])
    ap.add_argument(
        "--max-distances",
        type=float,
        nargs="+",
        default=None,
        help="vote limits to try (default: only the one the network was trained with)",
    )
    args = ap.parse_args(argv)

    import torch

    from kdfvote.model import load_model
    from kdfvote.pipeline import PoseEstimator
    from kdfvote.weights import save_weights

    model = load_model(args.checkpoint)
    meta = dict(model.checkpoint_meta)
    field = getattr(model, "field", "distance")
    trained_limit = (meta.get("config") or {}).get("max_distance")
    grid: list[dict] = [{}]
    if field == "distance":
        limits = args.max_distances or [trained_limit]
        grid = [{"threshold": th, "max_distance": md} for th in args.thresholds for md in limits]
    tried = {}
    for kw in grid:
        key = json.dumps(kw, sort_keys=True)
        tried[key] = val_accuracy(PoseEstimator(model, **kw), args.n)
        print(f"{kw}: {tried[key]}", flush=True)
    best = max(tried, key=lambda k: (tried[k]["within_5px"], -tried[k]["median_max_px"]))
    meta["vote"] = json.loads(best)
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "w.pt"
        save_weights(probe, model, meta, int8=True)
        shipped = val_accuracy(PoseEstimator(load_model(probe)), args.n)
    print(f"shipped (int8/float16) weights on val: {shipped}")
    meta["trained"] = {
        **log_facts(args.log, int((meta.get("config") or {}).get("batch_size", 8))),
        "command": (meta.get("command") or []),
        "config": meta.get("config"),
        "val": shipped,
        "val_float32": tried[best],
        "vote_settings_tried": tried,
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, torch {torch.__version__}",
    }
    save_weights(args.out, model, meta, int8=True)
    print(f"wrote {args.out} ({Path(args.out).stat().st_size / 1e6:.1f} MB), vote {meta['vote']}")
    json.dump(meta["trained"], sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
