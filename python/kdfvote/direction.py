"""The PVNet-style direction vote: a re-export of :mod:`kdfvote.voting.direction`, which holds it
(the public name ``kdfvote.direction`` is kept)."""

from .voting.direction import direction_field, direction_vote

__all__ = ["direction_field", "direction_vote"]
