"""The votes' default settings and limits, written once: every signature and check reads them.

Imports nothing. The distance vote's defaults and limits are the Rust core's too
(``VoteParams::default()``, ``MAX_TRIPLETS``, ``MAX_THREADS``; ``kdfvote._core`` exposes them as
``VOTE_DEFAULTS``, ``MAX_TRIPLETS`` and ``MAX_THREADS``, and ``tests/test_vote.py`` holds the two
equal).
"""

from __future__ import annotations

__all__ = [
    "COS_THRESHOLD",
    "MAX_THREADS",
    "MAX_TRIPLETS",
    "N_HYPOTHESES",
    "N_TRIPLETS",
    "N_VOTERS",
    "SEED",
    "THRESHOLD",
]

#: Voters per keypoint, sampled without replacement from the mask (both votes).
N_VOTERS = 4096

#: Triplets of voters per keypoint in the distance vote: 3 hypotheses each.
N_TRIPLETS = 1024

#: The distance vote's inlier threshold in pixels (the paper's).
THRESHOLD = 0.4

#: The sampling seed.
SEED = 0

#: Voter pairs (hypotheses) per keypoint in the direction vote.
N_HYPOTHESES = 1024

#: The direction vote's inlier cosine (PVNet's).
COS_THRESHOLD = 0.99

#: Most triplets (or direction hypotheses) per keypoint: 2**24 already need ~1 GB per keypoint.
MAX_TRIPLETS = 1 << 24

#: Most threads one call may ask for.
MAX_THREADS = 256
