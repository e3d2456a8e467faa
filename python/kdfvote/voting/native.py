"""The native backend: the vote in the Rust core (``kdfvote._core``), for NumPy arrays and CPU
tensors. Float32 C-contiguous inputs reach the core without a copy; the core checks the
distances and masks itself, in one parallel pass, with the GIL released."""

from __future__ import annotations

from typing import Any

from .. import _core
from ._inputs import VoteResult, prepare_inputs

__all__ = ["vote_native"]


def vote_native(kdf: Any, mask: Any, **kwargs: Any) -> VoteResult:
    """``kdfvote.vote`` in the Rust core; same arguments (less ``backend``) and result."""
    inp = prepare_inputs(kdf, mask, **kwargs)
    kps, scores, counts, cov = _core.vote(
        inp.kdf,
        inp.mask,
        n_voters=inp.n_voters,
        n_triplets=inp.n_triplets,
        threshold=inp.threshold,
        max_distance=inp.max_distance,
        refine=inp.refine or "none",
        seed=inp.seed,
        num_threads=inp.num_threads,
        strategy=inp.strategy,
    )
    return inp.result(kps, scores, counts, cov)
