"""``kdfvote predict --video IN`` / ``--camera N``: a pose per frame, drawn on every frame.

Frames come from a video file or a folder of frames (sorted by name) through OpenCV, or live
from a camera (until ``--max-frames`` or Ctrl-C). Each frame goes image -> network -> vote ->
pose; the frame with its pose drawn goes to ``--out`` (a video file written under a temporary
name and renamed when complete, or a folder of PNGs), the poses to ``--poses`` (JSON:
``{"source", "fps", "frames": [{"frame", "name", pose... | "error"}]}``; without ``--roi`` a
crop network's frames also say which box its scan found, ``"found"``) and ``--csv`` (BOP, with
``im_id`` the frame's index). The frames per second (everything but reading and writing) are
printed at the end; a tqdm bar shows the progress.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .._usage import UsageError

log = logging.getLogger("kdfvote.cli.predict")

__all__ = ["FrameSource", "VideoOut", "run_stream"]


class FrameSource:
    """RGB frames of a video file, a folder of frames or a camera, with their names."""

    def __init__(self, video: str | None, camera: int | None, max_frames: int | None) -> None:
        import cv2

        self.cv2, self.max_frames = cv2, max_frames
        self.files: list[Path] | None = None
        self.cap: Any = None
        self.fps = 30.0
        if video is not None and Path(video).is_dir():
            from ._poses import frames_in

            self.files = frames_in(Path(video))
            self.name = video
        else:
            self.cap = cv2.VideoCapture(video if video is not None else int(camera or 0))
            if not self.cap.isOpened():
                raise UsageError(f"--camera: OpenCV cannot open camera {camera}")
            fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
            self.fps = fps if 0 < fps < 1000 else 30.0
            self.name = video if video is not None else f"camera {camera}"

    def __len__(self) -> int:
        if self.files is not None:
            n = len(self.files)
        else:
            n = int(self.cap.get(self.cv2.CAP_PROP_FRAME_COUNT) or 0)
        return min(n, self.max_frames) if self.max_frames else n

    def __iter__(self) -> Iterator[tuple[str, np.ndarray]]:
        cv2 = self.cv2
        for i in range(10**12 if self.max_frames is None else self.max_frames):
            if self.files is not None:
                if i >= len(self.files):
                    return
                bgr, name = cv2.imread(str(self.files[i]), cv2.IMREAD_COLOR), self.files[i].name
                if bgr is None:
                    raise ValueError(f"--video: {self.files[i]}: cannot read this frame")
            else:
                ok, bgr = self.cap.read()
                if not ok:
                    return
                name = f"frame {i}"
            yield name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()


class VideoOut:
    """Frames to a video file (written under a temporary name beside it, renamed by
    :meth:`close`; :meth:`abort` deletes it) or to a folder of PNGs."""

    def __init__(self, out: Path, fps: float) -> None:
        from ._poses import VIDEO_CODECS

        self.out, self.fps = out, fps
        self.codec = VIDEO_CODECS.get(out.suffix.lower())
        self.tmp = out.with_name(f".{out.stem}.partial{out.suffix}")
        self.writer: Any = None
        self.count = 0
        if self.codec is None:
            out.mkdir(parents=True, exist_ok=True)

    def write(self, rgb: np.ndarray, name: str) -> None:
        import cv2

        if self.codec is None:
            from .. import viz

            viz.save_png(self.out / f"{self.count:06d}_{Path(name).stem}.png", rgb)
        else:
            if self.writer is None:
                self.out.parent.mkdir(parents=True, exist_ok=True)
                h, w = rgb.shape[:2]
                fourcc = cv2.VideoWriter.fourcc(*self.codec)
                self.writer = cv2.VideoWriter(str(self.tmp), fourcc, self.fps, (w, h))
                if not self.writer.isOpened():
                    raise OSError(f"--out: {self.out}: OpenCV cannot write this video format")
            self.writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.count += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            os.replace(self.tmp, self.out)

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.tmp.unlink(missing_ok=True)


def _outputs(args: argparse.Namespace) -> tuple[Path, Path]:
    """``--out`` and ``--poses``, or their defaults beside the input."""
    base = Path(args.video.rstrip("/")) if args.video else Path(f"camera{args.camera}")
    out = Path(args.out) if args.out else base.with_name(base.stem + "_poses.mp4")
    poses = Path(args.poses) if args.poses else out.with_name(out.stem + ".poses.json")
    return out, poses


def _show(cv2, pic: np.ndarray) -> bool:
    """Show a live frame where OpenCV has a window system; False when it has none."""
    try:
        cv2.imshow("kdfvote", cv2.cvtColor(pic, cv2.COLOR_RGB2BGR))
        return (cv2.waitKey(1) & 0xFF) != ord("q")
    except cv2.error:  # headless OpenCV: write only
        return True


def _frame_entry(i: int, name: str, pose, dt: float, found: dict[str, Any]) -> dict[str, Any]:
    if isinstance(pose, Exception):
        return {"frame": i, "name": name, "error": f"{type(pose).__name__}: {pose}", **found}
    return {"frame": i, "name": name, **pose.to_dict(), "time": dt, **found}


def run_stream(args, est, K, roi, obj_id, draw, said) -> int:
    """Every frame of ``--video`` / ``--camera``; see the module docstring."""
    import cv2
    from tqdm.auto import tqdm

    from .._io import atomic_write
    from ._poses import csv_row, estimate_boxes, found_entry, write_csv

    out, poses_path = _outputs(args)
    est.network  # noqa: B018 - build the runtime (an ONNX session, an export) before the clock
    source = FrameSource(args.video, args.camera, args.max_frames)
    writer = VideoOut(out, source.fps)
    frames: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    busy = 0.0
    bar = tqdm(
        total=len(source) or None,
        desc="predict",
        unit="frame",
        disable=None if args.progress else True,
        leave=False,
    )
    try:
        for i, (name, rgb) in enumerate(source):
            t0 = time.perf_counter()
            (pose,) = estimate_boxes(est, rgb, K, [(roi, 1.0, 0.0)], said)
            dt = time.perf_counter() - t0
            text = "no pose" if isinstance(pose, Exception) else f"confidence {pose.confidence:.2f}"
            pic = draw(rgb, K, [pose], text)
            busy += time.perf_counter() - t0
            writer.write(pic, name)
            found = found_entry(est, rgb, K) if roi is None else {}
            frames.append(_frame_entry(i, name, pose, dt, found))
            if not isinstance(pose, Exception):
                rows.append(csv_row((args.scene_id, i, obj_id), pose, dt))
            bar.update(1)
            if args.camera is not None and not _show(cv2, pic):
                break
    except KeyboardInterrupt:  # live mode ends with Ctrl-C: keep what was done
        pass
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
        source.close()
    writer.close()
    doc = {"source": source.name, "fps": source.fps, "K": np.asarray(K).tolist(), "frames": frames}
    atomic_write(poses_path, json.dumps(doc, indent=1))
    write_csv(args.csv, rows)
    n, failed = len(frames), sum("error" in f for f in frames)
    print(
        f"wrote {out} and {poses_path}"
        + (f"; {failed} of {n} frames without a pose" if failed else "")
    )
    rate = n / busy if busy > 0 else float("nan")
    print(
        f"{n} frames, {rate:.1f} frames/s (network + vote + pose + drawing; "
        f"{type(est.network).__name__})"
    )
    return 1 if failed else 0
