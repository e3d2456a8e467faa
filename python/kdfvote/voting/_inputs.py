"""The vote's leaf: its result type, its validated inputs and their checks.

Imports only NumPy and the shared argument checks (:mod:`kdfvote._checks`), so the dispatcher
(:mod:`kdfvote.voting.dispatch`) and every backend (:mod:`~kdfvote.voting.native`,
:mod:`~kdfvote.voting.reference`, :mod:`~kdfvote.voting.torch_backend`,
:mod:`~kdfvote.voting.direction`) can import it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .._checks import _as_numpy, _check_int, _check_numeric, _check_positive, _mask_u8
from . import defaults
from .defaults import MAX_THREADS, MAX_TRIPLETS

__all__ = [
    "MAX_THREADS",
    "MAX_TRIPLETS",
    "REFINEMENTS",
    "STRATEGIES",
    "Refinement",
    "VoteResult",
    "prepare_inputs",
]

Backend = Literal["auto", "native", "torch", "reference"]
Strategy = Literal["exhaustive", "preemptive"]

STRATEGIES = ("exhaustive", "preemptive")

#: The refinements of the winners (``refine``): "distance" (Gauss-Newton on the distance residuals
#: of the winner's inliers; ``refine=True``) and "log" (robust Gauss-Newton on log-distance
#: residuals over all voters, for networks that regress ln D).
Refinement = Literal["distance", "log"]
REFINEMENTS = ("distance", "log")


@dataclass(frozen=True)
class VoteResult:
    """What the vote found, per keypoint (with a leading batch axis for batched input).

    Attributes:
        keypoints: (K, 2) or (B, K, 2) float64 (x, y); NaN where fewer than 3 voters took part.
        scores: (K,) or (B, K) int64 inlier count of the winning hypothesis.
        n_voters: (K,) or (B, K) int64 voters that took part.
        inlier_ratio: (K,) or (B, K) float64, scores / n_voters (0 where there were no voters).
        covariance: (K, 2, 2) or (B, K, 2, 2) float64 with ``refine=True``, else None. Infinite
            entries where the inliers leave the keypoint unconstrained, NaN where it is NaN.
    """

    keypoints: np.ndarray
    scores: np.ndarray
    n_voters: np.ndarray
    inlier_ratio: np.ndarray
    covariance: np.ndarray | None = None


@dataclass(frozen=True)
class _VoteInputs:
    """Validated inputs: kdf (B, K, H, W) float32 and mask (B, H, W) uint8, C-contiguous."""

    kdf: np.ndarray
    mask: np.ndarray
    batched: bool
    n_voters: int
    n_triplets: int
    threshold: float
    max_distance: float | None
    refine: Refinement | None
    seed: int
    num_threads: int | None
    strategy: str = "exhaustive"

    def result(self, keypoints, scores, counts, covariance) -> VoteResult:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(counts > 0, scores / np.maximum(counts, 1), 0.0)
        if not self.batched:
            keypoints, scores, counts, ratio = keypoints[0], scores[0], counts[0], ratio[0]
            covariance = None if covariance is None else covariance[0]
        return VoteResult(keypoints, scores, counts, ratio, covariance)


def _refinement(refine: Any) -> Refinement | None:
    """``refine`` as the refinement's name: True is "distance", False None."""
    if isinstance(refine, (bool, np.bool_)):
        return "distance" if refine else None
    if not isinstance(refine, str):
        raise TypeError(
            f"refine: expected a bool, 'distance' or 'log', got {type(refine).__name__}"
        )
    if refine not in REFINEMENTS:
        raise ValueError(f"refine: expected a bool, 'distance' or 'log', got {refine!r}")
    return refine  # type: ignore[return-value]


def _check_counts(n_voters: Any, n_triplets: Any, seed: Any, num_threads: Any):
    """The vote's integer settings, checked: (n_voters, n_triplets, seed, num_threads)."""
    n_voters = _check_int("n_voters", n_voters, 3)
    n_triplets = _check_int("n_triplets", n_triplets, 1)
    if n_triplets > MAX_TRIPLETS:
        raise ValueError(
            f"n_triplets: expected an integer in [1, {MAX_TRIPLETS}], got {n_triplets}"
        )
    seed = _check_int("seed", seed, 0)
    if seed >= 2**64:
        raise ValueError(f"seed: expected an integer in [0, 2**64), got {seed}")
    if num_threads is not None:
        num_threads = _check_int("num_threads", num_threads, 1)
        if num_threads > MAX_THREADS:
            raise ValueError(
                f"num_threads: expected None or an integer in [1, {MAX_THREADS}], got {num_threads}"
            )
    return n_voters, n_triplets, seed, num_threads


def _check_shapes(k: np.ndarray, m: np.ndarray, batched: bool) -> None:
    """kdf (B, K, H, W) against mask (B, H, W), the batch axis already added (``batched``: the
    input had one); the error for a channels-last field says so."""
    want = (k.shape[0], k.shape[2], k.shape[3])
    if m.shape != want and m.shape[1:] == k.shape[1:3]:
        given, fix = (k.shape, "(0, 3, 1, 2)") if batched else (k.shape[1:], "(2, 0, 1)")
        raise ValueError(
            f"kdf: expected shape {'(B, K, H, W)' if batched else '(K, H, W)'} with the mask's "
            f"(H, W) = {m.shape[1:]} last, got {given}: it looks transposed (channels last, "
            f"{'(B, H, W, K)' if batched else '(H, W, K)'}); pass kdf.transpose{fix}"
        )
    if m.shape != want:
        raise ValueError(f"mask: expected shape {want} to match kdf {k.shape}, got {m.shape}")
    if k.shape[1] == 0:
        raise ValueError("kdf: expected at least one keypoint field, got K = 0")


def _arrays(kdf: Any, mask: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    """kdf as C-contiguous (B, K, H, W) float32, mask as (B, H, W) uint8 0/1, and whether the
    input had a batch axis."""
    k = _as_numpy(kdf, "kdf")
    m = _as_numpy(mask, "mask")
    _check_numeric("kdf", k.dtype, allow_bool=False)  # a bool field is a bug upstream
    _check_numeric("mask", m.dtype)
    if k.ndim not in (3, 4):
        raise ValueError(f"kdf: expected shape (K, H, W) or (B, K, H, W), got ndim {k.ndim}")
    batched = k.ndim == 4
    if m.ndim != k.ndim - 1:
        want = "(B, H, W)" if batched else "(H, W)"
        raise ValueError(f"mask: expected shape {want} for kdf of shape {k.shape}, got {m.shape}")
    if not batched:
        k, m = k[None], m[None]
    _check_shapes(k, m, batched)
    k = np.ascontiguousarray(k, dtype=np.float32)  # no copy when already float32 C-order
    return k, _mask_u8(m), batched


def _check_values(k: np.ndarray, m: np.ndarray) -> None:
    """NaN, infinite or negative distances and empty masks, as the native core finds them."""
    bad = ~(np.isfinite(k) & (k >= 0))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"kdf: distances must be finite and >= 0, found {k[idx]} at index {list(idx)}"
        )
    empty = ~m.reshape(m.shape[0], -1).any(axis=1)
    if empty.any():
        raise ValueError(
            "mask: expected at least one nonzero (object) pixel, "
            f"mask {int(np.argmax(empty))} is empty"
        )


def prepare_inputs(
    kdf: Any,
    mask: Any,
    *,
    n_voters: int = defaults.N_VOTERS,
    n_triplets: int = defaults.N_TRIPLETS,
    threshold: float = defaults.THRESHOLD,
    max_distance: float | None = None,
    refine: bool | Refinement = False,
    seed: int = defaults.SEED,
    num_threads: int | None = None,
    strategy: Strategy = "exhaustive",
    check_values: bool = False,
) -> _VoteInputs:
    """Validate the vote's arguments and bring arrays to (B, K, H, W) float32 / (B, H, W) uint8.

    ``check_values`` also rejects NaN, infinite and negative distances and empty masks here (the
    native core does that itself, in one parallel pass).
    """
    n_voters, n_triplets, seed, num_threads = _check_counts(n_voters, n_triplets, seed, num_threads)
    threshold = _check_positive("threshold", threshold)  # type: ignore[assignment]
    max_distance = _check_positive("max_distance", max_distance, allow_none=True)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy: expected 'exhaustive' or 'preemptive', got {strategy!r}")
    refinement = _refinement(refine)
    k, m, batched = _arrays(kdf, mask)
    if check_values:
        _check_values(k, m)
    return _VoteInputs(
        k,
        m,
        batched,
        n_voters,
        n_triplets,
        threshold,
        max_distance,
        refinement,
        seed,
        num_threads,
        strategy,
    )
