"""mean_vote: several votes of the same keypoints as one (the pipeline's views)."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.voting import VoteResult
from kdfvote.voting.fuse import mean_vote

NAN = np.nan


def _result(kp, scores, voters, cov=None):
    kp = np.asarray(kp, np.float64)
    scores, voters = np.asarray(scores, np.int64), np.asarray(voters, np.int64)
    ratio = np.divide(scores, voters, out=np.zeros(len(kp)), where=voters > 0)
    return VoteResult(kp, scores, voters, ratio, cov)


def test_each_keypoint_is_the_mean_of_the_votes_that_found_it():
    a = _result([[0.0, 0.0], [10.0, 10.0], [NAN, NAN]], [4, 6, 0], [8, 10, 2])
    b = _result([[2.0, 4.0], [NAN, NAN], [NAN, NAN]], [6, 0, 0], [10, 1, 0])
    out = mean_vote([a, b])
    np.testing.assert_allclose(out.keypoints[:2], [[1.0, 2.0], [10.0, 10.0]])
    assert np.isnan(out.keypoints[2]).all()  # found by none
    np.testing.assert_array_equal(out.scores, [5, 6, 0])
    np.testing.assert_array_equal(out.n_voters, [9, 10, 0])  # what a single vote had
    np.testing.assert_allclose(out.inlier_ratio, [10 / 18, 6 / 10, 0.0])  # pooled
    assert out.covariance is None


def test_the_covariance_is_that_of_the_mean():
    eye = np.eye(2)
    a = _result([[0.0, 0.0], [1.0, 1.0]], [3, 3], [5, 5], np.stack([eye, np.full((2, 2), np.inf)]))
    b = _result([[1.0, 0.0], [NAN, NAN]], [3, 0], [5, 0], np.stack([3 * eye, np.full((2, 2), NAN)]))
    out = mean_vote([a, b])
    np.testing.assert_allclose(out.covariance[0], eye)  # (1 + 3) / 2**2
    assert np.isinf(out.covariance[1][0, 0])  # unconstrained stays so; b's NaN is left out
    assert mean_vote([a]).keypoints is not a.keypoints  # a new result; the input is untouched
    np.testing.assert_allclose(mean_vote([a]).covariance[0], eye)


def test_bad_results_are_named():
    a = _result([[0.0, 0.0]], [3], [5])
    with pytest.raises(ValueError, match="results: expected at least one"):
        mean_vote([])
    with pytest.raises(TypeError, match="results: expected VoteResults, got dict"):
        mean_vote([a, {}])
    with pytest.raises(ValueError, match="results: expected unbatched votes of one"):
        mean_vote([a, _result([[0.0, 0.0], [1.0, 1.0]], [3, 3], [5, 5])])
    batched = VoteResult(np.zeros((2, 1, 2)), np.ones((2, 1)), np.ones((2, 1)), np.ones((2, 1)))
    with pytest.raises(ValueError, match="results: expected unbatched"):
        mean_vote([batched])
