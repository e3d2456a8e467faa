"""The vote: keypoint distance fields to 2D keypoints by RANSAC (``kdfvote.vote``).

Modules, and the one way their imports point (each imports only those below it):

- :mod:`.dispatch`: ``vote``, which picks a backend.
- :mod:`.native` (the Rust core), :mod:`.torch_backend` (batched torch, for CUDA tensors),
  :mod:`.reference` (plain NumPy, the oracle), :mod:`.direction` (PVNet's direction vote, the
  baseline): the backends. They never import the dispatcher.
- :mod:`.fuse`: ``mean_vote``, several votes of the same keypoints as one (the pipeline's
  ``views``).
- :mod:`.sampling`: voters and triplets, draw for draw as the Rust core draws them.
- :mod:`._inputs`: ``VoteResult``, the validated inputs and their checks (NumPy only).
- :mod:`.defaults`: the leaf: the votes' default settings and limits, written once.

The torch backend and the reference load only when asked for.
"""

from __future__ import annotations

from ._inputs import (
    MAX_THREADS,
    MAX_TRIPLETS,
    STRATEGIES,
    Backend,
    Strategy,
    VoteResult,
    prepare_inputs,
)
from .dispatch import vote

__all__ = [
    "MAX_THREADS",
    "MAX_TRIPLETS",
    "STRATEGIES",
    "Backend",
    "Strategy",
    "VoteResult",
    "prepare_inputs",
    "vote",
]
