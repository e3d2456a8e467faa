"""RGB images as the network's input, without torch: shared by the torch model and the
onnxruntime one (:mod:`kdfvote.model`, :mod:`kdfvote.export`), and their checks, which the
pipeline's entry points call first (:func:`check_image`).

An image is H x W x 3 RGB, either uint8 (0-255) or floating point in [0, 1]. Anything else is
refused with a message that says what was expected and how to convert, rather than reaching the
network (a float image in 0-255 gives fields of inf, and a vote error that names the fields).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["FLOAT_SLACK", "check_image", "images_nchw"]

#: Float images may overshoot [0, 1] by this much (resampling round-off), no more.
FLOAT_SLACK = 1e-3

_EXPECTED = "an H x W x 3 RGB image (uint8 0-255, or floats in [0, 1])"


def _shape_hint(shape: tuple[int, ...]) -> str:
    if len(shape) == 2 or (len(shape) == 3 and shape[2] == 1):
        return "; a grayscale image? np.repeat(image.reshape(H, W, 1), 3, axis=2)"
    if len(shape) == 3 and shape[2] == 4:
        return "; RGBA? image[..., :3]"
    if len(shape) == 3 and shape[0] in (1, 3) and shape[2] not in (1, 3, 4):
        return "; it looks channels-first (3, H, W): image.transpose(1, 2, 0)"
    return ""


def _check_values(arr: np.ndarray, name: str) -> None:
    """dtype and range of an image (or a stack of them, ``name`` naming it)."""
    kind = arr.dtype.kind
    if arr.dtype == np.uint8:
        return
    if kind in "iu":
        lo, hi = (int(arr.min()), int(arr.max())) if arr.size else (0, 0)
        fix = "image.astype(np.uint8)" if 0 <= lo and hi <= 255 else "scale it to 0-255 first"
        raise TypeError(
            f"{name}: expected {_EXPECTED}, got dtype {arr.dtype} (values {lo}..{hi}): {fix}"
        )
    if kind != "f":
        raise TypeError(f"{name}: expected {_EXPECTED}, got dtype {arr.dtype}")
    if not arr.size:
        return
    finite = np.isfinite(arr)
    if not finite.all():
        idx = [int(i) for i in np.argwhere(~finite)[0]]
        raise ValueError(f"{name}: expected finite values, found {arr[tuple(idx)]} at {idx}")
    flo, fhi = float(arr.min()), float(arr.max())
    if flo < -FLOAT_SLACK or fhi > 1 + FLOAT_SLACK:
        hint = (
            ": it looks like 0-255; pass image.astype(np.uint8), or image / 255"
            if 0 <= flo and fhi <= 255
            else ""
        )
        raise ValueError(
            f"{name}: a float image must hold values in [0, 1], found {flo:g}..{fhi:g}{hint}"
        )


def check_image(image: Any, name: str = "image") -> np.ndarray:
    """``image`` as an H x W x 3 NumPy array, unchanged, after checking that it is one: shape
    (H, W, 3) with H, W >= 1; dtype uint8 (0-255) or floating point with finite values in
    [0, 1] (to :data:`FLOAT_SLACK`).

    Raises:
        TypeError: not an array of numbers, or a dtype other than uint8 or float (uint16,
            int64, bool, ...; the message says how to convert).
        ValueError: another shape (grayscale, RGBA and channels-first are named), non-finite
            values, or a float image outside [0, 1] (one in 0-255 is named as such).
    """
    try:
        arr = np.asarray(image)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected {_EXPECTED}, got {type(image).__name__}") from exc
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name}: expected {_EXPECTED}, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(
            f"{name}: expected {_EXPECTED}, got shape {arr.shape}{_shape_hint(arr.shape)}"
        )
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name}: expected an image of at least 1 x 1 pixels, got {arr.shape}")
    _check_values(arr, name)
    return arr


def _unit_float(image: np.ndarray) -> np.ndarray:
    """float32 in [0, 1]: uint8 scaled by 1 / 255, floats taken as they are."""
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    return image.astype(np.float32, copy=False)


def images_nchw(images: Any) -> np.ndarray:
    """An H x W x 3 image, a list of them (one size) or an N x H x W x 3 array -> N x 3 x H x W
    float32 (uint8 scaled to [0, 1], floats in [0, 1] taken as they are), each checked as
    :func:`check_image` does."""
    if isinstance(images, (list, tuple)):
        if not images:
            raise ValueError("images: empty list")
        checked = [check_image(im, f"images[{i}]") for i, im in enumerate(images)]
        shapes = {im.shape for im in checked}
        if len(shapes) != 1:
            raise ValueError(f"images: all images must have one size, got {sorted(shapes)}")
        x = np.stack([_unit_float(im) for im in checked])
    else:
        try:
            arr = np.asarray(images)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"images: expected {_EXPECTED} or a stack of them") from exc
        if arr.ndim == 3:
            arr = check_image(arr, "images")[None]
        elif arr.ndim == 4 and arr.shape[0] >= 1 and arr.shape[-1] == 3:
            check_image(arr[0], "images[0]")  # shape and dtype, with the hints
            _check_values(arr, "images")
        else:
            hint = _shape_hint(arr.shape[1:]) if arr.ndim == 4 else ""
            raise ValueError(
                f"images: expected H x W x 3 RGB image(s), got shape {arr.shape}{hint}"
            )
        x = _unit_float(arr)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))
