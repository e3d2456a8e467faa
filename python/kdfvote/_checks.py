"""Argument checks shared by the vote, geometry and metrics: one place, one wording per check.

Imports only NumPy, so the vote's leaf (:mod:`kdfvote.voting._inputs`), :mod:`kdfvote.geometry`
and :mod:`kdfvote.evaluation.metrics` can all import it without importing each other.

Two message families live here, because tests and users rely on both: the vote's
(``"n_voters: expected an integer >= 3, got 2"``) and geometry's (``"K must be finite (no NaN or
inf)"``). Each helper keeps the wording of the module it came from.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, TypeGuard

import numpy as np

# Relative singular-value ratio under which a point set counts as collinear (or coincident).
_DEGENERATE_RTOL = 1e-6


# --------------------------------------------------------------------------------------------
# the vote's inputs (NumPy arrays or torch tensors) and settings


def _is_torch(x: Any) -> bool:
    # By module name: no torch import for callers that never pass a tensor.
    return type(x).__module__.startswith("torch") and hasattr(x, "device")


def _as_numpy(x: Any, name: str) -> np.ndarray:
    if _is_torch(x):
        if x.device.type != "cpu":
            raise ValueError(f"{name}: expected a CPU tensor for this backend, got {x.device}")
        x = x.detach()
        if str(x.dtype) in ("torch.bfloat16", "torch.float16"):
            x = x.float()  # autocast outputs: NumPy has no bfloat16, float32 is what votes
        return x.numpy()  # shares memory: no copy
    if isinstance(x, np.ndarray):
        return x
    if isinstance(x, (list, tuple)):
        return np.asarray(x)
    raise TypeError(f"{name}: expected a numpy array or torch tensor, got {type(x).__name__}")


def is_int(value: object) -> TypeGuard[int]:
    """True for an integer: a Python or NumPy integer, not a bool (``True`` is an ``int`` to
    Python), a float, a complex number, None or an array. The package's one integer test."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _check_int(name: str, value: Any, minimum: int, maximum: int = 2**64 - 1) -> int:
    if not is_int(value):
        raise TypeError(f"{name}: expected an integer >= {minimum}, got {type(value).__name__}")
    value = int(value)
    if value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value}")
    if value > maximum:  # the core takes 64-bit integers: say so instead of an OverflowError
        top = "2**64 - 1" if maximum == 2**64 - 1 else str(maximum)
        raise ValueError(f"{name}: expected an integer in [{minimum}, {top}], got {value}")
    return int(value)


def _check_positive(name: str, value: Any, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}: expected a number > 0, got {type(value).__name__}")
    number = float(value)
    if not (number > 0 and math.isfinite(number)) and not (allow_none and number == math.inf):
        raise ValueError(f"{name}: expected a finite number > 0, got {value}")
    return number


def _check_numeric(name: str, dtype: np.dtype, *, allow_bool: bool = True) -> None:
    if dtype.kind not in ("biuf" if allow_bool else "iuf"):
        kinds = "a real numeric or bool" if allow_bool else "a real numeric (not bool)"
        raise TypeError(f"{name}: expected {kinds} dtype, got {dtype}")


def _mask_u8(m: np.ndarray, name: str = "mask") -> np.ndarray:
    """A mask as C-contiguous uint8 0/1 (nonzero = object); NaN pixels are an error."""
    if m.dtype == np.bool_:
        return np.ascontiguousarray(m).view(np.uint8)
    if m.dtype.kind == "f":
        nan = np.isnan(m)
        if nan.any():
            idx = [int(i) for i in np.argwhere(nan)[0]]
            raise ValueError(f"{name}: expected 0 / nonzero values, found NaN at index {idx}")
    return np.ascontiguousarray(m != 0).view(np.uint8)


# --------------------------------------------------------------------------------------------
# geometry: float64 arrays, point sets, intrinsics, poses


def _array(x: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(x).__name__}") from exc
    # complex (its imaginary part would be dropped), object (None would become NaN), strings
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def _points(x: Any, name: str, dim: int, *, finite: bool = True) -> np.ndarray:
    arr = _array(x, name)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def _points3(x: Any, name: str) -> np.ndarray:
    """(N, 3) finite float64, with the axis solver's messages (``"name: expected ..."``)."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name}: expected a numeric (N, 3) array, got {type(x).__name__}"
        ) from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values (no NaN or inf)")
    return arr


def _positive(x: Any, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a positive number, got {x!r}") from exc
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a finite positive number, got {x!r}")
    return v


def check_intrinsics(K: Any, name: str = "K") -> np.ndarray:
    """``K`` as a (3, 3) float64 pinhole intrinsic matrix, or a ValueError naming ``name``.

    The one check of intrinsics shared by PnP, projection, the renderer and the readers: finite,
    positive focal lengths ``K[0, 0]`` and ``K[1, 1]``, zero below the diagonal and last row
    exactly ``(0, 0, 1)`` (a scaled matrix such as ``2 * K`` projects the same rays but breaks
    every formula that reads ``K[2, 2]`` as 1).
    """
    arr = _array(K, name)
    if arr.shape != (3, 3):
        raise ValueError(f"{name} must be a (3, 3) intrinsic matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    if not (arr[0, 0] > 0 and arr[1, 1] > 0):
        raise ValueError(
            f"{name} must have positive focal lengths, got fx={arr[0, 0]}, fy={arr[1, 1]}"
        )
    if arr[1, 0] != 0 or arr[2, 0] != 0 or arr[2, 1] != 0 or arr[2, 2] != 1:
        raise ValueError(
            f"{name} must be an intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got "
            f"{arr.tolist()}"
        )
    return arr


def _intrinsics(K: Any) -> np.ndarray:
    return check_intrinsics(K, "K")


def _pose_stack(R: Any, t: Any, name_r: str = "R", name_t: str = "t"):
    """(3,3)/(B,3,3) and (3,)/(3,1)/(B,3) -> (B,3,3), (B,3), single flag."""
    Ra = _array(R, name_r)
    ta = _array(t, name_t)
    if Ra.shape == (3, 3):
        single = True
        Ra = Ra[None]
    elif Ra.ndim == 3 and Ra.shape[1:] == (3, 3):
        single = False
    else:
        raise ValueError(f"{name_r} must have shape (3, 3) or (B, 3, 3), got {Ra.shape}")
    if ta.shape in ((3,), (3, 1)):
        ta = ta.reshape(1, 3)
    elif not (ta.ndim == 2 and ta.shape[1] == 3) and not (ta.ndim == 3 and ta.shape[1:] == (3, 1)):
        raise ValueError(f"{name_t} must have shape (3,), (3, 1) or (B, 3), got {ta.shape}")
    ta = ta.reshape(-1, 3)
    if single and ta.shape[0] != 1:
        single = False
    if Ra.shape[0] != ta.shape[0]:
        if Ra.shape[0] == 1:
            Ra = np.broadcast_to(Ra, (ta.shape[0], 3, 3))
        elif ta.shape[0] == 1:
            ta = np.broadcast_to(ta, (Ra.shape[0], 3))
        else:
            raise ValueError(
                f"{name_r} and {name_t} hold different numbers of poses: "
                f"{Ra.shape[0]} and {ta.shape[0]}"
            )
    return Ra, ta, single


def _rank_ok(pts: np.ndarray, rank: int) -> bool:
    """True when the centred points span at least ``rank`` dimensions (relative tolerance)."""
    centred = pts - pts.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s.size == 0 or s[0] <= 0:
        return False
    return bool(s[rank - 1] > _DEGENERATE_RTOL * s[0])
