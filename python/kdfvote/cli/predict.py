"""``kdfvote predict``: poses of the object in image files, with a checkpoint or an ONNX model
(:class:`kdfvote.pipeline.PoseEstimator`); ``poses.json``, a picture per image, a BOP CSV.

The per-image results go to stdout; an image that gives no pose is a warning on stderr (the
others are still written) and makes the exit status 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from .._usage import UsageError
from . import _extras
from ._args import add_no_progress

EXTRAS = ("geometry",)  # OpenCV reads the images; the model needs torch (or onnx for .onnx)

log = logging.getLogger("kdfvote.cli.predict")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "checkpoint",
        help="a kdfvote checkpoint (.pt, also --weights-only exports) "
        "or an exported ONNX model (.onnx, run with onnxruntime)",
    )
    p.add_argument("images", nargs="+", help="RGB image files")
    p.add_argument(
        "--K", required=True, help="camera intrinsics: fx,fy,cx,cy or a JSON file with cam_K (BOP)"
    )
    p.add_argument("--out", default="predictions", help="output folder (JSON + PNG)")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--roi",
        default=None,
        help="x,y,w,h: the object's box in every image (default: the whole image)",
    )
    p.add_argument(
        "--detections",
        default=None,
        help="BOP default-detections JSON; images are matched by scene_id / image_id "
        "(read from BOP paths .../<scene_id>/rgb/<im_id>.png, else --scene-id "
        "and the file name's number)",
    )
    p.add_argument(
        "--all-detections",
        action="store_true",
        help="with --detections: a pose per detection, not only the best one",
    )
    p.add_argument(
        "--obj-id",
        type=int,
        default=None,
        help="BOP object id of the checkpoint (default: from its object name)",
    )
    p.add_argument("--scene-id", type=int, default=0, help="scene_id for non-BOP image paths")
    p.add_argument("--csv", default=None, help="also write the poses as a BOP results CSV")
    add_no_progress(p)


def _parse_roi(spec: str) -> tuple[float, float, float, float]:
    try:
        x, y, w, h = (float(v) for v in spec.split(","))
    except ValueError:
        raise ValueError(f"--roi: expected x,y,w,h (4 numbers), got {spec!r}") from None
    if not (w > 0 and h > 0) or not all(np.isfinite([x, y, w, h])):
        raise ValueError(f"--roi: expected finite x, y and positive w, h, got {spec!r}")
    return x, y, w, h


def _image_ids(path: str, index: int, scene_id: int) -> tuple[int, int]:
    """(scene_id, im_id) of a BOP image path ``.../<scene_id>/rgb/<im_id>.png``."""
    p = Path(path)
    im_id = int(p.stem) if p.stem.isdigit() else index
    if p.parent.name in ("rgb", "gray") and p.parent.parent.name.isdigit():
        return int(p.parent.parent.name), im_id
    return int(scene_id), im_id


def _checkpoint_obj_id(meta: dict) -> int | None:
    from ..evaluation.report import LMO_OBJECTS

    name = (meta.get("object") or {}).get("name")
    by_name = {v: k for k, v in LMO_OBJECTS.items()}
    if name in by_name:
        return by_name[name]
    if isinstance(name, str) and name.removeprefix("obj_").isdigit():
        return int(name.removeprefix("obj_"))
    return None


def _read_K(spec: str) -> np.ndarray:
    from ..geometry import check_intrinsics

    if os.path.exists(spec):
        try:
            data = json.loads(Path(spec).read_text())
            cam = data.get("cam_K") if isinstance(data, dict) else None
            if cam is None and isinstance(data, dict) and data:
                first = next(iter(data.values()))
                cam = first.get("cam_K") if isinstance(first, dict) else None
            if cam is None:
                raise ValueError(
                    'no cam_K in it (expected {"cam_K": [9 numbers]} or BOP\'s scene_camera.json)'
                )
            K = np.asarray(cam, dtype=np.float64).reshape(3, 3)
        except (OSError, ValueError, TypeError) as e:
            raise UsageError(f"--K: {spec}: {e}") from e
    else:
        try:
            fx, fy, cx, cy = (float(v) for v in spec.split(","))
        except ValueError as e:
            raise UsageError(f"--K: expected fx,fy,cx,cy or a JSON file, got {spec!r}") from e
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    try:
        return check_intrinsics(K, "--K")
    except ValueError as e:
        raise UsageError(str(e)) from e


def _estimator(args: argparse.Namespace):
    from ..pipeline import PoseEstimator

    onnx = str(args.checkpoint).endswith(".onnx")
    _extras.check("predict", ("onnx",) if onnx else ("torch",))
    if onnx:
        return PoseEstimator.from_onnx(args.checkpoint)
    return PoseEstimator.from_checkpoint(args.checkpoint, device=args.device)


def _detections(args: argparse.Namespace, obj_id: int | None):
    """The ``--detections`` by (scene_id, im_id, obj_id), or None."""
    if not args.detections:
        return None
    from ..evaluation.bop_files import load_detections

    if obj_id is None:
        raise SystemExit(
            "kdfvote predict: --detections needs --obj-id (the checkpoint "
            "does not name a BOP object)"
        )
    return load_detections(args.detections, best_only=not args.all_detections)


def _entries(path, boxes, poses, frame_time, ids, rows: list) -> list[dict[str, Any]]:
    """``poses.json``'s entries of one image (a pose or an error per box); the poses' CSV rows
    are appended to ``rows``."""
    entries = []
    for (box, _, _), pose in zip(boxes, poses, strict=True):
        roi = None if box is None else np.asarray(box).tolist()
        if isinstance(pose, Exception):
            entries.append({"error": f"{type(pose).__name__}: {pose}", "roi": roi})
            log.warning("%s: no pose (%s)", path, pose)
            continue
        entries.append({**pose.to_dict(), "time": frame_time, "roi": roi})
        scene_id, im_id, obj_id = ids
        rows.append(
            {
                "scene_id": scene_id,
                "im_id": im_id,
                "obj_id": obj_id or 0,
                "score": pose.score,
                "R": pose.R,
                "t": pose.t,
                "time": frame_time,
            }
        )
        print(f"{path}: t = {np.round(pose.t, 1).tolist()}")
    return entries


def _picture(out: Path, path: str, rgb, K, poses, keypoints_3d) -> None:
    from .. import viz

    good = [p for p in poses if not isinstance(p, Exception)]
    if good:
        pic = rgb
        for pose in good:
            pic = viz.draw_box(pic, K, pose.R, pose.t, viz.box_corners(keypoints_3d))
            pic = viz.draw_keypoints(pic, pose.keypoints_2d)
        viz.save_png(out / (Path(path).stem + "_pose.png"), pic)


def run(args: argparse.Namespace) -> int:
    """``kdfvote predict``: every image is tried; ``poses.json`` records each pose or error.

    Returns 0 when every image gave a pose, 1 when any failed (the others are still written).
    """
    import cv2
    from tqdm.auto import tqdm

    from .._io import atomic_write

    roi = _parse_roi(args.roi) if args.roi else None
    if roi is not None and args.detections:
        raise SystemExit("kdfvote predict: give --roi or --detections, not both")
    K = _read_K(args.K)  # usage errors before anything is loaded
    est = _estimator(args)
    obj_id = args.obj_id
    if obj_id is None:
        net = getattr(est, "model", None)
        obj_id = _checkpoint_obj_id(getattr(net, "checkpoint_meta", None) or {})
    dets = _detections(args, obj_id)
    if args.csv and obj_id is None:
        raise SystemExit(
            "kdfvote predict: --csv needs --obj-id (the checkpoint does not name a BOP object)"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    failed = 0
    images = tqdm(args.images, desc="predict", disable=not args.progress, leave=False)
    for index, path in enumerate(images):
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        if bgr is None:  # recorded, not fatal: the other images' results are still written
            failed += 1
            results[path] = {"error": "cannot read image (missing, unreadable or not an image)"}
            log.warning("%s: cannot read image", path)
            continue
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        scene_id, im_id = _image_ids(path, index, args.scene_id)
        boxes: list[tuple[Any, float, float]] = [(roi, 1.0, 0.0)]  # (box, score, det time)
        if dets is not None:
            boxes = [
                (d["bbox"], d["score"], d["time"]) for d in dets.get((scene_id, im_id, obj_id), [])
            ]
            if not boxes:
                results[path] = {"error": "no detection of this object in this image"}
                print(f"{path}: no detection of object {obj_id}")
                continue
        t0 = time.perf_counter()
        poses: list = []
        for box, _, _ in boxes:
            try:
                poses.append(est.estimate(rgb, K, roi=box))
            except (ValueError, RuntimeError) as e:  # no object, too few keypoints: go on
                poses.append(e)
        frame_time = time.perf_counter() - t0 + max(b[2] for b in boxes)
        entries = _entries(path, boxes, poses, frame_time, (scene_id, im_id, obj_id), rows)
        if all(isinstance(p, Exception) for p in poses):
            failed += 1
        results[path] = entries if args.all_detections else entries[0]
        _picture(out, path, rgb, K, poses, est.keypoints_3d)
    atomic_write(out / "poses.json", json.dumps(results, indent=2))
    print(
        f"wrote {out / 'poses.json'}"
        + (f"; {failed} of {len(args.images)} images failed" if failed else "")
    )
    if args.csv:
        from ..evaluation.bop_files import write_bop_csv

        write_bop_csv(args.csv, rows)
        print(f"wrote {args.csv}")
    return 1 if failed else 0
