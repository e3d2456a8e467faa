"""``kdfvote.vote``: the dispatcher, which chooses the backend and hands it the arguments.

Backends: ``"native"`` (:mod:`.native`, the Rust core, for NumPy arrays and CPU tensors),
``"torch"`` (:mod:`.torch_backend`, batched torch, used for CUDA tensors), ``"reference"``
(:mod:`.reference`, plain NumPy, slow, the oracle). All three sample the same voters and
triplets (:mod:`.sampling`), so they agree for the same seed. Each backend validates its inputs
with :func:`~kdfvote.voting._inputs.prepare_inputs`; none imports this module.
"""

from __future__ import annotations

from typing import Any

from .._checks import _is_torch
from . import defaults
from ._inputs import Backend, Refinement, Strategy, VoteResult
from .native import vote_native

__all__ = ["vote"]


def vote(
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
    backend: Backend = "auto",
    strategy: Strategy = "exhaustive",
) -> VoteResult:
    """Find each keypoint of a keypoint distance field by RANSAC over circle intersections.

    Each object pixel p with distance D_p is a circle through the keypoint. Triplets of voters give
    three hypotheses each (pairwise circle intersections, the third circle choosing between two);
    the hypothesis with the most voters within ``threshold`` of their circle wins (KDFNet, III-B).

    Args:
        kdf: (K, H, W) or (B, K, H, W) distances in pixels (NumPy array or torch tensor; CPU
            float32 C-contiguous data is used without a copy).
        mask: (H, W) or (B, H, W), nonzero = object pixel.
        n_voters: voters per keypoint, sampled without replacement from the mask (>= 3).
        n_triplets: triplets per keypoint; there are 3 * n_triplets hypotheses (>= 1).
        threshold: inlier threshold in pixels (> 0).
        max_distance: if given, only pixels whose distance is below it vote for that keypoint.
        refine: refine each winner and return its covariance. True or "distance": Gauss-Newton
            on the distance residuals ||h - p|| - D_p of its inliers (then of the voters within
            twice the threshold of the refined point), for fields whose errors are alike in
            pixels. "log": robust Gauss-Newton on ln ||h - p|| - ln D_p over all voters, with
            Cauchy weights of scale 0.1 (a 10 % distance error counts half), for a network
            that regresses t = ln(D / r), whose errors grow with the distance (KDFNet's;
            ``PoseEstimator`` uses it for distance networks).
        seed: the sampling seed; results depend on it but never on the thread count.
        num_threads: threads for the native core (default: every core, or RAYON_NUM_THREADS),
            at most 256.
        backend: "auto" (native, or torch for CUDA tensors), "native", "torch" or "reference".
        strategy: "exhaustive" scores every hypothesis on every voter; "preemptive" (Nistér's
            preemptive RANSAC) scores all hypotheses on a short block of voters and keeps the
            best quarter, then halves on further blocks, and picks among the last 48 on every
            voter: about 4x faster, within half a point of the exhaustive vote's keypoints
            within 1 px on noisy fields (docs/speed.md). Not available on the torch backend.

    Returns:
        A :class:`VoteResult`.

    Raises:
        TypeError: an argument of the wrong type or dtype.
        ValueError: bad shapes, NaN/inf/negative distances, an empty mask, out-of-range settings.
        MemoryError: the vote's buffers (about 72 bytes per triplet and keypoint) do not fit.
    """
    opts = dict(
        n_voters=n_voters,
        n_triplets=n_triplets,
        threshold=threshold,
        max_distance=max_distance,
        refine=refine,
        seed=seed,
        num_threads=num_threads,
        strategy=strategy,
    )
    if backend == "auto":
        on_cuda = any(_is_torch(x) and x.device.type != "cpu" for x in (kdf, mask))
        backend = "torch" if on_cuda else "native"
    if backend == "torch":
        from .torch_backend import vote_torch  # lazily: imports torch

        return vote_torch(kdf, mask, **opts)
    if backend == "reference":
        from .reference import vote as vote_reference  # lazily: the oracle, rarely used

        return vote_reference(kdf, mask, **opts)
    if backend != "native":
        raise ValueError(
            f"backend: expected 'auto', 'native', 'torch' or 'reference', got {backend!r}"
        )
    return vote_native(kdf, mask, **opts)
