"""``kdfvote eval``: score checkpoints (or ground-truth fields) on a BOP split and write the
paper's table, a summary JSON and the BOP results CSV (:mod:`kdfvote.evaluation.run` does the work).

Under ``torchrun`` the frames are sharded by rank, the per-rank CSVs merged and the records
gathered by rank 0, which alone writes the report.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from .._usage import UsageError
from . import _extras
from ._args import (
    add_no_progress,
    add_silhouette_fit,
    add_views,
    positive_int,
    with_silhouette_fit,
    with_views,
)

# BOP images, masks, meshes and the bar (OpenCV, trimesh, tqdm: in [onnx] as in [geometry]);
# checkpoints and --workers add torch, ONNX files onnxruntime: see _check_extras
EXTRAS: tuple[str, ...] = ()


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..evaluation.run import FIELD_SOURCES

    p.add_argument(
        "checkpoints",
        nargs="*",
        help="one checkpoint (or exported .onnx model) per "
        "object (its name or obj_id is read from the checkpoint, or give OBJ_ID=PATH); "
        "not needed with --pretrained or --fields gt|noisy",
    )
    p.add_argument(
        "--pretrained",
        action="append",
        default=[],
        metavar="NAME[=OBJ_ID]",
        help="a model shipped with the package (kdfvote.weights.PRETRAINED): NAME=OBJ_ID poses "
        "object OBJ_ID with a one-object model (repeat for several); a model of several "
        "objects (lmo) poses each of them, or NAME=OBJ_ID one; runs through onnxruntime "
        "without torch",
    )
    p.add_argument("--bop", required=True, help="BOP dataset root (with models/ and the split)")
    p.add_argument(
        "--silhouette",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="--fields model: fit each pose (its depth, or all of it: --silhouette-fit) to the "
        "silhouette of the object's BOP model against the network's mask (kdfvote.silhouette)",
    )
    add_views(p, "--fields model: ")
    add_silhouette_fit(p, "--fields model: ")
    p.add_argument("--split", default="test")
    p.add_argument(
        "--targets",
        default=None,
        help="BOP targets file (e.g. ROOT/test_targets_bop19.json): exactly those instances",
    )
    p.add_argument(
        "--fields",
        choices=FIELD_SOURCES,
        default="model",
        help="model: the checkpoints; gt: GT fields voted over the visible masks (no "
        "checkpoint); noisy: GT fields + noise (--noise-sigma, --noise-outliers)",
    )
    p.add_argument(
        "--boxes",
        choices=["gt", "none"],
        default="gt",
        help="--fields model: the annotation's boxes (oracle), or none: a crop network finds "
        "each object by scanning the whole image; --detections overrides",
    )
    p.add_argument(
        "--detections",
        default=None,
        help="BOP default-detections JSON (best detection per image and object)",
    )
    p.add_argument(
        "--all-detections",
        action="store_true",
        help="with --detections: every detection, not only the best (multi-instance)",
    )
    p.add_argument("--obj-ids", default=None, help="comma-separated objects to evaluate")
    p.add_argument("--noise-sigma", type=float, default=1.0, help="--fields noisy: px")
    p.add_argument(
        "--noise-outliers",
        type=float,
        default=0.1,
        help="--fields noisy: fraction of uniform outliers",
    )
    p.add_argument(
        "--limit", type=positive_int, default=None, help="instances per object at most (>= 1)"
    )
    p.add_argument("--out", default="eval/lmo", help="report path stem (.md, .json, .records.json)")
    p.add_argument("--csv", default=None, help="BOP results CSV to write")
    p.add_argument("--json", default=None, help="summary JSON to write (objects, mean, settings)")
    p.add_argument("--workers", type=int, default=0, help="DataLoader workers loading frames")
    p.add_argument("--batch-frames", type=int, default=4, help="frames per network batch")
    p.add_argument("--device", default="cpu", help="cpu, cuda (under torchrun: cuda:LOCAL_RANK)")
    add_no_progress(p)


def _obj_id(spec: str, meta: dict) -> tuple[int, str]:
    from ..evaluation.report import LMO_OBJECTS

    if "=" in spec:
        obj, path = spec.split("=", 1)
        return int(obj), path
    name = (meta.get("object") or {}).get("name")
    by_name = {v: k for k, v in LMO_OBJECTS.items()}
    if name in by_name:
        return by_name[name], spec
    if isinstance(name, str) and name.removeprefix("obj_").isdigit():
        return int(name.removeprefix("obj_")), spec
    raise UsageError(f"{spec}: cannot tell which object it is for; pass OBJ_ID={spec}")


def _dist() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from torchrun's environment (0, 1, 0 without it)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _check_extras(args: argparse.Namespace, world: int) -> None:
    """torch for checkpoints, frame-loading workers and torchrun; onnx for exported models, and
    for shipped models (``--pretrained``) where torch is missing."""
    paths = [spec.split("=", 1)[-1] for spec in args.checkpoints]
    base = ("cv2", "trimesh", "tqdm")
    if not all(importlib.util.find_spec(m) is not None for m in base):
        has_torch = importlib.util.find_spec("torch") is not None
        _extras.check("eval", ("geometry",) if has_torch else ("onnx",))
    if world > 1 or args.workers > 0 or any(not p.endswith(".onnx") for p in paths):
        _extras.check("eval", ("torch",))
    if any(p.endswith(".onnx") for p in paths):
        _extras.check("eval", ("onnx",))
    if args.pretrained and importlib.util.find_spec("torch") is None:
        _extras.check("eval", ("onnx",))


def _models(args: argparse.Namespace, device: str) -> tuple[dict, dict]:
    """The checkpoints' estimators by object (``--fields model``), else their keypoints."""
    estimators: dict[int, Any] = {}
    kp3d: dict[int, np.ndarray] = {}
    if not (args.checkpoints or args.pretrained):
        return estimators, kp3d
    from ..checkpoint import load_checkpoint
    from ..pipeline import PoseEstimator

    for spec in args.pretrained:
        for obj, est in _pretrained(spec, device).items():
            if args.fields == "model":
                estimators[obj] = est
            else:
                kp3d[obj] = est.keypoints_3d
    for spec in args.checkpoints:
        path = spec.split("=", 1)[-1]
        onnx = path.endswith(".onnx")  # an exported model, run by onnxruntime
        if onnx:
            from ..export import OnnxKDFNet

            net = OnnxKDFNet(path)
            meta = net.checkpoint_meta
        else:
            meta = load_checkpoint(path)
        obj, path = _obj_id(spec, meta)
        if args.fields == "model":
            estimators[obj] = (
                PoseEstimator(net) if onnx else PoseEstimator.from_checkpoint(path, device=device)
            )
        elif (meta.get("object") or {}).get("keypoints_3d") is not None:
            kp3d[obj] = np.asarray(meta["object"]["keypoints_3d"], dtype=np.float64)
    if args.silhouette:
        estimators = {obj: est.with_mesh(_model_path(args, obj)) for obj, est in estimators.items()}
    estimators = {
        obj: with_silhouette_fit(with_views(est, args.views), args.silhouette_fit, "--silhouette")
        for obj, est in estimators.items()
    }
    return estimators, kp3d


def _model_path(args: argparse.Namespace, obj_id: int) -> Path:
    """The BOP model of ``obj_id`` (``--silhouette``), or a usage error naming it."""
    path = Path(args.bop) / "models" / f"obj_{obj_id:06d}.ply"
    if not path.is_file():
        raise UsageError(
            f"--silhouette: {path}: no such model for object {obj_id} (or --no-silhouette)"
        )
    return path


def _pretrained(spec: str, device: str) -> dict[int, Any]:
    """``--pretrained NAME=OBJ_ID`` (a one-object model posing that id) or ``--pretrained NAME``
    (a model of several objects, such as lmo: each of its objects, ``NAME=OBJ_ID`` one of them):
    the estimators by object id."""
    from ..pipeline import PoseEstimator

    name, sep, obj = spec.partition("=")
    if sep and not obj.strip().isdigit():
        raise UsageError(f"--pretrained: expected NAME or NAME=OBJ_ID (e.g. swab=1), got {spec!r}")
    from ..weights import PRETRAINED, PRETRAINED_OBJECTS

    if name not in PRETRAINED:
        raise UsageError(f"--pretrained: expected one of {sorted(PRETRAINED)}, got {name!r}")
    several = list(PRETRAINED_OBJECTS.get(name, ()))
    if not several:
        if not sep:
            raise UsageError(f"--pretrained: {name} poses one object; say its id: {name}=OBJ_ID")
        return {int(obj): PoseEstimator.pretrained(name, device=device)}
    if sep and int(obj) not in several:
        raise UsageError(f"--pretrained: {name} poses objects {several}, not {obj}")
    ids = [int(obj)] if sep else several
    first = PoseEstimator.pretrained(name, device=device, obj_id=ids[0])
    return {i: first.for_object(i) for i in ids}


def _object_ids(args: argparse.Namespace, estimators: dict, kp3d: dict) -> list[int] | None:
    if args.obj_ids:
        try:
            return [int(v) for v in args.obj_ids.split(",")]
        except ValueError:
            raise SystemExit(
                f"--obj-ids: expected comma-separated ints, got {args.obj_ids!r}"
            ) from None
    if args.fields == "model" or kp3d:
        return sorted(estimators or kp3d)
    return None


def _gather(args: argparse.Namespace, records: list, rank: int, world: int) -> list | None:
    """Under torchrun: every rank's records on rank 0 (None on the others), the shard CSVs
    merged into ``--csv``."""
    import torch.distributed as dist

    from ..evaluation.bop_files import merge_bop_csv

    gathered: list[Any] | None = [None] * world if rank == 0 else None
    dist.gather_object(records, gathered, dst=0)
    dist.barrier()  # every shard CSV is written
    if gathered is None:  # not rank 0
        return None
    if args.csv:
        shards = [f"{args.csv}.rank{r}-of-{world}" for r in range(world)]
        merge_bop_csv(shards, args.csv)
        for s in shards:
            os.unlink(s)
    return [r for part in gathered for r in part]


def _oracle_label(records: list) -> str:
    """What the GT boxes were, from the records' ``box``: one kind, or each kind with its count
    (a dataset without ``scene_gt_info.json`` has the box of the projected model)."""
    from ..evaluation.run import GT_BOX_KINDS

    counts = Counter(str(r["box"]) for r in records if "box" in r)
    if not counts:
        return "oracle boxes (GT)"
    if len(counts) == 1:
        kind = next(iter(counts))
        return f"oracle boxes ({GT_BOX_KINDS.get(kind, kind)})"
    parts = [f"{GT_BOX_KINDS.get(k, k)} for {n}" for k, n in counts.most_common()]
    return f"oracle boxes ({', '.join(parts)})"


def _labels(args: argparse.Namespace, boxes: str, records: list) -> tuple[str, str]:
    """The report's title and the boxes' label."""
    box_label = {
        "gt": _oracle_label(records) if boxes == "gt" else "",
        "none": "no boxes (the network's own scan of the whole image)",
        "detections": f"detections {Path(args.detections).name}" if args.detections else "",
    }[boxes]
    if args.fields != "model":
        box_label = "no boxes (GT fields voted over the visible masks)"
    fields_label = {
        "model": "network fields",
        "gt": "ground-truth fields",
        "noisy": f"ground-truth fields + noise (sigma {args.noise_sigma} px, "
        f"{args.noise_outliers:.0%} outliers)",
    }[args.fields]
    return f"{args.split}: {fields_label}; {box_label}", box_label


def _settings(args, boxes, box_label, records, world, elapsed) -> dict[str, Any]:
    """The ``settings`` of the summary JSON (``--json``)."""
    return {
        "fields": args.fields,
        "boxes": boxes if args.fields == "model" else None,
        "box_label": box_label,
        "detections": args.detections,
        "targets": args.targets,
        "bop": str(args.bop),
        "split": args.split,
        "checkpoints": list(args.checkpoints),
        "silhouette": bool(args.silhouette) if args.fields == "model" else None,
        "views": args.views if args.fields == "model" else None,
        "silhouette_fit": args.silhouette_fit if args.fields == "model" else None,
        "limit": args.limit,
        "noise_sigma": args.noise_sigma if args.fields == "noisy" else None,
        "noise_outliers": args.noise_outliers if args.fields == "noisy" else None,
        "world_size": world,
        "workers": args.workers,
        "device": args.device,
        "n_failed": sum(1 for r in records if "error" in r),
        "elapsed_s": elapsed,
        "units": "accuracies and AUC in percent; AUC of ADD(-S) up to 100 mm",
    }


def _start(args: argparse.Namespace) -> tuple[int, int, str, bool]:
    """(rank, world_size, device, whether this call opened the process group): torchrun's
    shard, the device of this rank, the CPU collectives (barrier and gather of records)."""
    rank, world, local_rank = _dist()
    _check_extras(args, world)
    opened = False
    if world > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("gloo")
            opened = True
    device = args.device
    if world > 1 and device.startswith("cuda") and ":" not in device:
        device = f"cuda:{local_rank}"
    return rank, world, device, opened


def _dataset(args: argparse.Namespace, obj_ids: list[int] | None):
    from ..data.bop import BOPDataset

    return BOPDataset(
        args.bop,
        split=args.split,
        obj_ids=obj_ids,
        targets=args.targets,
        masks=args.fields != "model",
    )


def _write_outputs(args, records, obj_ids, boxes, world, elapsed) -> None:
    """Rank 0's report (.md, .json), records, ``--json`` summary and checked ``--csv``."""
    from .._io import atomic_write
    from ..evaluation.bop_files import check_bop_csv
    from ..evaluation.report import build_report, to_markdown, write_report
    from ..evaluation.run import summarize

    records.sort(key=lambda r: (r["scene_id"], r["im_id"], r["obj_id"], r.get("gt_id", 0)))
    objects = sorted({int(r["obj_id"]) for r in records} | set(obj_ids or []))
    title, box_label = _labels(args, boxes, records)
    rep = build_report(records, objects=objects, title=title)
    md, js = write_report(rep, args.out)
    out = Path(args.out).with_name(Path(args.out).name + ".records.json")
    atomic_write(out, json.dumps(records))
    wrote = [str(md), str(js), str(out)]
    if args.json:
        settings = _settings(args, boxes, box_label, records, world, elapsed)
        atomic_write(
            args.json,
            json.dumps(summarize(records, objects, settings), indent=2, allow_nan=False) + "\n",
        )
        wrote.append(args.json)
    if args.csv:
        ok, msg = check_bop_csv(args.csv)
        if not ok:
            raise SystemExit(f"--csv: {args.csv} fails bop_toolkit's check: {msg}")
        wrote.append(args.csv)
    print(to_markdown(rep))
    print(f"wrote {', '.join(wrote)}")


def run(args: argparse.Namespace) -> int:
    from ..evaluation.bop_files import load_detections, write_bop_csv
    from ..evaluation.run import evaluate

    if args.fields == "model" and not (args.checkpoints or args.pretrained):
        raise SystemExit(
            "kdfvote eval: --fields model needs checkpoints or --pretrained (or use --fields gt)"
        )
    rank, world, device, opened = _start(args)
    boxes = "detections" if args.detections else args.boxes
    estimators, kp3d = _models(args, device)
    obj_ids = _object_ids(args, estimators, kp3d)
    ds = _dataset(args, obj_ids)
    detections = None
    if args.detections:
        detections = load_detections(args.detections, best_only=not args.all_detections)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    records = evaluate(
        estimators,
        ds,
        limit=args.limit,
        progress=args.progress,
        fields=args.fields,
        boxes=boxes,
        detections=detections,
        keypoints_3d=kp3d,
        obj_ids=obj_ids,
        noise_sigma=args.noise_sigma,
        noise_outliers=args.noise_outliers,
        num_workers=args.workers,
        batch_frames=args.batch_frames,
        rank=rank,
        world_size=world,
        estimates=rows,
    )
    elapsed = time.perf_counter() - t0
    if args.csv:
        write_bop_csv(f"{args.csv}.rank{rank}-of-{world}" if world > 1 else args.csv, rows)
    if world > 1:
        gathered = _gather(args, records, rank, world)
        if opened:
            import torch.distributed as dist

            dist.destroy_process_group()
        if gathered is None:  # not rank 0: rank 0 writes the report
            return 0
        records = gathered
    _write_outputs(args, records, obj_ids, boxes, world, elapsed)
    return 0
