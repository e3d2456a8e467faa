"""Training-time augmentation: object-centred crops and photometric jitter.

Everything is deterministic under the ``np.random.Generator`` passed in: the same generator state
gives the same output. Pixel convention (see DESIGN.md): the centre of pixel ``[row i, col j]`` is
``(x=j, y=i)``, so a crop is the affine map ``x' = s * x + tx`` (``y' = s * y + ty``) that OpenCV's
``warpAffine`` applies with the same convention; keypoints and intrinsics go through the same map.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

__all__ = [
    "PHOTOMETRIC_SETTINGS",
    "at_sensor_resolution",
    "augment",
    "bbox_from_mask",
    "check_photometric",
    "crop_around",
    "crop_scale",
    "photometric",
    "random_window",
    "warp_item",
]

#: Keys resampled as images (bilinear) and as label maps (nearest) by :func:`crop_around`.
_IMAGE_KEYS = ("image",)
_MASK_KEYS = ("mask", "mask_visib", "mask_occluded", "depth", "instance")


def _cv2():
    try:
        import cv2
    except ImportError as e:  # pragma: no cover - opencv is in the geometry extra
        raise ImportError(
            "kdfvote.data.augment needs OpenCV: pip install 'kdfvote[geometry]'"
        ) from e
    return cv2


def bbox_from_mask(mask: np.ndarray) -> tuple[float, float, float, float]:
    """Tight (x, y, w, h) box of a mask's nonzero pixels, BOP's convention: w = x_max - x_min.

    Raises:
        ValueError: if the mask is not 2-D or has no nonzero pixel.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask: expected shape (H, W), got {m.shape}")
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    if rows.size == 0:
        raise ValueError("mask: empty (no object pixel), cannot find a bounding box")
    x0, x1, y0, y1 = cols[0], cols[-1], rows[0], rows[-1]
    return float(x0), float(y0), float(x1 - x0), float(y1 - y0)


def _out_wh(out_size: int | tuple[int, int]) -> tuple[int, int]:
    if isinstance(out_size, (int, np.integer)):
        w = h = int(out_size)
    else:
        try:
            w, h = (int(v) for v in out_size)
        except (TypeError, ValueError) as e:
            raise ValueError(f"out_size: expected an int or (W, H), got {out_size!r}") from e
    if w <= 0 or h <= 0:
        raise ValueError(f"out_size: expected positive sizes, got {out_size!r}")
    return w, h


def _item_bbox(item: dict) -> tuple[float, float, float, float]:
    if item.get("bbox") is not None:
        b = np.asarray(item["bbox"], dtype=np.float64).reshape(-1)
        if b.shape != (4,) or not np.all(np.isfinite(b)):
            raise ValueError(f"item['bbox']: expected finite (x, y, w, h), got {item['bbox']!r}")
        if b[2] >= 0 and b[3] >= 0:
            return float(b[0]), float(b[1]), float(b[2]), float(b[3])
    for key in ("mask", "mask_visib"):
        m = item.get(key)
        if m is not None and np.any(m):
            return bbox_from_mask(m)
    raise ValueError("item: needs a 'bbox' with w, h >= 0 or a nonempty 'mask' to crop around")


def crop_around(
    item: dict,
    out_size: int | tuple[int, int],
    rng: np.random.Generator | None = None,
    *,
    scale_range: tuple[float, float] = (1.1, 1.5),
    jitter: float = 0.15,
) -> dict:
    """Crop a square-ish window around the object and resize it to ``out_size``.

    The window's longer side is ``max(w, h) * scale`` of the object's box (``item["bbox"]`` if
    present, else the box of ``item["mask"]``; boxes follow BOP: the pixel centres from ``(x, y)``
    to ``(x + w, y + h)``), ``scale`` uniform in ``scale_range``; its centre is
    the box centre shifted by up to ``jitter * max(w, h) * scale`` in x and y. With ``rng=None`` the
    crop is centred and ``scale`` is the mean of ``scale_range``. The window has the aspect ratio of
    the output, so pixels stay square.

    Args:
        item: dict with ``image`` (H, W, 3) uint8 and optionally ``mask``, ``mask_visib``,
            ``mask_occluded``, ``depth``, ``instance`` (H, W), ``keypoints_2d`` (K, 2) (x, y),
            ``K`` (3, 3), ``bbox`` (x, y, w, h).
        out_size: output size, ``int`` for square or ``(W, H)``.
        rng: source of randomness; None for the deterministic centred crop.
        scale_range: (min, max) enlargement of the box, both > 0.
        jitter: maximum shift of the centre as a fraction of the window size, >= 0.

    Returns:
        A new dict: every present key above transformed (image bilinear, label maps nearest,
        keypoints and ``bbox`` mapped, ``K`` updated so that projecting with it gives crop
        coordinates), other keys copied unchanged, plus ``"crop"``: the (2, 3) float64 affine from
        original to crop pixel coordinates. Pixels from outside the source image are 0.
    """
    out_w, out_h = _out_wh(out_size)
    lo, hi = (float(v) for v in scale_range)
    if not (0 < lo <= hi and np.isfinite(hi)):
        raise ValueError(f"scale_range: expected 0 < min <= max, got {scale_range!r}")
    if not (jitter >= 0 and np.isfinite(jitter)):
        raise ValueError(f"jitter: expected a finite value >= 0, got {jitter!r}")
    if "image" not in item:
        raise ValueError("item: missing 'image'")

    x, y, w, h = _item_bbox(item)
    cx, cy = x + w / 2.0, y + h / 2.0  # BOP boxes: (x, y) to (x + w, y + h), pixel centres
    if rng is None:
        scale, dx, dy = (lo + hi) / 2.0, 0.0, 0.0
    else:
        scale = float(rng.uniform(lo, hi))
        dx, dy = (float(v) for v in rng.uniform(-jitter, jitter, size=2))
    side = max(w, h, 1.0) * scale
    cx += dx * side
    cy += dy * side
    f = max(out_w, out_h) / side  # output pixels per source pixel
    tx = (out_w - 1) / 2.0 - f * cx
    ty = (out_h - 1) / 2.0 - f * cy
    A = np.array([[f, 0.0, tx], [0.0, f, ty]], dtype=np.float64)
    return warp_item(item, A, (out_w, out_h))


def warp_item(item: dict, A: np.ndarray, out_size: int | tuple[int, int]) -> dict:
    """Apply the (2, 3) affine ``A`` (source to output pixel coordinates) to an item dict.

    Every present key of :func:`crop_around` is transformed (image bilinear, label maps nearest,
    keypoints, ``bbox`` and ``K`` mapped); ``"crop"`` is set to ``A``. ``A`` must be a uniform
    scale plus a shift, so that pixels stay square.
    """
    cv2 = _cv2()
    out_w, out_h = _out_wh(out_size)
    A = np.asarray(A, dtype=np.float64)
    f = float(A[0, 0])
    tx, ty = float(A[0, 2]), float(A[1, 2])
    out = dict(item)
    for key in _IMAGE_KEYS + _MASK_KEYS:
        if key not in item or item[key] is None:
            continue
        src = np.asarray(item[key])
        interp = cv2.INTER_LINEAR if key in _IMAGE_KEYS else cv2.INTER_NEAREST
        out[key] = _warp(cv2, src, A, (out_w, out_h), interp, key)
    if item.get("keypoints_2d") is not None:
        kp = np.asarray(item["keypoints_2d"], dtype=np.float64)
        if kp.ndim != 2 or kp.shape[1] != 2:
            raise ValueError(f"item['keypoints_2d']: expected shape (K, 2), got {kp.shape}")
        out["keypoints_2d"] = kp * f + np.array([tx, ty])
    if item.get("K") is not None:
        K = np.asarray(item["K"], dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"item['K']: expected shape (3, 3), got {K.shape}")
        out["K"] = np.vstack([A, [0.0, 0.0, 1.0]]) @ K
    if item.get("bbox") is not None:
        bx, by, bw, bh = np.asarray(item["bbox"], dtype=np.float64).reshape(4)
        out["bbox"] = np.array([bx * f + tx, by * f + ty, bw * f, bh * f])
    out["crop"] = A
    return out


def random_window(
    item: dict,
    out_size: int | tuple[int, int],
    rng: np.random.Generator,
    *,
    scale_range: tuple[float, float] = (0.9, 1.1),
    keypoint_fraction: float = 0.5,
) -> dict:
    """A window of ``out_size`` at (nearly) the image's own scale, placed on the object.

    For fully convolutional training on crops smaller than the images the network will see at
    inference: distances keep their pixel scale (``scale`` uniform in ``scale_range``, output
    pixels per source pixel). The window's centre is a projected keypoint (with probability
    ``keypoint_fraction``) or a random object pixel, shifted by up to a quarter of the window.

    Args:
        item: as for :func:`crop_around` (``image``, ``mask``, ``keypoints_2d``, ...).
        out_size: output size, ``int`` for square or ``(W, H)``.
        rng: source of randomness.
        scale_range: (min, max) scale, both > 0.
        keypoint_fraction: probability in [0, 1] of centring on a keypoint.

    Returns:
        The transformed item, as :func:`crop_around`.
    """
    out_w, out_h = _out_wh(out_size)
    lo, hi = (float(v) for v in scale_range)
    if not (0 < lo <= hi and np.isfinite(hi)):
        raise ValueError(f"scale_range: expected 0 < min <= max, got {scale_range!r}")
    if not 0.0 <= float(keypoint_fraction) <= 1.0:
        raise ValueError(f"keypoint_fraction: expected a number in [0, 1], got {keypoint_fraction}")
    if "image" not in item:
        raise ValueError("item: missing 'image'")
    kp = item.get("keypoints_2d")
    mask = item.get("mask")
    ys, xs = np.nonzero(np.asarray(mask)) if mask is not None else (np.zeros(0), np.zeros(0))
    if kp is not None and len(kp) and (rng.random() < keypoint_fraction or len(xs) == 0):
        cx, cy = np.asarray(kp, dtype=np.float64)[rng.integers(len(kp))]
    elif len(xs):
        j = int(rng.integers(len(xs)))
        cx, cy = float(xs[j]), float(ys[j])
    else:
        ih, iw = np.shape(item["image"])[:2]
        cx, cy = (iw - 1) / 2.0, (ih - 1) / 2.0
    f = float(rng.uniform(lo, hi))
    cx += float(rng.uniform(-0.25, 0.25)) * out_w / f
    cy += float(rng.uniform(-0.25, 0.25)) * out_h / f
    A = np.array([[f, 0.0, (out_w - 1) / 2.0 - f * cx], [0.0, f, (out_h - 1) / 2.0 - f * cy]])
    return warp_item(item, A, (out_w, out_h))


def _warp(cv2, src: np.ndarray, A: np.ndarray, size: tuple[int, int], interp: int, key: str):
    if src.ndim not in (2, 3):
        raise ValueError(f"item[{key!r}]: expected (H, W) or (H, W, C), got shape {src.shape}")
    dtype = src.dtype
    work = src.astype(np.uint8) if dtype == np.bool_ else src
    if work.dtype == np.int64 or work.dtype == np.float64 and interp == cv2.INTER_NEAREST:
        work = work.astype(np.float32 if work.dtype == np.float64 else np.int32)
    res = cv2.warpAffine(
        np.ascontiguousarray(work),
        A,
        size,
        flags=interp,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    if src.ndim == 3 and res.ndim == 2:  # OpenCV drops a trailing axis of size 1
        res = res[..., None]
    return res.astype(dtype, copy=False)


def photometric(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    brightness: float = 0.25,
    contrast: float = 0.25,
    saturation: float = 0.25,
    hue: float = 0.03,
    blur_prob: float = 0.3,
    blur_sigma: tuple[float, float] = (0.3, 1.2),
    noise_std: tuple[float, float] = (0, 8),
    jpeg_prob: float = 0.0,
    jpeg_quality: tuple[float, float] = (50, 95),
) -> np.ndarray:
    """Colour jitter, optional Gaussian blur, Gaussian noise and JPEG compression on an RGB uint8
    image.

    In this order: brightness (x factor in [1-b, 1+b]), contrast (blend with the mean grey by a
    factor in [1-c, 1+c]), saturation (blend with the grey image), hue (shift by up to ``hue`` of a
    full turn), with probability ``blur_prob`` a Gaussian blur (sigma uniform in ``blur_sigma``,
    pixels), then additive noise with a standard deviation uniform in ``noise_std`` (grey levels),
    and last, with probability ``jpeg_prob``, a JPEG round trip at a quality uniform in
    ``jpeg_quality`` (1-100): the 8x8 blocks, ringing and halved colour resolution of a camera's or
    a video's compression, which a render has none of.
    The keywords are :data:`PHOTOMETRIC_SETTINGS`; a training run takes them as
    ``TrainConfig.photometric`` (``kdfvote train --photometric JSON``).

    Args:
        image: (H, W, 3) uint8 RGB.
        rng: source of randomness (the same state gives the same output).

    Returns:
        (H, W, 3) uint8, a new array.
    """
    cv2 = _cv2()
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
    for name, v in (
        ("brightness", brightness),
        ("contrast", contrast),
        ("saturation", saturation),
        ("hue", hue),
    ):
        if not (0 <= v and np.isfinite(v)):
            raise ValueError(f"{name}: expected a finite value >= 0, got {v!r}")
    for name, prob in (("blur_prob", blur_prob), ("jpeg_prob", jpeg_prob)):
        if not 0 <= prob <= 1:
            raise ValueError(f"{name}: expected a probability in [0, 1], got {prob!r}")
    q_lo, q_hi = _range(jpeg_quality, "jpeg_quality")
    if not 1 <= q_lo <= q_hi <= 100:
        raise ValueError(f"jpeg_quality: expected 1 <= min <= max <= 100, got {jpeg_quality!r}")
    n_lo, n_hi = _range(noise_std, "noise_std")
    b_lo, b_hi = _range(blur_sigma, "blur_sigma")
    if b_lo <= 0:
        raise ValueError(f"blur_sigma: expected 0 < min <= max, got {blur_sigma!r}")

    # Draw every random number up front, always the same count, so the stream is reproducible.
    b, c, s = (float(v) for v in rng.uniform(-1.0, 1.0, size=3))
    h = float(rng.uniform(-hue, hue))
    do_blur = bool(rng.random() < blur_prob)
    sigma = float(rng.uniform(b_lo, b_hi))
    std = float(rng.uniform(n_lo, n_hi))
    # (drawn only where asked for: the streams of settings without it stay as they were)
    jpeg = int(round(rng.uniform(q_lo, q_hi))) if jpeg_prob > 0 and rng.random() < jpeg_prob else 0

    x: np.ndarray = img.astype(np.float32)  # stays float32: Python scalars do not widen it
    x *= 1.0 + brightness * b
    grey = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    x = (x - float(grey.mean())) * (1.0 + contrast * c) + float(grey.mean())
    grey = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    x = (x - grey[..., None]) * (1.0 + saturation * s) + grey[..., None]
    x = np.clip(x, 0, 255).astype(np.float32, copy=False)
    if h != 0:
        hsv = cv2.cvtColor(x / 255.0, cv2.COLOR_RGB2HSV)  # float: H in degrees [0, 360)
        hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * h, 360.0)
        x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255.0
    if do_blur:
        x = cv2.GaussianBlur(x, (0, 0), sigmaX=float(sigma))
    if std > 0:
        x = x + rng.standard_normal(x.shape, dtype=np.float32) * np.float32(std)
    out = np.clip(np.rint(x), 0, 255).astype(np.uint8)
    if jpeg:
        ok, data = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg])
        if not ok:  # pragma: no cover - OpenCV encodes any (H, W, 3) uint8
            raise RuntimeError("OpenCV could not JPEG-encode the image")
        out = cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return out


def crop_scale(crop: Any) -> float:
    """How many crop pixels one pixel of the source image spans: ``sqrt(|det|)`` of the crop's
    (2, 3) affine (``x' = A x + t``)."""
    a = np.asarray(crop, dtype=np.float64)
    if a.shape != (2, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"crop: expected a finite (2, 3) affine, got {a.shape}")
    det = abs(float(np.linalg.det(a[:, :2])))
    if det <= 0:
        raise ValueError("crop: expected an invertible affine, got a singular one")
    return float(np.sqrt(det))


def at_sensor_resolution(
    image: np.ndarray, scale: float, jitter: Callable[[np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """``image`` as a camera ``scale`` times coarser than it gives it once cropped and enlarged.

    A crop rendered directly at the network's resolution (``ObjectCrops``) is sharp; the same
    object in a photograph covers fewer sensor pixels, which the estimator's crop enlarges. So the
    image is shrunk by ``scale`` (an area average: a sensor pixel integrates its patch),
    ``jitter`` runs there (blur and noise get the sensor's grain, not the crop's), and the result
    is enlarged back with the bilinear interpolation of :func:`crop_around`. The two resizes are
    each other's inverse map, so keypoints and masks stay where they are. ``scale <= 1`` (a crop
    shrunk from a finer camera): ``jitter`` at the image's own size.

    Args:
        image: (H, W, 3) uint8.
        scale: crop pixels per sensor pixel (:func:`crop_scale` of the item's ``crop``).
        jitter: applied at the sensor's resolution (e.g. :func:`photometric` with a generator);
            None: resampling only.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
    if not (isinstance(scale, (int, float, np.floating)) and np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: expected a finite number > 0, got {scale!r}")
    h, w = img.shape[:2]
    small = (max(4, round(w / scale)), max(4, round(h / scale)))
    if scale <= 1 or small[0] >= w:
        return jitter(img) if jitter is not None else img.copy()
    cv2 = _cv2()
    x = cv2.resize(img, small, interpolation=cv2.INTER_AREA)
    if jitter is not None:
        x = jitter(x)
    return cv2.resize(x, (w, h), interpolation=cv2.INTER_LINEAR)


#: The keywords of :func:`photometric`, with their defaults (read from its signature).
PHOTOMETRIC_SETTINGS: dict[str, Any] = {
    name: p.default
    for name, p in inspect.signature(photometric).parameters.items()
    if p.kind is inspect.Parameter.KEYWORD_ONLY
}


def _range(v: Any, name: str) -> tuple[float, float]:
    """A (min, max) pair of finite numbers with 0 <= min <= max."""
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a (min, max) pair of numbers, got {v!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
        raise ValueError(f"{name}: expected 0 <= min <= max, finite, got {v!r}")
    return lo, hi


def check_photometric(settings: Any, arg: str = "photometric") -> dict[str, Any]:
    """``settings`` as :func:`photometric` keywords (a copy), checked before any image is made:
    a mapping of :data:`PHOTOMETRIC_SETTINGS` names; ranges as 2-element lists or tuples. An
    unknown name or a bad value is a ``ValueError`` naming ``arg`` and the setting."""
    if settings is None:
        return {}
    if not isinstance(settings, Mapping):
        raise ValueError(f"{arg}: expected a mapping of photometric settings, got {settings!r}")
    unknown = sorted(set(settings) - set(PHOTOMETRIC_SETTINGS))
    if unknown:
        raise ValueError(
            f"{arg}: unknown setting(s) {unknown}; expected some of {list(PHOTOMETRIC_SETTINGS)}"
        )
    out: dict[str, Any] = {
        k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in settings.items()
    }
    for k, v in out.items():
        pair = isinstance(PHOTOMETRIC_SETTINGS[k], tuple)
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not (isinstance(v, tuple) if pair else number):
            want = "a (min, max) pair" if pair else "a number"
            raise ValueError(f"{arg}: {k} expected {want}, got {v!r}")
    try:  # the values' own checks, on a tiny image
        photometric(np.zeros((2, 2, 3), np.uint8), np.random.default_rng(0), **out)
    except ValueError as e:
        raise ValueError(f"{arg}: {e}") from None
    return out


def augment(item: dict[str, Any], out_size: int | tuple[int, int], rng: np.random.Generator):
    """:func:`crop_around` with ``rng`` followed by :func:`photometric` on the cropped image."""
    out = crop_around(item, out_size, rng)
    out["image"] = photometric(out["image"], rng)
    return out
