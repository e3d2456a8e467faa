"""The vote's random sampling: a re-export of :mod:`kdfvote.voting.sampling`, which holds it (the
public name ``kdfvote.sampling`` is kept)."""

from .voting.sampling import (
    PURPOSE_TRIPLETS,
    PURPOSE_VOTERS,
    below,
    draws,
    sample_triplets,
    sample_voters,
    stream_key,
)

__all__ = [
    "PURPOSE_TRIPLETS",
    "PURPOSE_VOTERS",
    "below",
    "draws",
    "sample_triplets",
    "sample_voters",
    "stream_key",
]
