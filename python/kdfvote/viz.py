"""Pictures: distance fields as heatmaps, keypoints and 3D boxes drawn on images, saved as PNG.

All drawing works on copies of HxWx3 uint8 RGB images (the package's image convention) with
OpenCV; :func:`save_png` writes atomically (temporary file, then rename).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._io import atomic_write

__all__ = [
    "ESTIMATE",
    "TRUTH",
    "box_corners",
    "draw_axes",
    "draw_box",
    "draw_keypoints",
    "draw_legend",
    "draw_outline",
    "draw_pose",
    "field_heatmap",
    "fill_silhouette",
    "grid",
    "overlay_mask",
    "save_png",
    "silhouette",
    "titled",
]

#: The colours of a pose estimate (an outline) and of the ground truth (a fill), RGB.
ESTIMATE = (0, 230, 255)
TRUTH = (255, 0, 255)
#: The colours of the x, y and z axes of a drawn pose, RGB.
AXES = ((255, 60, 60), (60, 255, 60), (60, 140, 255))

# A colour per keypoint (RGB), cycling for K > 10.
_PALETTE = np.array(
    [
        [230, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 212],
    ],
    dtype=np.uint8,
)


def _cv2():
    try:
        import cv2
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("kdfvote.viz needs OpenCV: pip install 'kdfvote[geometry]'") from e
    return cv2


def _rgb(image: np.ndarray, name: str = "image") -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"{name}: expected shape (H, W, 3) or (H, W), got {img.shape}")
    if img.dtype != np.uint8:
        raise TypeError(f"{name}: expected dtype uint8, got {img.dtype}")
    return np.ascontiguousarray(img).copy()


def color(k: int) -> tuple[int, int, int]:
    """The drawing colour of keypoint k."""
    return tuple(int(c) for c in _PALETTE[k % len(_PALETTE)])  # type: ignore[return-value]


def field_heatmap(kdf: np.ndarray, mask: np.ndarray | None = None, *, period: float = 16.0):
    """A distance field (H, W) as an RGB picture: colour by distance, with iso-distance rings
    every ``period`` pixels (the circles the vote intersects); pixels outside ``mask`` are dimmed.

    Returns:
        (H, W, 3) uint8.
    """
    cv2 = _cv2()
    d = np.asarray(kdf, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"kdf: expected one field of shape (H, W), got {d.shape}")
    finite = np.isfinite(d)
    top = float(d[finite].max()) if finite.any() else 1.0
    norm = np.clip(np.where(finite, d, 0) / max(top, 1e-6), 0, 1)
    img = cv2.applyColorMap((255 * (1 - norm)).astype(np.uint8), cv2.COLORMAP_TURBO)
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    ring = np.abs((d / period) - np.round(d / period)) * period < 0.6
    img[ring & finite] = (img[ring & finite] * 0.35).astype(np.uint8)
    if mask is not None:
        m = np.asarray(mask).astype(bool)
        img[~m] = (img[~m] * 0.35).astype(np.uint8)
    return img


def overlay_mask(image: np.ndarray, mask: np.ndarray, rgb=(0, 200, 255), alpha: float = 0.45):
    """``image`` with ``mask`` (H, W) tinted in ``rgb``."""
    img = _rgb(image)
    m = np.asarray(mask).astype(bool)
    if m.shape != img.shape[:2]:
        raise ValueError(f"mask: expected shape {img.shape[:2]}, got {m.shape}")
    tint = np.array(rgb, dtype=np.float32)
    img[m] = ((1 - alpha) * img[m] + alpha * tint).astype(np.uint8)
    return img


def draw_keypoints(
    image: np.ndarray,
    keypoints: np.ndarray,
    *,
    truth: np.ndarray | None = None,
    radius: int = 4,
    labels: bool = True,
) -> np.ndarray:
    """Voted keypoints (K, 2) as filled dots, ``truth`` (K, 2) as rings, joined by a line.
    Keypoints outside the image or NaN are skipped."""
    cv2 = _cv2()
    img = _rgb(image)
    kps = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    for k, p in enumerate(kps):
        c = color(k)
        if truth is not None and np.all(np.isfinite(truth[k])):
            q = tuple(int(round(v)) for v in truth[k])
            cv2.circle(img, q, radius + 2, c, 1, cv2.LINE_AA)
            if np.all(np.isfinite(p)):
                cv2.line(img, q, tuple(int(round(v)) for v in p), c, 1, cv2.LINE_AA)
        if not np.all(np.isfinite(p)):
            continue
        q = tuple(int(round(v)) for v in p)
        cv2.circle(img, q, radius, c, -1, cv2.LINE_AA)
        if labels:
            _label(img, str(k), (q[0] + radius + 1, q[1] - radius - 1), c)
    return img


def _label(img: np.ndarray, text: str, at: tuple[int, int], rgb, scale: float = 0.4) -> None:
    """``text`` with its baseline-left corner near ``at``, moved inside the image so that no
    part is clipped, on a dark halo so that it reads on any background."""
    cv2 = _cv2()
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    h, w = img.shape[:2]
    x = int(min(max(at[0], 1), max(1, w - tw - 1)))
    y = int(min(max(at[1], th + 1), max(th + 1, h - base - 1)))
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, text, (x, y), font, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), font, scale, tuple(int(v) for v in rgb), 1, cv2.LINE_AA)


def box_corners(points: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned 3D bounding box of model points (N, 3)."""
    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(0), p.max(0)
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


_BOX_EDGES = (
    (0, 1),
    (0, 2),
    (1, 3),
    (2, 3),
    (4, 5),
    (4, 6),
    (5, 7),
    (6, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
)


def draw_box(image, K, R, t, corners, *, rgb=(0, 255, 0), thickness: int = 2) -> np.ndarray:
    """The 3D box ``corners`` (8, 3) (see :func:`box_corners`) in pose (R, t), drawn with K."""
    cv2 = _cv2()
    img = _rgb(image)
    uv = _project(K, R, t, corners)
    if uv is None or not np.all(np.isfinite(uv)) or np.abs(uv).max() > 1e6:
        return img  # behind the camera or absurdly far off: nothing sensible to draw
    for a, b in _BOX_EDGES:
        pa = tuple(int(round(v)) for v in uv[a])
        pb = tuple(int(round(v)) for v in uv[b])
        cv2.line(img, pa, pb, tuple(int(c) for c in rgb), thickness, cv2.LINE_AA)
    return img


def _project(K, R, t, points) -> np.ndarray | None:
    cam = np.asarray(points, float) @ np.asarray(R, float).T + np.asarray(t, float).reshape(3)
    if np.any(cam[:, 2] <= 0):
        return None  # behind the camera: nothing sensible to draw
    uv = cam @ np.asarray(K, float).T
    return uv[:, :2] / uv[:, 2:]


def draw_axes(image, K, R, t, length: float, *, thickness: int = 2) -> np.ndarray:
    """The model frame's x, y, z axes (red, green, blue; ``length`` in model units) in pose
    (R, t), drawn with K from the model's origin."""
    cv2 = _cv2()
    img = _rgb(image)
    uv = _project(K, R, t, np.vstack([np.zeros(3), np.eye(3) * float(length)]))
    if uv is None or not np.all(np.isfinite(uv)) or np.abs(uv).max() > 1e6:
        return img
    o = tuple(int(round(v)) for v in uv[0])
    for axis in range(3):
        end = tuple(int(round(v)) for v in uv[axis + 1])
        cv2.line(img, o, end, AXES[axis], thickness, cv2.LINE_AA)
    return img


def silhouette(mesh, K, R, t, height: int, width: int) -> np.ndarray:
    """(H, W) bool: the pixels ``mesh`` (:class:`kdfvote.data.mesh.Mesh`) covers in pose (R, t),
    from the Rust rasterizer."""
    from .data.render import render

    out = render(mesh, (np.asarray(R, float), np.asarray(t, float)), K, width, height)
    return np.asarray(out.mask(0), dtype=bool)


def draw_outline(image, mask: np.ndarray, *, rgb=ESTIMATE, thickness: int = 2) -> np.ndarray:
    """The outline of a silhouette ``mask`` (H, W) drawn on ``image``."""
    cv2 = _cv2()
    img = _rgb(image)
    m = np.asarray(mask).astype(np.uint8)
    if m.shape != img.shape[:2]:
        raise ValueError(f"mask: expected shape {img.shape[:2]}, got {m.shape}")
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, tuple(int(c) for c in rgb), thickness, cv2.LINE_AA)
    return img


def fill_silhouette(
    image, mask: np.ndarray, *, rgb=TRUTH, alpha: float = 0.5, min_width: int = 6
) -> np.ndarray:
    """``mask`` (H, W) filled in ``rgb`` over ``image`` (the ground truth's style). A mask
    thinner than ``min_width`` px (a stick seen side-on) is widened to it, so that an outline
    drawn over it leaves the fill visible (the width: twice the median distance of its pixels
    to its edge)."""
    cv2 = _cv2()
    m = np.asarray(mask).astype(np.uint8)
    if m.any():
        inside = cv2.distanceTransform(np.pad(m, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        grow = int(np.ceil(min_width / 2 - 2 * float(np.median(inside[m > 0]))))
        if grow > 0:
            m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1,) * 2))
    return overlay_mask(image, m > 0, rgb=rgb, alpha=alpha)


def draw_pose(
    image,
    K,
    R,
    t,
    *,
    mesh=None,
    keypoints_3d=None,
    rgb=ESTIMATE,
    axes: float | None = None,
) -> np.ndarray:
    """A pose drawn on ``image``: the outline of ``mesh`` rendered in it (else the 3D box of
    ``keypoints_3d``, or the line through them when they are collinear), and the model axes
    (``axes`` long in model units; default half the model's extent)."""
    img = _rgb(image)
    pts = np.asarray(mesh.vertices if mesh is not None else keypoints_3d, float)
    extent = float(np.linalg.norm(pts.max(0) - pts.min(0))) if len(pts) else 1.0
    if mesh is not None:
        img = draw_outline(img, silhouette(mesh, K, R, t, *img.shape[:2]), rgb=rgb)
    elif keypoints_3d is not None:
        from .geometry.axial import is_collinear

        if len(pts) >= 3 and not is_collinear(pts):
            img = draw_box(img, K, R, t, box_corners(pts), rgb=rgb)
        else:
            along = pts @ (pts[-1] - pts[0])
            uv = _project(K, R, t, pts[[int(np.argmin(along)), int(np.argmax(along))]])
            if uv is not None and np.abs(uv).max() < 1e6:
                a, b = (tuple(int(round(v)) for v in p) for p in uv)
                _cv2().line(img, a, b, tuple(int(c) for c in rgb), 3, _cv2().LINE_AA)
    return draw_axes(img, K, R, t, 0.5 * extent if axes is None else axes)


def draw_legend(image, entries: list[tuple]) -> np.ndarray:
    """A legend in the top-left corner: one line per ``(rgb, label)`` or ``(rgb, label, mark)``,
    ``mark`` one of "fill" (a patch, default), "outline", "dot", "ring", "line", "none"."""
    cv2 = _cv2()
    img = _rgb(image)
    y = 4
    for rgb, text, *rest in entries:
        c, mark = tuple(int(v) for v in rgb), (rest[0] if rest else "fill")
        if mark in ("fill", "outline"):
            cv2.rectangle(img, (4, y), (14, y + 10), c, -1 if mark == "fill" else 2)
        elif mark in ("dot", "ring"):
            cv2.circle(img, (9, y + 5), 4, c, -1 if mark == "dot" else 1, cv2.LINE_AA)
        elif mark == "line":
            cv2.line(img, (3, y + 5), (15, y + 5), c, 2, cv2.LINE_AA)
        _label(img, text, (4 if mark == "none" else 18, y + 10), (255, 255, 255), scale=0.4)
        y += 15
    return img


def titled(image, title: str, *, height: int = 22) -> np.ndarray:
    """``image`` with a white strip above it holding ``title`` (shrunk to fit the width)."""
    cv2 = _cv2()
    img = _rgb(image)
    w = img.shape[1]
    scale = 0.5
    while scale > 0.25 and cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] > w - 6:
        scale -= 0.05
    strip = np.full((height, w, 3), 255, np.uint8)
    (tw, th), _ = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    org = (max(3, (w - tw) // 2), (height + th) // 2)
    cv2.putText(strip, title, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([strip, img])


def grid(images: list[np.ndarray], cols: int | None = None, pad: int = 4) -> np.ndarray:
    """Tile equally sized RGB images into one picture."""
    if not images:
        raise ValueError("images: expected at least one image")
    imgs = [_rgb(i, f"images[{n}]") for n, i in enumerate(images)]
    h, w = imgs[0].shape[:2]
    if any(i.shape[:2] != (h, w) for i in imgs):
        raise ValueError("images: expected images of one size")
    cols = cols or len(imgs)
    rows = -(-len(imgs) // cols)
    out = np.full((rows * h + (rows + 1) * pad, cols * w + (cols + 1) * pad, 3), 255, np.uint8)
    for n, img in enumerate(imgs):
        r, c = divmod(n, cols)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        out[y : y + h, x : x + w] = img
    return out


def save_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an RGB (or grey) uint8 image as PNG atomically; returns the path."""
    cv2 = _cv2()
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3):
        raise ValueError(f"image: expected (H, W[, 3]) uint8, got {img.shape} {img.dtype}")
    path = Path(path)
    ok, buf = cv2.imencode(".png", img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    return atomic_write(path, buf.tobytes())
