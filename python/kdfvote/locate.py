"""Finding the objects in a whole frame with a network trained on object crops.

A network trained on crops around one object (``crop="object"``, e.g. the shipped ``"lmo"``
model) saw every training object filling 1/1.5-1/1.1 of its input. A whole 640 x 480 frame
squeezed into that input shows the objects at a fifth of that size, and it finds nothing there.
:func:`find_objects` looks at the frame the way the training crops were cut instead:

1. **Windows**: square windows of the sides the objects had in the training scenes
   (:func:`window_sides`: the objects' sizes at the training distances through the caller's
   focal length, times the crops' margin), a geometric series 1.5x apart, overlapping by
   ``overlap`` of a side (:func:`windows`); each is resized to the network's input.
2. **Segments**: the network's class probabilities on every window (one batch at a time); in
   each window each class's largest segment (pixels with probability > 0.5, their mass) is a
   candidate if it looks like a training crop's object: not cut by a window edge that lies
   inside the frame, its box 0.3-1.0 of the window's side, at least ``min_area`` of the window.
3. **Choice**: each class's candidate of the highest mean probability over its pixels (at least
   ``min_score``) gives its box; a second look (``refine``) crops around that box as
   :class:`kdfvote.pipeline.PoseEstimator` will, and takes the box of the segment there.

One scan serves every object of a network of several objects. It costs a network run per window
(105 for a 640 x 480 frame with the "lmo" model's sizes and LM-O's camera, docs/pipeline.md):
a detector's boxes are faster and better where there is one (``roi``, ``kdfvote eval
--detections``). Boxes are (x, y, w, h) in the frame's pixels: the first pixel's column and
row and the extent to the last, as the training crops' ``bbox`` is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Found", "find_objects", "window_sides", "windows"]

#: The margin a crop has around its object's box (PoseEstimator's crops, the training's middle).
CROP_SCALE = 1.3
#: Window sides are this factor apart.
SIDE_RATIO = 1.5
#: A candidate's box against its window's side: what a training crop's object spans, with room
#: for an occluded one.
BOX_RANGE = (0.3, 1.0)


@dataclass(frozen=True)
class Found:
    """An object found in a frame.

    Attributes:
        obj_id: the object (one of the network's ``obj_ids``).
        box: (x, y, w, h) of its segment in the frame's pixels.
        score: the mean class probability over the segment's pixels, in (0.5, 1].
        window: (x0, y0, side) of the window it was found in (before ``refine``).
    """

    obj_id: int
    box: tuple[float, float, float, float]
    score: float
    window: tuple[float, float, float]


def window_sides(
    image_size: tuple[int, int],
    focal: float,
    object_sizes: Sequence[float] | None = None,
    distances: tuple[float, float] | None = None,
    *,
    min_side: float | None = None,
) -> list[float]:
    """The window sides to scan a ``(W, H)`` frame with, largest first.

    From the objects' sizes (``object_sizes``, model units) and the training distances
    (``distances`` (near, far), the same units) seen with focal length ``focal`` (px): from the
    largest object at the nearest distance down to half the smallest one at the farthest (a
    partly hidden or foreshortened object), each times :data:`CROP_SCALE`. Without them: from
    the frame's longer side down. Sides are kept within [``min_side``, the longer side];
    ``min_side`` defaults to a sixth of the shorter side (smaller windows multiply the cost
    and hold too few pixels to place keypoints).
    """
    w, h = (int(v) for v in image_size)
    if w < 1 or h < 1:
        raise ValueError(f"image_size: expected (W, H) >= 1, got {image_size!r}")
    if not (math.isfinite(focal) and focal > 0):
        raise ValueError(f"focal: expected a focal length > 0 px, got {focal!r}")
    top = float(max(w, h))
    floor = min(w, h) / 6.0 if min_side is None else float(min_side)
    if not floor > 0:
        raise ValueError(f"min_side: expected > 0 px, got {min_side!r}")
    hi, lo = top, floor
    if object_sizes is not None and distances is not None and len(object_sizes):
        near, far = (float(d) for d in distances)
        if not 0 < near <= far:
            raise ValueError(f"distances: expected 0 < near <= far, got {distances!r}")
        hi = CROP_SCALE * focal * max(object_sizes) / near
        lo = CROP_SCALE * focal * 0.5 * min(object_sizes) / far
    hi, lo = min(hi, top), max(lo, floor)
    sides = [max(hi, floor)]
    while sides[-1] / SIDE_RATIO >= lo:
        sides.append(sides[-1] / SIDE_RATIO)
    return sides


def windows(
    image_size: tuple[int, int], sides: Sequence[float], overlap: float = 0.4
) -> list[tuple[float, float, float]]:
    """Square windows (x0, y0, side) covering a ``(W, H)`` frame at each side, ``overlap`` of a
    side shared with the next; a window larger than the frame is centred on it (the rest is
    black, as a crop past the frame's edge is)."""
    if not 0 <= overlap < 1:
        raise ValueError(f"overlap: expected a fraction in [0, 1), got {overlap!r}")
    w, h = (int(v) for v in image_size)
    out = []
    for side in sides:
        s = float(side)
        if not s > 0:
            raise ValueError(f"sides: expected sides > 0 px, got {side!r}")
        step = s * (1.0 - overlap)
        xs, ys = _starts(w, s, step), _starts(h, s, step)
        out += [(x, y, s) for y in ys for x in xs]
    return out


def _starts(n: int, side: float, step: float) -> list[float]:
    """Window starts along an axis of ``n`` pixels: evenly spread, the first and last at the
    edges (one centred window where the side exceeds the axis)."""
    if side >= n:
        return [(n - side) / 2.0]
    k = math.ceil((n - side) / step) + 1
    return [float(v) for v in np.linspace(0.0, n - side, k)]


def _window_affine(x0: float, y0: float, side: float, size: int) -> np.ndarray:
    """The (2, 3) affine frame -> ``size`` x ``size`` input of the window (x0, y0, side): pixel
    edges at x0 and x0 + side map onto the input's edges."""
    f = size / side
    return np.array([[f, 0.0, f * (0.5 - x0) - 0.5], [0.0, f, f * (0.5 - y0) - 0.5]])


def find_objects(
    network: Any,
    image: np.ndarray,
    sides: Sequence[float],
    input_size: Sequence[int],
    *,
    obj_ids: Sequence[int] | None = None,
    overlap: float = 0.4,
    min_score: float = 0.7,
    min_area: float = 0.01,
    refine: bool = True,
    batch: int = 16,
    bf16: bool | None = None,
) -> dict[int, Found]:
    """The objects ``network`` finds in ``image`` (H, W, 3 uint8 RGB), scanned with square
    windows of ``sides`` (px, :func:`window_sides`) resized to ``input_size`` (H, W; square).

    ``network`` has ``predict_classes`` (:meth:`kdfvote.model.KDFNet.predict_classes`, or the
    ONNX runner's) and ``obj_ids``. ``obj_ids`` limits the search (default: all). Returns
    ``{obj_id: Found}`` for the objects found (at most one each: the surest); see the module
    docstring for the rules. ``bf16`` goes to ``predict_classes`` (a torch network: None
    runs float32).
    """
    from .data.augment import warp_item

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8 RGB, got {img.dtype} shape {img.shape}")
    size = int(input_size[0])
    if int(input_size[1]) != size:
        raise ValueError(f"input_size: expected a square input, got {tuple(input_size)!r}")
    if not 0.5 <= min_score <= 1:
        raise ValueError(f"min_score: expected a probability in [0.5, 1], got {min_score!r}")
    if not 0 < min_area < 1:
        raise ValueError(f"min_area: expected a fraction of the window in (0, 1), got {min_area!r}")
    all_ids = [int(i) for i in (getattr(network, "obj_ids", None) or [0])]
    wanted = all_ids if obj_ids is None else [int(i) for i in obj_ids]
    for i in wanted:
        if i not in all_ids:
            raise ValueError(f"obj_ids: {i} is not one of the network's objects {all_ids}")
    h, w = img.shape[:2]
    boxes = windows((w, h), sides, overlap)
    if not boxes:
        return {}
    best: dict[int, tuple[float, tuple, tuple]] = {}
    step = max(1, int(batch))
    for b in range(0, len(boxes), step):
        chunk = boxes[b : b + step]
        views = [
            warp_item({"image": img}, _window_affine(*win, size), size)["image"] for win in chunk
        ]
        probs = network.predict_classes(np.stack(views), bf16=bool(bf16))
        for win, p in zip(chunk, probs, strict=True):
            inside = _inner_edges(win, w, h)
            for obj in wanted:
                cand = _candidate(p[1 + all_ids.index(obj)], inside, min_area)
                if cand is None or cand[0] < min_score:
                    continue
                if obj not in best or cand[0] > best[obj][0]:
                    best[obj] = (cand[0], _to_frame(cand[1], win, size), win)
    found = {}
    for obj, (score, box, win) in best.items():
        if refine:
            box, score = _look_again(network, img, box, score, all_ids.index(obj), size, bf16)
        found[obj] = Found(obj, tuple(float(v) for v in box), float(score), win)  # type: ignore[arg-type]
    return found


def _inner_edges(win: tuple[float, float, float], w: int, h: int) -> tuple[bool, bool, bool, bool]:
    """Which of the window's edges (left, top, right, bottom) lie inside the frame: a segment
    cut there goes on outside the window."""
    x0, y0, s = win
    return (x0 > 0.5, y0 > 0.5, x0 + s < w - 0.5, y0 + s < h - 0.5)


def _candidate(prob: np.ndarray, inside, min_area: float) -> tuple[float, tuple] | None:
    """A class's candidate in one window: (mean probability, (x, y, w, h) in the window's
    pixels) of its largest segment, or None where it breaks a rule."""
    import cv2

    seg = (prob > 0.5).astype(np.uint8)
    n = prob.shape[0]
    if seg.sum() < min_area * n * n:
        return None
    count, labels, stats, _ = cv2.connectedComponentsWithStats(seg, connectivity=8)
    masses = np.bincount(labels.ravel(), weights=prob.ravel(), minlength=count)
    k = 1 + int(np.argmax(masses[1:]))
    x, y, bw, bh, area = (int(v) for v in stats[k])
    if area < min_area * n * n:
        return None
    cut = (x == 0, y == 0, x + bw == n, y + bh == n)
    if any(c and i for c, i in zip(cut, inside, strict=True)):
        return None
    if not BOX_RANGE[0] <= max(bw, bh) / n <= BOX_RANGE[1]:
        return None
    return float(masses[k]) / area, (x, y, bw - 1, bh - 1)


def _to_frame(box: tuple, win: tuple[float, float, float], size: int) -> tuple[float, ...]:
    """A box in a window's pixels -> the frame's pixels."""
    x0, y0, s = win
    A = _window_affine(x0, y0, s, size)
    f = float(A[0, 0])
    x, y, bw, bh = box
    return ((x - A[0, 2]) / f, (y - A[1, 2]) / f, bw / f, bh / f)


def _look_again(network, img: np.ndarray, box, score: float, index: int, size: int, bf16):
    """The box of the segment in a crop around ``box`` cut as PoseEstimator cuts it (its side
    :data:`CROP_SCALE` times the box's), where that crop still sees the object; else ``box``."""
    x, y, bw, bh = box
    side = max(bw, bh, 1.0) * CROP_SCALE
    win = (x + bw / 2.0 - side / 2.0 + 0.5, y + bh / 2.0 - side / 2.0 + 0.5, side)
    from .data.augment import warp_item

    view = warp_item({"image": img}, _window_affine(*win, size), size)["image"]
    p = network.predict_classes(view[None], bf16=bool(bf16))[0, 1 + index]
    cand = _candidate(p, (False, False, False, False), 0.01)
    if cand is None:
        return box, score
    return _to_frame(cand[1], win, size), cand[0]
