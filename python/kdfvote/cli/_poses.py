"""What ``kdfvote predict`` and its streaming runner (``predict_video``) share: the frame and
video suffixes, one estimate per box, the box a scan found, the BOP CSV rows, the warnings said
once. A leaf of the CLI layer, so that ``predict`` -> ``predict_video`` -> this points one way."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

log = logging.getLogger("kdfvote.cli.predict")

#: What a folder of frames may hold (sorted by name) and what ``--out`` may write a video as.
FRAME_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_CODECS = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "mp4v"}


def frames_in(folder: Path) -> list[Path]:
    return sorted(f for f in folder.iterdir() if f.suffix.lower() in FRAME_SUFFIXES)


def csv_row(ids: tuple[int, int, int | None], pose, frame_time: float) -> dict[str, Any]:
    scene_id, im_id, obj_id = ids
    return {
        "scene_id": scene_id,
        "im_id": im_id,
        "obj_id": obj_id or 0,
        "score": pose.confidence,  # the pose's confidence (docs/pipeline.md)
        "R": pose.R,
        "t": pose.t,
        "time": frame_time,
    }


class Warnings:
    """The estimator's warnings (an image unlike the training views), each said once on stderr
    as a plain line instead of Python's warning format."""

    def __init__(self) -> None:
        self.seen: set[str] = set()

    def call(self, fn, *a, **kw):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                return fn(*a, **kw)
            finally:
                for w in caught:
                    msg = str(w.message)
                    if msg not in self.seen:
                        self.seen.add(msg)
                        log.warning("warning: %s", msg)


def estimate_boxes(est, rgb, K, boxes, said: Warnings) -> list:
    poses: list = []
    for box, _, _ in boxes:
        try:
            poses.append(said.call(est.estimate, rgb, K, roi=box))
        except (ValueError, RuntimeError) as e:  # no object, too few keypoints: go on
            poses.append(e)
    return poses


def found_entry(est, rgb, K) -> dict[str, Any]:
    """``{"found": {"box", "score"} | None}``: the box a crop network's scan found for a frame
    posed without a box (:meth:`kdfvote.pipeline.PoseEstimator.find`: its scan is cached, so
    this is not a second one); ``{}`` for a network that sees the whole image."""
    if not (getattr(est, "input_size", None) and hasattr(est, "find")):
        return {}
    try:
        found = est.find(rgb, K)
    except ValueError:  # the frame was refused by the estimate too: its error says why
        return {"found": None}
    return {"found": found and {"box": [float(v) for v in found.box], "score": found.score}}


def write_csv(path: str | None, rows: list[dict[str, Any]]) -> None:
    if path:
        from ..evaluation.bop_files import write_bop_csv

        write_bop_csv(path, rows)
        print(f"wrote {path}")
