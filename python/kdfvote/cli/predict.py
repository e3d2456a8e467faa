"""``kdfvote predict``: poses of the object in image files, a video, a folder of frames or a
camera, with a checkpoint, an exported ONNX model or a shipped model by name
(:class:`kdfvote.pipeline.PoseEstimator`).

- images: ``poses.json``, one ``*_pose.png`` per image and optionally a BOP CSV in ``--out``;
- ``--video IN`` (a video file or a folder of frames) or ``--camera N``: every frame with its
  pose drawn (the model's outline, or the box of its keypoints, and its axes) to ``--out`` (a
  video file, or a folder of PNGs), the poses per frame as JSON (``--poses``, default beside
  ``--out``) and optionally a BOP CSV (``im_id`` = the frame's index); the frames per second at
  the end.

Every input is checked before any work (a missing image, an unreadable video, a bad ``--K``:
one error, nothing written). Files are written atomically (a temporary name, then a rename).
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
from ._args import (
    add_no_progress,
    add_silhouette_fit,
    add_views,
    positive_int,
    with_silhouette_fit,
    with_views,
)
from ._poses import (
    FRAME_SUFFIXES,
    VIDEO_CODECS,
    Warnings,
    csv_row,
    estimate_boxes,
    found_entry,
    frames_in,
    write_csv,
)

EXTRAS: tuple[str, ...] = ()  # checked in run(): the model's runtime, OpenCV and tqdm

log = logging.getLogger("kdfvote.cli.predict")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "checkpoint",
        metavar="MODEL",
        help="a kdfvote checkpoint (.pt, also --weights-only exports), an exported ONNX model "
        "(.onnx, run with onnxruntime, no torch) or a shipped model's name (swab)",
    )
    p.add_argument("images", nargs="*", help="RGB image files")
    p.add_argument(
        "--K", required=True, help="camera intrinsics: fx,fy,cx,cy or a JSON file with cam_K (BOP)"
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--video", default=None, help="a video file or a folder of frames")
    src.add_argument("--camera", type=int, default=None, help="live: OpenCV camera index N")
    p.add_argument(
        "--out",
        default=None,
        help="images: output folder (default predictions/); --video / --camera: the video to "
        "write (.mp4, .avi, .mkv) or a folder of PNG frames (default: <input>_poses.mp4)",
    )
    p.add_argument(
        "--poses", default=None, help="--video / --camera: the per-frame poses JSON file"
    )
    p.add_argument("--max-frames", type=positive_int, default=None, help="stop after N frames")
    p.add_argument(
        "--mesh",
        default=None,
        help="the object's mesh (.ply, .obj, in the model's units): its outline is drawn, and "
        "each pose's depth fitted to its silhouette (kdfvote.silhouette)",
    )
    add_views(p)
    add_silhouette_fit(p)
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--roi",
        default=None,
        help="x,y,w,h: the object's box in every image (default: a crop network finds it by "
        "scanning the image; a window network sees the whole image)",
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
        help="BOP object id of the checkpoint (default: from its object name); for a model of "
        "several objects (lmo, or a file of several) the one to pose",
    )
    p.add_argument("--scene-id", type=int, default=0, help="scene_id for non-BOP image paths")
    p.add_argument("--csv", default=None, help="also write the poses as a BOP results CSV")
    add_no_progress(p)


def _parse_roi(spec: str) -> tuple[float, float, float, float]:
    try:
        x, y, w, h = (float(v) for v in spec.split(","))
    except ValueError:
        raise UsageError(f"--roi: expected x,y,w,h (4 numbers), got {spec!r}") from None
    if not (w > 0 and h > 0) or not all(np.isfinite([x, y, w, h])):
        raise UsageError(f"--roi: expected finite x, y and positive w, h, got {spec!r}")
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


def _quiet_cv2():
    """OpenCV, with its own log lines (``imread_(...): can't open/read file``) silenced: the
    command says what went wrong itself."""
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    import cv2

    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:  # pragma: no cover - an OpenCV build without the logging module
        pass
    return cv2


def _unreadable_image(cv2, path: str) -> str | None:
    if not os.path.exists(path):
        return "no such file"
    if not os.path.isfile(path):
        return "not a file"
    if not os.access(path, os.R_OK):
        return "not readable"
    if not cv2.haveImageReader(path):
        return "not an image OpenCV can read"
    return None


def _check_inputs(args: argparse.Namespace, cv2) -> None:
    """Every input, before anything is loaded or written: usage errors name all that is wrong."""
    streaming = args.video is not None or args.camera is not None
    if streaming and args.images:
        raise UsageError("give image files, or --video / --camera, not both")
    if not streaming and not args.images:
        raise UsageError("give image files, --video IN or --camera N")
    from ..weights import PRETRAINED, shipped_name

    model = args.checkpoint
    if not os.path.isfile(model) and shipped_name(model) is None:
        raise UsageError(
            f"MODEL: {model}: no such file, and not a shipped model ({', '.join(PRETRAINED)})"
        )
    bad = [(p, why) for p in args.images if (why := _unreadable_image(cv2, p))]
    if bad:
        listed = "; ".join(f"{p} ({why})" for p, why in bad[:5])
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        raise UsageError(f"{len(bad)} of {len(args.images)} images cannot be read: {listed}{more}")
    if args.video is not None:
        _check_video(cv2, args.video)
    if streaming and args.out is not None and Path(args.out).suffix:
        if Path(args.out).suffix.lower() not in VIDEO_CODECS:
            raise UsageError(
                f"--out: {args.out}: expected a video file ({', '.join(VIDEO_CODECS)}) or a folder"
            )
    if args.mesh is not None and not os.path.isfile(args.mesh):
        raise UsageError(f"--mesh: {args.mesh}: no such file")
    if args.roi is not None and args.detections:
        raise UsageError("give --roi or --detections, not both")
    if args.detections and streaming:
        raise UsageError("--detections needs image files (BOP paths), not --video / --camera")


def _check_video(cv2, source: str) -> None:
    path = Path(source)
    if path.is_dir():
        if not frames_in(path):
            raise UsageError(
                f"--video: {source}: a folder with no frames ({', '.join(FRAME_SUFFIXES)})"
            )
        return
    if not path.is_file():
        raise UsageError(f"--video: {source}: no such file or folder")
    cap = cv2.VideoCapture(str(path))
    ok = cap.isOpened() and cap.read()[0]
    cap.release()
    if not ok:
        raise UsageError(f"--video: {source}: OpenCV cannot read a frame of it")


def _check_extras(model: str) -> None:
    """The extras MODEL needs (from its name alone): onnx for an .onnx file, torch for a
    checkpoint, either for a shipped model (torch where installed); OpenCV and tqdm."""
    from ..weights import shipped_name

    if model.endswith(".onnx"):
        _extras.check("predict", ("onnx",))
    elif shipped_name(model) is not None:
        net = _extras.network_extras()
        _extras.check("predict", (*net, "geometry") if net == ("torch",) else net)
    else:
        _extras.check("predict", ("torch", "geometry"))


def _estimator(args: argparse.Namespace):
    """The estimator for MODEL: a file (checkpoint or .onnx), else a shipped model's name."""
    from ..pipeline import PoseEstimator
    from ..weights import PRETRAINED_OBJECTS, shipped_name

    name = shipped_name(args.checkpoint)
    if name is not None:
        several = PRETRAINED_OBJECTS.get(name)
        if several is None:
            return PoseEstimator.pretrained(name)
        if args.obj_id not in several:  # one network, several objects: which one to pose
            raise UsageError(
                f"--obj-id: the {name!r} model poses the objects {list(several)}; say which, "
                f"got {args.obj_id}"
            )
        return PoseEstimator.pretrained(name, obj_id=args.obj_id)
    try:  # a file of several objects poses the one --obj-id names; one of one poses any id
        return PoseEstimator.from_checkpoint(
            str(args.checkpoint), device=args.device, obj_id=args.obj_id
        )
    except ValueError as e:
        if str(e).startswith("obj_id: "):  # kdfvote.prediction.object_index's refusal
            said = str(e).removeprefix("obj_id: ")
            raise UsageError(f"--obj-id: {args.checkpoint}: {said}") from None
        raise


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


def _entries(path, boxes, poses, frame_time, ids, rows: list, say) -> list[dict[str, Any]]:
    """``poses.json``'s entries of one image (a pose or an error per box); the poses' CSV rows
    are appended to ``rows``; ``say`` prints a result line (clear of the progress bar)."""
    entries = []
    for (box, _, _), pose in zip(boxes, poses, strict=True):
        roi = None if box is None else np.asarray(box).tolist()
        if isinstance(pose, Exception):
            entries.append({"error": f"{type(pose).__name__}: {pose}", "roi": roi})
            log.warning("%s: no pose (%s)", path, pose)
            continue
        entries.append({**pose.to_dict(), "time": frame_time, "roi": roi})
        rows.append(csv_row(ids, pose, frame_time))
        say(f"{path}: t = {np.round(pose.t, 1).tolist()}, confidence {pose.confidence:.2f}")
    return entries


class _Drawing:
    """How poses are drawn: the object's mesh outline (``--mesh``, or the swab's for the swab
    model) or the box / line of its keypoints, and the model axes."""

    def __init__(self, args: argparse.Namespace, est) -> None:
        self.keypoints_3d = est.keypoints_3d
        self.mesh = None
        name = ((getattr(est.model, "checkpoint_meta", None) or {}).get("object") or {}).get("name")
        if args.mesh is not None:
            from ..data.mesh import load_mesh

            self.mesh = load_mesh(args.mesh)
        elif name == "swab":
            from ..data.toy import swab_mesh

            self.mesh = swab_mesh()

    def __call__(self, rgb: np.ndarray, K: np.ndarray, poses: list, text: str | None = None):
        from .. import viz

        pic = rgb
        for pose in poses:
            if isinstance(pose, Exception):
                continue
            pic = viz.draw_pose(
                pic, K, pose.R, pose.t, mesh=self.mesh, keypoints_3d=self.keypoints_3d
            )
            pic = viz.draw_keypoints(pic, pose.keypoints_2d, labels=False, radius=2)
        if text is not None:
            pic = viz.draw_legend(pic, [((255, 255, 255), text, "none")])
        return pic


def _run_images(args, est, K, roi, obj_id, dets, draw: _Drawing, out: Path) -> int:
    import cv2
    from tqdm.auto import tqdm

    from .. import viz
    from .._io import atomic_write

    results: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    failed = 0
    said = Warnings()
    images = tqdm(args.images, desc="predict", disable=None if args.progress else True, leave=False)
    for index, path in enumerate(images):
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        if bgr is None:  # checked before; a file that changed or does not decode
            failed += 1
            results[path] = {"error": "cannot read image (unreadable or not an image)"}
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
                tqdm.write(f"{path}: no detection of object {obj_id}")
                continue
        t0 = time.perf_counter()
        poses = estimate_boxes(est, rgb, K, boxes, said)
        frame_time = time.perf_counter() - t0 + max(b[2] for b in boxes)
        ids = (scene_id, im_id, obj_id)
        entries = _entries(path, boxes, poses, frame_time, ids, rows, tqdm.write)
        if boxes[0][0] is None:
            entries[0].update(found_entry(est, rgb, K))
        if all(isinstance(p, Exception) for p in poses):
            failed += 1
        results[path] = entries if args.all_detections else entries[0]
        if not all(isinstance(p, Exception) for p in poses):
            viz.save_png(out / (Path(path).stem + "_pose.png"), draw(rgb, K, poses))
    atomic_write(out / "poses.json", json.dumps(results, indent=2))
    print(
        f"wrote {out / 'poses.json'}"
        + (f"; {failed} of {len(args.images)} images failed" if failed else "")
    )
    write_csv(args.csv, rows)
    return 1 if failed else 0


def run(args: argparse.Namespace) -> int:
    """``kdfvote predict``: every input is checked first; then images, or a video's frames.

    Returns 0 when every image (frame) gave a pose, 1 when any failed (the others are still
    written).
    """
    _check_extras(str(args.checkpoint))  # a missing extra first: nothing else can run
    cv2 = _quiet_cv2()
    _check_inputs(args, cv2)
    K = _read_K(args.K)  # usage errors before anything is loaded
    roi = _parse_roi(args.roi) if args.roi else None
    est = _estimator(args)
    obj_id = args.obj_id
    if obj_id is None:
        obj_id = _checkpoint_obj_id(getattr(est.model, "checkpoint_meta", None) or {})
    if args.csv and obj_id is None:
        raise SystemExit(
            "kdfvote predict: --csv needs --obj-id (the checkpoint does not name a BOP object)"
        )
    dets = _detections(args, obj_id)
    draw = _Drawing(args, est)
    if args.mesh is not None:
        est = est.with_mesh(draw.mesh)
    est = with_silhouette_fit(with_views(est, args.views), args.silhouette_fit, "--mesh")
    if args.video is not None or args.camera is not None:
        from .predict_video import run_stream

        return run_stream(args, est, K, roi, obj_id, draw, Warnings())
    out = Path(args.out or "predictions")
    out.mkdir(parents=True, exist_ok=True)
    return _run_images(args, est, K, roi, obj_id, dets, draw, out)
