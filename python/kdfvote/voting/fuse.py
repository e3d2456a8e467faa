"""Several votes of the same keypoints as one (``mean_vote``): the pipeline's ``views``.

The network's errors move when its crop moves a few pixels, so the keypoints voted in crops of
one object shifted a little, brought into one crop's pixels, average to better ones than any one
of them (the shipped LM-O model on real crops: docs/pipeline.md, "Several views of a crop").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._inputs import VoteResult

__all__ = ["mean_vote"]


def _stack(results: Sequence[VoteResult]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not results:
        raise ValueError("results: expected at least one VoteResult, got none")
    if not all(isinstance(r, VoteResult) for r in results):
        kinds = sorted({type(r).__name__ for r in results if not isinstance(r, VoteResult)})
        raise TypeError(f"results: expected VoteResults, got {', '.join(kinds)}")
    kp = [np.asarray(r.keypoints, dtype=np.float64) for r in results]
    if kp[0].ndim != 2 or kp[0].shape[1] != 2 or any(k.shape != kp[0].shape for k in kp):
        shapes = sorted({k.shape for k in kp})
        raise ValueError(f"results: expected unbatched votes of one (K, 2) shape, got {shapes}")
    keypoints = np.stack(kp)
    found = np.asarray(np.isfinite(keypoints).all(axis=-1))  # (V, K)
    return keypoints, found, found.sum(axis=0)


def mean_vote(results: Sequence[VoteResult]) -> VoteResult:
    """One :class:`kdfvote.VoteResult` from unbatched votes of the same K keypoints in the same
    pixels. Per keypoint, over the votes that found it (finite):

    - ``keypoints``: their mean;
    - ``covariance``: their mean covariance over their number, the variance of a mean of
      independent estimates. Views of one image are not independent, so the scale is optimistic;
      PnP uses only how the keypoints weigh against each other. None where any vote has none;
    - ``scores``, ``n_voters``: the rounded means (what a single vote of them had), and
      ``inlier_ratio`` the pooled ratio (all their inliers over all their voters).

    A keypoint none of them found stays NaN, with no voters."""
    keypoints, found, count = _stack(results)
    seen = count > 0
    n = np.maximum(count, 1)
    mean = np.where(found[..., None], keypoints, 0.0).sum(axis=0) / n[:, None]
    mean[~seen] = np.nan
    scores = np.stack([np.asarray(r.scores, dtype=np.int64) for r in results]) * found
    voters = np.stack([np.asarray(r.n_voters, dtype=np.int64) for r in results]) * found
    pooled = voters.sum(axis=0)
    ratio = np.divide(scores.sum(axis=0), pooled, out=np.zeros(len(n)), where=pooled > 0)
    covariance = None
    if all(r.covariance is not None for r in results):
        cov = np.stack([np.asarray(r.covariance, dtype=np.float64) for r in results])
        summed = np.where(found[..., None, None], cov, 0.0).sum(axis=0)
        covariance = summed / (n * n)[:, None, None]
        covariance[~seen] = np.nan
    return VoteResult(
        keypoints=mean,
        scores=np.rint(scores.sum(axis=0) / n).astype(np.int64),
        n_voters=np.rint(pooled / n).astype(np.int64),
        inlier_ratio=ratio,
        covariance=covariance,
    )
