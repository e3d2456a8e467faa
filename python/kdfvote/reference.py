"""The distance vote in plain NumPy, the oracle: a re-export of :mod:`kdfvote.voting.reference`,
which holds it (the public name ``kdfvote.reference`` is kept)."""

from .voting.reference import (
    COINCIDENT_EPS,
    FINAL_SURVIVORS,
    SECOND_ROUND_BAND,
    hypotheses,
    inlier_sq_residuals,
    intersect,
    preemptive_winner,
    refine,
    refine_winner,
    score,
    select_winner,
    stride_order,
    vote,
)

__all__ = [
    "COINCIDENT_EPS",
    "FINAL_SURVIVORS",
    "SECOND_ROUND_BAND",
    "hypotheses",
    "inlier_sq_residuals",
    "intersect",
    "preemptive_winner",
    "refine",
    "refine_winner",
    "score",
    "select_winner",
    "stride_order",
    "vote",
]
