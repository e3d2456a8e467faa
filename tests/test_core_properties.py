"""Property tests: the native core agrees with the NumPy reference on explicit inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kdfvote import _core
from kdfvote.voting import reference, sampling

coord = st.floats(-2000, 2000, allow_nan=False, width=64)
radius = st.floats(0, 3000, allow_nan=False, width=64)


@st.composite
def voters_and_triplets(draw, min_points=3, max_points=40):
    p = draw(st.integers(min_points, max_points))
    points = draw(arrays(np.float64, (p, 2), elements=coord))
    radii = draw(arrays(np.float64, (p,), elements=radius))
    n = draw(st.integers(1, 30))
    trip = draw(arrays(np.int64, (n, 3), elements=st.integers(0, p - 1)))
    return points, radii, trip


@st.composite
def circles_through_a_point(draw):
    """Voters whose circles all pass (up to noise) through one keypoint: the realistic case."""
    k = draw(arrays(np.float64, (2,), elements=st.floats(-500, 800)))
    p = draw(st.integers(3, 30))
    points = draw(arrays(np.float64, (p, 2), elements=st.floats(0, 300)))
    noise = draw(arrays(np.float64, (p,), elements=st.floats(-1, 1)))
    radii = np.abs(np.linalg.norm(points - k, axis=1) + noise)
    n = draw(st.integers(1, 30))
    trip = draw(arrays(np.int64, (n, 3), elements=st.integers(0, p - 1)))
    return points, radii, trip


def _same_hypotheses(points, radii, trip):
    got = _core.hypotheses(points, radii, trip)
    want = reference.hypotheses(points, radii, trip)
    assert got.shape == want.shape == (3 * len(trip), 2)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    np.testing.assert_allclose(got[ok], want[ok], rtol=0, atol=1e-6)


class TestHypotheses:
    @settings(max_examples=300, deadline=None)
    @given(voters_and_triplets())
    def test_matches_reference_arbitrary_circles(self, data):
        _same_hypotheses(*data)

    @settings(max_examples=300, deadline=None)
    @given(circles_through_a_point())
    def test_matches_reference_concurrent_circles(self, data):
        _same_hypotheses(*data)

    def test_coincident_centres_give_nan(self):
        pts = np.array([[1.0, 1.0], [1.0, 1.0], [4.0, 5.0]])
        h = _core.hypotheses(pts, np.array([1.0, 2.0, 3.0]), np.array([[0, 1, 2]]))
        assert np.isnan(h[0]).all() and np.isfinite(h[1:]).all()

    def test_accepts_array_likes_like_the_reference(self):
        rng = np.random.default_rng(0)
        pts, r, t = rng.random((6, 2)) * 10, rng.random(6) * 5, np.array([[0, 1, 2], [3, 4, 5]])
        want = reference.hypotheses(pts, r, t)
        for args in [
            (pts.tolist(), r.tolist(), t.tolist()),
            (pts.astype(np.float32), r.astype(np.float32), t.astype(np.int32)),
            (np.asfortranarray(pts), r[::-1][::-1], t),
            (np.hstack([pts, pts])[:, ::2], r, t),  # strided, not contiguous
        ]:
            got = _core.hypotheses(*args)
            np.testing.assert_allclose(got, reference.hypotheses(*args), atol=1e-6)
        np.testing.assert_allclose(_core.hypotheses(pts.tolist(), r, t), want, atol=1e-6)
        assert (
            _core.score(want.tolist(), pts.tolist(), r.tolist(), 0.4).tolist()
            == reference.score(want, pts, r, 0.4).tolist()
        )

    def test_errors(self):
        pts = np.zeros((3, 2))
        with pytest.raises(IndexError, match="triplets"):
            _core.hypotheses(pts, np.ones(3), np.array([[0, 1, 3]]))
        with pytest.raises(IndexError, match="triplets"):
            reference.hypotheses(pts, np.ones(3), np.array([[0, 1, 3]]))
        with pytest.raises(ValueError, match="radii"):
            _core.hypotheses(pts, np.ones(2), np.array([[0, 1, 2]]))
        with pytest.raises(ValueError, match="triplets"):
            _core.hypotheses(pts, np.ones(3), np.array([[0, 1]]))


class TestScore:
    @settings(max_examples=300, deadline=None)
    @given(
        arrays(np.float64, st.tuples(st.integers(1, 20), st.just(2)), elements=coord),
        voters_and_triplets(min_points=1, max_points=60),
        st.floats(1e-3, 50),
    )
    def test_matches_reference_but_at_the_threshold(self, hyps, voters, threshold):
        points, radii, _ = voters
        got = _core.score(hyps, points, radii, threshold)
        want = reference.score(hyps, points, radii, threshold)
        # A voter whose residual is within 1e-4 px of the threshold may fall either way.
        res = np.abs(np.linalg.norm(hyps[:, None] - points[None], axis=-1) - radii[None])
        borderline = (np.abs(res - threshold) < 1e-4).sum(1)
        assert np.all(np.abs(got - want) <= borderline)

    @settings(max_examples=100, deadline=None)
    @given(circles_through_a_point(), st.floats(0.05, 2))
    def test_scores_of_hypotheses_match(self, data, threshold):
        points, radii, trip = data
        hyps = reference.hypotheses(points, radii, trip)
        got = _core.score(hyps, points, radii, threshold)
        want = reference.score(hyps, points, radii, threshold)
        res = np.abs(np.linalg.norm(hyps[:, None] - points[None], axis=-1) - radii[None])
        borderline = (np.abs(res - threshold) < 1e-4).sum(1)
        assert np.all(np.abs(got - want) <= borderline)

    def test_nan_hypothesis_scores_zero(self):
        s = _core.score(np.full((1, 2), np.nan), np.zeros((4, 2)), np.ones(4), 1.0)
        assert s.tolist() == [0]

    def test_thread_count_does_not_matter(self):
        rng = np.random.default_rng(3)
        hyps, pts, r = rng.normal(size=(500, 2)), rng.normal(size=(700, 2)), rng.random(700)
        a = _core.score(hyps, pts, r, 0.3, num_threads=1)
        np.testing.assert_array_equal(a, _core.score(hyps, pts, r, 0.3, num_threads=2))

    def test_errors(self):
        with pytest.raises(ValueError, match="threshold"):
            _core.score(np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1), 0.0)
        with pytest.raises(ValueError, match="radii"):
            _core.score(np.zeros((1, 2)), np.zeros((2, 2)), np.ones(1), 1.0)
        with pytest.raises(ValueError, match="hyps"):
            _core.score(np.zeros((1, 3)), np.zeros((2, 2)), np.ones(2), 1.0)


class TestSamplingParity:
    """The native vote and the reference draw the same voters and triplets."""

    @settings(max_examples=40, deadline=None)
    @given(
        st.integers(0, 2**64 - 1),
        st.integers(3, 60),
        st.integers(3, 80),
        st.integers(1, 40),
        st.sampled_from([False, True, "log"]),
    )
    def test_full_vote_matches_reference(self, seed, side, n_voters, n_triplets, refine):
        rng = np.random.default_rng(seed % 1000)
        kp = rng.uniform(-side, 2 * side, (2, 2))
        ys, xs = np.mgrid[0:side, 0:side]
        kdf = np.stack([np.hypot(xs - x, ys - y) for x, y in kp]).astype(np.float32)
        kdf = np.abs(kdf + rng.normal(0, 0.5, kdf.shape)).astype(np.float32)
        mask = rng.random((side, side)) < 0.5
        mask[0, :3] = True
        kw = dict(n_voters=n_voters, n_triplets=n_triplets, seed=seed, refine=refine)
        from kdfvote import vote

        a = vote(kdf, mask, **kw)
        b = reference.vote(kdf, mask, **kw)
        np.testing.assert_array_equal(a.n_voters, b.n_voters)
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-6)
        if refine:
            np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6, atol=1e-9)

    def test_triplets_are_distinct(self):
        t = sampling.sample_triplets(3, 500, seed=1, task=0)
        assert (t[:, 0] != t[:, 1]).all() and (t[:, 1] != t[:, 2]).all()
        assert (t[:, 0] != t[:, 2]).all()
        assert set(np.unique(t)) == {0, 1, 2}

    def test_voters_without_replacement(self):
        v = sampling.sample_voters(np.arange(1000), 999, seed=5, task=2)
        assert len(np.unique(v)) == 999
