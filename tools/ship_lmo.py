"""Maintainers: turn an LM-O training checkpoint (one network, eight objects, trained on renders
of their meshes only) into the shipped ``pretrained/lmo.pt`` and ``lmo.onnx``.

    python tools/ship_lmo.py runs/lmo3/checkpoint.pt --log runs/lmo/metrics.jsonl \
        runs/lmo2/metrics.jsonl runs/lmo3/metrics.jsonl
    python tools/ship_lmo.py runs/lmo6/checkpoint.pt --continues python/kdfvote/pretrained/lmo.pt \
        --log runs/lmo6/metrics.jsonl     # the earlier runs' facts from the shipped weights

0. with ``--average CKPT ...``: the weights are the average of CHECKPOINT's and those, uniform
   or with ``--weights`` (a "model soup" of runs that continued the same weights: tensor by
   tensor, BatchNorm's running statistics too; weights without the amodal head join with it
   started from their segmentation), recorded in ``meta["trained"]["averaged"]``;
1. writes the weights (:func:`kdfvote.weights.save_weights`, float16; the network has no tensor
   large enough for int8) with the training facts in ``meta["trained"]`` (steps, images, wall time
   from the log, the data: meshes, photographs, pose ranges);
2. with ``--keypoint-scale HELD_OUT``: renders ``--scale-crops`` crops of the network's own
   training recipe over the photographs in HELD_OUT (ones it did not train over), measures how
   much smaller the voted keypoints spread than the true ones (``tools/lmo_probe.py``'s
   "spread") and stores its inverse as ``meta["vote"]["keypoint_scale"]``, which
   :class:`kdfvote.pipeline.PoseEstimator` applies before the pose (no LM-O frame is read);
3. with ``--views N``: stores ``meta["vote"]["views"]``, the crops each estimate reads and
   averages (:class:`kdfvote.pipeline.PoseEstimator` ``views``), as ``tools/lmo_views.py`` chose
   it on held-out renders;
4. with ``--silhouette-fit FIT``: stores ``meta["vote"]["silhouette_fit"]``, what the silhouette
   fit moves where a user gives the mesh (``"depth"`` or ``"pose"``,
   :class:`kdfvote.pipeline.PoseEstimator` ``silhouette_fit``), as ``tools/lmo_views.py --fits``
   chose it on held-out renders;
5. exports the same numbers to ONNX (``tools/export_pretrained.py``), checked against torch.

No LM-O frame is read here: the vote keeps the limit the network was trained with. The shipped
model is measured on the frames by ``kdfvote eval --pretrained lmo`` (docs/evaluation.md).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def earlier_facts(path: Path | None) -> dict:
    """The ``trained`` facts of the weights the logged runs started from (``--continues``):
    steps, steps per run, images and hours that no log on this machine may still hold."""
    if path is None:
        return {}
    from kdfvote.checkpoint import read_file

    # only the metadata: a shipped .pt may keep its tensors in the .onnx file beside it
    obj = read_file(path)
    meta = (obj.get("meta") or {}) if isinstance(obj, dict) else {}
    trained = meta.get("trained") or {}
    if not trained.get("steps_per_run"):
        raise SystemExit(f"--continues: {path} records no training runs (meta['trained'])")
    return trained


def training_facts(meta: dict, logs: list[Path] | None, earlier: dict | None = None) -> dict:
    """What ``meta["trained"]`` records: steps and time summed over the runs' logs (a first run
    and those that started from its weights, in order) after the ``earlier`` runs' facts, the
    data and its stated ranges."""
    sys.path.insert(0, str(ROOT / "tools"))
    from ship_swab import log_facts

    from kdfvote.data.backgrounds import PhotoBackgrounds

    config = meta.get("config") or {}
    batch = int(config.get("batch_size", 0))
    from_log = log_facts(logs, batch)
    before = earlier or {}
    steps = int(from_log.get("steps") or meta.get("step") or 0)
    runs = from_log.get("steps_per_run", [steps])
    images = int(from_log.get("images") or batch * steps)
    hours = from_log.get("train_hours_from_log", 0.0)
    photos = config.get("backgrounds")
    n_photos = len(PhotoBackgrounds(photos)) if photos and Path(photos).is_dir() else 0
    if not n_photos:  # trained elsewhere (tools/train_gpu.py): the count the last weights recorded
        n_photos = int(((meta.get("trained") or {}).get("photographs")) or 0)
    return {
        "steps": int(before.get("steps", 0)) + steps,
        "steps_per_run": [*before.get("steps_per_run", []), *runs],
        "images": int(before.get("images", 0)) + images,
        "wall_h": round(float(before.get("wall_h", 0.0)) + hours, 2),
        "data": f"renders of the eight LM-O meshes (models/) over {n_photos} real photographs "
        "(of shared/data/backgrounds), poses from stated ranges; no LM-O or LINEMOD frame",
        "photographs": n_photos,
        "distance_mm": config.get("distance"),
        "inplane_deg": config.get("inplane_deg", 180.0),
        "min_elevation_deg": config.get("min_elevation_deg", 0.0),
        # the last run's jitter (None: photometric's defaults); earlier runs are in the docs
        "photometric": config.get("photometric"),
        "sensor_resolution": bool(config.get("sensor_resolution", False)),
        "input_size": config.get("input_size"),
        "machine": f"{platform.machine()}, 2 CPU cores, float32",
    }


def average_into(model, paths: list[str], weights: list[float] | None = None) -> list[float]:
    """``model``'s weights become the weighted mean of its own and those of ``paths``
    (checkpoints or weights files such as the shipped ``lmo.pt``); ``weights`` has one entry per
    network, the model's first, uniform when ``None``. Returns the weights used, summing to 1.

    Each file is loaded into a copy of ``model`` (``load_pretrained``), so one without the amodal
    head joins with its head started from its segmentation; every other tensor must be there with
    the model's shape. Integer tensors, such as BatchNorm's step counts, stay the model's.
    """
    import copy
    import math

    import torch

    n = len(paths) + 1
    w = [1.0 / n] * n if weights is None else [float(x) for x in weights]
    if len(w) != n or not all(math.isfinite(x) and x >= 0 for x in w) or sum(w) <= 0:
        raise SystemExit(f"--weights: expected {n} non-negative numbers, got {weights}")
    w = [x / sum(w) for x in w]
    state = model.state_dict()
    floats = [k for k, v in state.items() if v.is_floating_point()]
    total = {k: state[k].double() * w[0] for k in floats}
    # a head that load_pretrained starts from the segmentation, when the file has none
    derived = {k for k in state if k.startswith("amodal_head.")}
    for path, wi in zip(paths, w[1:], strict=True):
        other = copy.deepcopy(model)
        try:
            loaded = set(other.load_pretrained(path))
        except (ValueError, RuntimeError) as e:
            raise SystemExit(f"--average: {path}: {e}") from e
        missing = sorted(set(state) - loaded - derived)
        if missing:
            raise SystemExit(
                f"--average: {path} is not the same network: {len(missing)} tensors missing or "
                f"of another shape, e.g. {missing[:3]}"
            )
        theirs = other.state_dict()
        for k in floats:
            total[k] += theirs[k].double() * wi
    with torch.no_grad():
        model.load_state_dict({**state, **{k: v.to(state[k].dtype) for k, v in total.items()}})
    return w


def keypoint_scale(model, root: Path, backgrounds: Path, n: int) -> float:
    """The inverse of the voted keypoints' median spread (``tools/lmo_probe.py``) on ``n``
    renders of ``model``'s training recipe over ``backgrounds``."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "tools"))
    from lmo_probe import load, synthetic

    estimators, config = load(model)
    rows = synthetic(estimators, config, root, backgrounds, n)
    return round(1.0 / float(np.nanmedian([r["spread"] for r in rows])), 4)


def portable(config: dict) -> dict:
    """The run's config with each absolute path cut to its last two parts
    (``/work/runs/lmo4`` -> ``runs/lmo4``): the shipped file records what trained it, not the
    folders of the machine it trained on."""

    def cut(v):
        if isinstance(v, list):
            return [cut(x) for x in v]
        if isinstance(v, str) and Path(v).is_absolute():
            return str(Path(*Path(v).parts[-2:]))
        return v

    return {k: cut(v) for k, v in config.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument(
        "--log", type=Path, nargs="+", default=None, help="the runs' metrics.jsonl, in order"
    )
    p.add_argument(
        "--continues",
        type=Path,
        default=None,
        metavar="WEIGHTS",
        help="the shipped weights the first logged run started from (its recorded runs come "
        "first; read before --out is replaced, so run once per new run)",
    )
    p.add_argument("--out", type=Path, default=ROOT / "python/kdfvote/pretrained/lmo.pt")
    p.add_argument(
        "--keypoint-scale",
        type=Path,
        default=None,
        metavar="HELD_OUT",
        help="measure the keypoint_scale on renders over these photographs (held out from "
        "training) and store it with the weights",
    )
    p.add_argument("--scale-crops", type=int, default=160, help="renders for --keypoint-scale")
    p.add_argument(
        "--average",
        nargs="+",
        default=[],
        metavar="CKPT",
        help="average CHECKPOINT's weights with these (checkpoints or weights files of the same "
        "network, continued from the same weights; one without the amodal head joins with its "
        "head started from its segmentation)",
    )
    p.add_argument(
        "--weights",
        type=float,
        nargs="+",
        default=None,
        metavar="W",
        help="with --average: one weight per network, CHECKPOINT's first (uniform by default)",
    )
    p.add_argument("--views", type=int, default=None, help="crops per estimate to store (1-9)")
    p.add_argument("--silhouette-fit", default=None, help="the fit to store: depth or pose")
    p.add_argument("--root", type=Path, default=ROOT.parent / "shared/data/lmo",
                   help="the folder of models/ for --keypoint-scale")  # fmt: skip
    args = p.parse_args(argv)
    if args.keypoint_scale is not None and not args.keypoint_scale.is_dir():
        p.error(f"--keypoint-scale: no such folder: {args.keypoint_scale}")
    from kdfvote.pipeline import SILHOUETTE_FITS, VIEW_SHIFTS

    if args.silhouette_fit not in (None, *SILHOUETTE_FITS):
        p.error(f"--silhouette-fit: expected one of {SILHOUETTE_FITS}, got {args.silhouette_fit!r}")
    if args.views is not None and not 1 <= args.views <= len(VIEW_SHIFTS) + 1:
        p.error(f"--views: expected a count in 1-{len(VIEW_SHIFTS) + 1}, got {args.views}")
    if args.weights is not None and len(args.weights) != len(args.average) + 1:
        p.error(
            f"--weights: expected {len(args.average) + 1} weights (CHECKPOINT and each --average), "
            f"got {len(args.weights)}"
        )
    if args.scale_crops < 8:
        p.error(f"--scale-crops: expected at least 8 renders, got {args.scale_crops}")
    earlier = earlier_facts(args.continues)
    from kdfvote.model import load_model
    from kdfvote.weights import save_weights

    model = load_model(args.checkpoint)
    if args.average:
        used = average_into(model, args.average, args.weights)
    meta = dict(model.checkpoint_meta)
    meta["object"] = dict(meta["object"], name="lmo")
    meta["trained"] = training_facts(meta, args.log, earlier)
    if args.average:
        names = [args.checkpoint, *args.average]
        meta["trained"]["averaged"] = [str(Path(*Path(n).parts[-2:])) for n in names]
        if args.weights is not None:
            meta["trained"]["averaged_weights"] = used
    if args.keypoint_scale is not None:
        scale = keypoint_scale(model, args.root, args.keypoint_scale, args.scale_crops)
        meta["vote"] = {**(meta.get("vote") or {}), "keypoint_scale": scale}
        print(
            f"keypoint_scale {scale} (from {args.scale_crops} renders over {args.keypoint_scale})"
        )
    if args.views is not None:
        meta["vote"] = {**(meta.get("vote") or {}), "views": args.views}
    if args.silhouette_fit is not None:
        meta["vote"] = {**(meta.get("vote") or {}), "silhouette_fit": args.silhouette_fit}
    meta["config"] = portable(meta.get("config") or {})
    save_weights(args.out, model, meta, int8=False)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")
    json.dump(meta["trained"], sys.stdout, indent=1)
    sys.stdout.write("\n")
    sys.path.insert(0, str(ROOT / "tools"))
    from export_pretrained import export_one

    print("wrote", export_one("lmo", args.out))  # beside --out, from the weights just written
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
