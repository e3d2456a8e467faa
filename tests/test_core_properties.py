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


class TestTwinsCoerceNothing:
    """Issue 20 §4: the low-level twins refuse what numpy would coerce (float triplets
    truncated, complex numbers losing their imaginary part, None turned into NaN, bools taken
    as 0 / 1) and distances that are negative or not finite."""

    PTS = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]])
    R = np.array([2.0, 3.0, 2.5])
    TRIP = np.array([[0, 1, 2]])

    @pytest.mark.parametrize("twin", [_core.hypotheses, reference.hypotheses])
    @pytest.mark.parametrize(
        "triplets",
        [
            np.array([[0.0, 1.0, 2.0]]),  # whole floats: still not indices
            np.array([[0.9, 1.2, 2.7]]),  # numpy would truncate these to [0, 1, 2]
            np.array([[0, 1, 2]], dtype=object),
            np.array([[0, 1, 2]], dtype=complex),
            np.array([[True, False, True]]),
            [[0, 1, None]],
            [[0, 1, 2.5]],
        ],
    )
    def test_triplets_must_be_integers(self, twin, triplets):
        with pytest.raises(TypeError, match="^triplets: expected an array-like of integers"):
            twin(self.PTS, self.R, triplets)

    @pytest.mark.parametrize("twin", [_core.hypotheses, reference.hypotheses])
    def test_integer_dtypes_of_every_width_are_fine(self, twin):
        want = reference.hypotheses(self.PTS, self.R, self.TRIP)
        for dtype in (np.int8, np.uint16, np.int32, np.uint64):
            np.testing.assert_allclose(twin(self.PTS, self.R, self.TRIP.astype(dtype)), want)
        np.testing.assert_allclose(twin(self.PTS.astype(int), self.R, [[0, 1, 2]]), want)

    @pytest.mark.parametrize("twin", ["hypotheses", "score"])
    @pytest.mark.parametrize("module", [_core, reference])
    @pytest.mark.parametrize("which", ["points", "radii"])
    @pytest.mark.parametrize(
        "change",
        [
            lambda a: a.astype(complex),
            lambda a: a.astype(object),
            lambda a: a > 1,
            lambda a: np.where(a == a.flat[0], None, a),
        ],
        ids=["complex", "object", "bool", "None"],
    )
    def test_real_arrays_must_be_real_numbers(self, twin, module, which, change):
        args = {"points": self.PTS, "radii": self.R}
        args[which] = change(args[which])
        call = getattr(module, twin)
        with pytest.raises(TypeError, match=f"^{which}: expected an array-like of real numbers"):
            if twin == "hypotheses":
                call(args["points"], args["radii"], self.TRIP)
            else:
                call(np.zeros((2, 2)), args["points"], args["radii"], 0.4)

    @pytest.mark.parametrize("module", [_core, reference])
    def test_hyps_must_be_real_numbers(self, module):
        for bad in (np.zeros((2, 2), complex), np.zeros((2, 2), object), np.zeros((2, 2), bool)):
            with pytest.raises(TypeError, match="^hyps: expected"):
                module.score(bad, self.PTS, self.R, 0.4)

    @pytest.mark.parametrize("module", [_core, reference])
    @pytest.mark.parametrize("bad", [-1.0, -1e-12, np.nan, np.inf])
    def test_distances_must_be_finite_and_not_negative(self, module, bad):
        r = self.R.copy()
        r[1] = bad
        with pytest.raises(ValueError, match=r"^radii: expected finite distances >= 0.* index 1"):
            module.hypotheses(self.PTS, r, self.TRIP)
        with pytest.raises(ValueError, match=r"^radii: expected finite distances >= 0.* index 1"):
            module.score(np.zeros((1, 2)), self.PTS, r, 0.4)
        r[1] = 0.0  # a voter on its keypoint
        assert module.hypotheses(self.PTS, r, self.TRIP).shape == (3, 2)

    @pytest.mark.parametrize("module", [_core, reference])
    @pytest.mark.parametrize("bad", [True, np.bool_(True), 0.4j, np.complex128(0.4), None, "0.4"])
    def test_threshold_must_be_a_real_number(self, module, bad):
        with pytest.raises(TypeError, match="^threshold"):
            module.score(np.zeros((1, 2)), self.PTS, self.R, bad)

    @pytest.mark.parametrize("bad", [True, 2.0, 1j, "2"])
    def test_num_threads_must_be_an_integer(self, bad):
        with pytest.raises(TypeError, match="^num_threads"):
            _core.score(np.zeros((1, 2)), self.PTS, self.R, 0.4, num_threads=bad)


class TestErrorsNameTheArgument:
    """The twins' errors name the argument (issue 11, from test_hardening.py)."""

    @pytest.mark.parametrize(
        "args, name",
        [
            ((np.zeros((3, 2, 1)), np.ones(3), np.zeros((1, 3), int)), "points"),
            ((np.zeros((3, 2)), np.ones((3, 1)), np.zeros((1, 3), int)), "radii"),
            ((np.zeros((3, 2)), np.ones(3), np.zeros(3, int)), "triplets"),
            ((np.zeros((3, 2)), np.ones(3), [["a", "b", "c"]]), "triplets"),
        ],
    )
    def test_core_hypotheses(self, args, name):
        with pytest.raises((ValueError, TypeError), match=f"^{name}: expected"):
            _core.hypotheses(*args)

    @pytest.mark.parametrize(
        "args, name",
        [
            ((np.zeros(2), np.zeros((3, 2)), np.ones(3), 0.4), "hyps"),
            ((np.zeros((1, 2)), np.zeros((2, 3, 2)), np.ones(3), 0.4), "points"),
            ((np.zeros((1, 2)), np.zeros((3, 2)), np.ones((3, 3)), 0.4), "radii"),
            ((np.zeros((1, 2)), "abc", np.ones(3), 0.4), "points"),
        ],
    )
    def test_core_score(self, args, name):
        with pytest.raises((ValueError, TypeError), match=f"^{name}: expected"):
            _core.score(*args)

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"threshold": None}, "threshold"),
            ({"threshold": "a"}, "threshold"),
            ({"num_threads": -1}, "num_threads"),
            ({"num_threads": 2**64}, "num_threads"),
        ],
    )
    def test_core_score_scalars(self, kw, name):
        args = {"threshold": 0.4, **kw}
        threshold = args.pop("threshold")
        with pytest.raises((ValueError, TypeError), match=f"^{name}: expected"):
            _core.score(np.zeros((1, 2)), np.zeros((3, 2)), np.ones(3), threshold, **args)
        if name == "threshold":
            with pytest.raises(TypeError, match="^threshold"):
                reference.score(np.zeros((1, 2)), np.zeros((3, 2)), np.ones(3), threshold)

    def test_reference_twins_name_unconvertible_arguments(self):
        with pytest.raises(TypeError, match="^points"):
            reference.hypotheses([["a", "b"]], [1.0], [[0, 0, 0]])
        with pytest.raises(TypeError, match="^triplets"):
            reference.hypotheses(np.zeros((3, 2)), np.ones(3), [[2**70, 0, 1]])

    def test_reference_score_checks_the_shape_of_hyps(self):
        pts, r = np.zeros((3, 2)), np.ones(3)
        for twin in (reference.score, _core.score):
            with pytest.raises(ValueError, match="hyps"):
                twin(np.zeros((4, 3)), pts, r, 0.4)


class TestSamplingCoercesNothing:
    """The NumPy draws take integers only: a float count would silently draw another sample
    (``np.arange(3.7)`` has 4 elements)."""

    @pytest.mark.parametrize("bad", [3.7, 4.0, True, None, 1j])
    def test_counts_seeds_and_tasks(self, bad):
        cand = np.arange(20)
        for kw in ({"n_voters": bad}, {"seed": bad}, {"task": bad}):
            args = {"n_voters": 4, "seed": 0, "task": 0, **kw}
            with pytest.raises(TypeError, match=f"^{next(iter(kw))}: expected an integer"):
                sampling.sample_voters(cand, **args)
        for kw in ({"n": bad}, {"count": bad}, {"seed": bad}, {"task": bad}):
            args = {"n": 10, "count": 5, "seed": 0, "task": 0, **kw}
            with pytest.raises(TypeError, match=f"^{next(iter(kw))}: expected an integer"):
                sampling.sample_triplets(**args)
        with pytest.raises(ValueError, match="^n: expected an integer >= 3"):
            sampling.sample_triplets(2, 5, 0, 0)
        assert sampling.sample_triplets(np.int64(10), np.uint8(5), 0, 0).shape == (5, 3)
