"""The BOP challenge's files: results CSV (write, read, check, merge) and default detections.

Follows bop_toolkit's ``inout.save_bop_results`` / ``load_bop_results`` / ``check_bop_results``:
header ``scene_id,im_id,obj_id,score,R,t,time``, ``R`` 9 row-major values separated by spaces,
``t`` in mm, one ``time`` per image. Used by ``kdfvote eval`` and ``kdfvote predict``; a leaf
(NumPy only), so both import it without importing each other.
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import _array, _check_int
from .._io import atomic_write

__all__ = [
    "BOP_CSV_HEADER",
    "check_bop_csv",
    "load_detections",
    "merge_bop_csv",
    "read_bop_csv",
    "write_bop_csv",
]

#: First line of a BOP'19 results file (bop_toolkit ``inout.save_bop_results``).
BOP_CSV_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


# ------------------------------------------------------------------------------ BOP results CSV
def _num(x: Any) -> str:
    """A float as bop_toolkit writes it (``str(float)``: shortest repr, round-trips)."""
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"non-finite value {x!r}")
    return repr(v)


def _csv_line(est: Mapping[str, Any], i: int) -> str:
    try:
        scene_id, im_id, obj_id = (
            _check_int(k, est[k], 0) for k in ("scene_id", "im_id", "obj_id")
        )
        R = _array(est["R"], "R")
        t = _array(est["t"], "t")
        if R.size != 9 or t.size != 3:
            raise ValueError(f"R must have 9 values and t 3, got {R.size} and {t.size}")
        score = _num(est.get("score", 1.0))
        run_time = _num(est.get("time", -1.0))
        r = " ".join(_num(v) for v in R.reshape(-1))
        tt = " ".join(_num(v) for v in t.reshape(-1))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"estimates[{i}]: {e}") from e
    return f"{scene_id},{im_id},{obj_id},{score},{r},{tt},{run_time}"


def write_bop_csv(path: str | os.PathLike, estimates: Iterable[Mapping[str, Any]]) -> Path:
    """Write pose estimates as a BOP'19 results CSV, atomically.

    Args:
        path: the output file (its folder is created).
        estimates: mappings with ``scene_id``, ``im_id``, ``obj_id`` (int), ``score`` (float),
            ``R`` (3, 3) row-major, ``t`` (3,) in mm, ``time`` (s per image, -1 if unknown).

    Returns:
        The path.

    Raises:
        ValueError: an estimate lacks a key or has a non-finite value, or two estimates of one
            image have different times (bop_toolkit's ``check_bop_results`` would reject it).
    """
    lines = [BOP_CSV_HEADER]
    times: dict[tuple[int, int], float] = {}
    for i, est in enumerate(estimates):
        lines.append(_csv_line(est, i))
        key = (int(est["scene_id"]), int(est["im_id"]))  # checked integers (_csv_line)
        tm = float(est.get("time", -1.0))
        if key in times and abs(times[key] - tm) > 1e-3:
            raise ValueError(
                f"estimates[{i}]: time {tm} differs from {times[key]} of another "
                f"estimate of scene {key[0]} image {key[1]} (one time per image)"
            )
        times.setdefault(key, tm)
    return atomic_write(path, "\n".join(lines) + "\n")


def read_bop_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a BOP'19 results CSV as bop_toolkit's ``inout.load_bop_results`` does.

    Returns:
        One dict per line: ``scene_id``, ``im_id``, ``obj_id`` (int), ``score`` (float), ``R``
        (3, 3), ``t`` (3,) float64, ``time`` (float).

    Raises:
        ValueError: a line without 7 comma-separated fields, an R without 9 or a t without 3
            numbers, a value that is not a number (naming the file and line).
    """
    out = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if n == 1 and BOP_CSV_HEADER in line:
                continue
            elems = line.rstrip("\r\n").split(",")
            try:
                if len(elems) != 7:
                    raise ValueError(f"expected 7 comma-separated fields, got {len(elems)}")
                R = np.array([float(v) for v in elems[4].split()], dtype=np.float64)
                t = np.array([float(v) for v in elems[5].split()], dtype=np.float64)
                out.append(
                    {
                        "scene_id": int(elems[0]),
                        "im_id": int(elems[1]),
                        "obj_id": int(elems[2]),
                        "score": float(elems[3]),
                        "R": R.reshape(3, 3),
                        "t": t.reshape(3),
                        "time": float(elems[6]),
                    }
                )
            except ValueError as e:
                raise ValueError(f"{path}: line {n}: {e}") from e
    return out


def check_bop_csv(path: str | os.PathLike) -> tuple[bool, str]:
    """bop_toolkit's ``inout.check_bop_results`` rules: the file loads (header, 7 fields per
    line, 9 + 3 numbers) and every estimate of an image has the same time (within 1 ms).

    Returns:
        (passed, message): ``(True, "OK")`` or ``(False, reason)``.
    """
    try:
        results = read_bop_csv(path)
    except (OSError, ValueError) as e:
        return False, f"Error when loading BOP results: {e}"
    times: dict[tuple[int, int], float] = {}
    for r in results:
        key = (r["scene_id"], r["im_id"])
        if key in times and abs(times[key] - r["time"]) > 0.001:
            return False, (
                f"The running time for scene {key[0]} and image {key[1]} is not the "
                "same for all estimates."
            )
        times.setdefault(key, r["time"])
    return True, "OK"


def merge_bop_csv(paths: Sequence[str | os.PathLike], out: str | os.PathLike) -> Path:
    """Concatenate results CSVs (e.g. one per rank) into one, sorted by (scene, image, object).

    Raises:
        ValueError: a file does not pass :func:`check_bop_csv`'s loading rules, or one image has
            different times in two files.
    """
    rows = []
    for p in paths:
        rows += read_bop_csv(p)
    rows.sort(key=lambda r: (r["scene_id"], r["im_id"], r["obj_id"], -r["score"]))
    return write_bop_csv(out, rows)


# --------------------------------------------------------------------------------- detections
def _finite(d: Mapping[str, Any], key: str, default: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{key} must be a finite number, got {v!r}")
    return float(v)


def load_detections(
    path: str | os.PathLike, *, best_only: bool = True
) -> dict[tuple[int, int, int], list[dict[str, Any]]]:
    """Read the BOP challenge's default detections (a JSON list of ``{scene_id, image_id,
    category_id, bbox [x, y, w, h], score, time}``).

    Args:
        path: the JSON file.
        best_only: keep only the best-scoring detection per (scene, image, object); False keeps
            all of them, best first (for multi-instance objects).

    Returns:
        ``{(scene_id, im_id, obj_id): [{"bbox": (4,) float64, "score", "time"}, ...]}``.

    Raises:
        ValueError: not a list, or an entry lacking a key or with a bad box (naming the entry).
    """
    with open(path, encoding="utf-8") as f:
        try:
            data = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"detections: {path} is not JSON ({e})") from e
    if not isinstance(data, list):
        raise ValueError(f"detections: {path} must hold a JSON list, got {type(data).__name__}")
    out: dict[tuple[int, int, int], list[dict[str, Any]]] = defaultdict(list)
    for i, d in enumerate(data):
        try:
            key = (
                _check_int("scene_id", d["scene_id"], 0),
                _check_int("image_id", d["image_id"], 0),
                _check_int("category_id", d["category_id"], 0),
            )
            box = _array(d["bbox"], "bbox").reshape(-1)
            if box.size != 4 or not np.all(np.isfinite(box)) or box[2] < 0 or box[3] < 0:
                raise ValueError(f"bbox must be 4 finite numbers [x, y, w, h], got {d['bbox']!r}")
            det = {"bbox": box, "score": _finite(d, "score", 1.0), "time": _finite(d, "time", 0.0)}
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"detections: {path} entry {i}: {e}") from e
        out[key].append(det)
    for dets in out.values():
        dets.sort(key=lambda d: -d["score"])
        if best_only:
            del dets[1:]
    return dict(out)


# --------------------------------------------------------------------------------------- scoring
