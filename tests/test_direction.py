"""The PVNet-style direction vote (the paper's baseline)."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.data.scenes import disc
from kdfvote.voting.direction import direction_field, direction_vote


class TestDirectionField:
    def test_unit_vectors_towards_the_keypoint(self):
        d = direction_field(np.array([[3.0, 4.0]]), 8, 10)
        assert d.shape == (1, 2, 8, 10) and d.dtype == np.float32
        np.testing.assert_allclose(d[0, :, 0, 0], [0.6, 0.8], atol=1e-6)
        np.testing.assert_array_equal(d[0, :, 4, 3], [0.0, 0.0])  # on the keypoint


class TestDirectionVote:
    def test_exact_fields_inside_and_outside(self):
        kps = np.array([[30.5, 20.25], [-40.0, 90.0], [150.0, -30.0]])
        mask = disc(64, 80, (40, 32), 20)
        r = direction_vote(direction_field(kps, 64, 80), mask)
        np.testing.assert_allclose(r.keypoints, kps, atol=0.01)
        assert r.n_voters.tolist() == [mask.sum()] * 3

    def test_batched_and_seeded(self):
        kps = np.array([[10.0, 12.0]])
        f = direction_field(kps, 32, 32)
        m = np.ones((32, 32), bool)
        r = direction_vote(np.stack([f, f]), np.stack([m, m]), n_voters=50, seed=3)
        assert r.keypoints.shape == (2, 1, 2)
        again = direction_vote(np.stack([f, f]), np.stack([m, m]), n_voters=50, seed=3)
        np.testing.assert_array_equal(r.keypoints, again.keypoints)

    def test_errors(self):
        f = direction_field(np.array([[1.0, 1.0]]), 8, 8)
        m = np.ones((8, 8), bool)
        with pytest.raises(ValueError, match="directions"):
            direction_vote(f[:, :1], m)
        with pytest.raises(ValueError, match="mask"):
            direction_vote(f, m[:4])
        with pytest.raises(ValueError, match="mask.*empty"):
            direction_vote(f, np.zeros_like(m))
        with pytest.raises(ValueError, match="cos_threshold"):
            direction_vote(f, m, cos_threshold=1.0)
        with pytest.raises(ValueError, match="n_voters"):
            direction_vote(f, m, n_voters=1)
        with pytest.raises(TypeError, match="refine"):  # "log" is the distance vote's
            direction_vote(f, m, refine="log")
        bad = f.copy()
        bad[0, 0, 2, 2] = np.nan
        with pytest.raises(ValueError, match="directions"):
            direction_vote(bad, m)


class TestDirectionWinnerAndRefinement:
    def test_refine_lands_on_the_keypoint_with_a_covariance(self):
        kps = np.array([[30.5, 20.25], [12.0, 50.0]])
        mask = disc(64, 80, (40, 32), 20)
        rng = np.random.default_rng(0)
        d = direction_field(kps, 64, 80)
        ang = np.arctan2(d[:, 1], d[:, 0]) + rng.normal(0, 0.01, d[:, 0].shape)
        noisy = np.stack([np.cos(ang), np.sin(ang)], axis=1).astype(np.float32)
        raw = direction_vote(noisy, mask, n_hypotheses=64)
        ref = direction_vote(noisy, mask, n_hypotheses=64, refine=True)
        assert ref.covariance.shape == (2, 2, 2) and np.all(np.isfinite(ref.covariance))
        assert raw.covariance is None
        err_raw = np.linalg.norm(raw.keypoints - kps, axis=1)
        err_ref = np.linalg.norm(ref.keypoints - kps, axis=1)
        assert np.all(err_ref < 0.3) and err_ref.sum() <= err_raw.sum() + 1e-9
        np.testing.assert_array_equal(ref.scores, raw.scores)  # the winner's support

    def test_parallel_lines_keep_the_winner_and_flag_the_covariance(self):
        # a one-pixel-high strip pointing at a keypoint far beyond its end, just off its line:
        # the lines are within 0.3 degrees of each other
        mask = np.zeros((20, 100), bool)
        mask[10, 5:40] = True
        d = direction_field(np.array([[80.0, 10.2]]), 20, 100)
        r = direction_vote(d, mask, refine=True)
        assert np.all(np.isnan(r.covariance[0]))
        assert np.isfinite(r.keypoints).all()

    def test_ties_prefer_the_better_fit(self):
        # exact fields: every hypothesis through the keypoint ties on the count; the winner must
        # be (one of) the exact ones, not merely the lowest index
        kps = np.array([[31.3, 17.7]])
        mask = disc(64, 80, (40, 32), 20)
        d = direction_field(kps, 64, 80)
        r = direction_vote(d, mask, cos_threshold=0.5, n_hypotheses=200)
        np.testing.assert_allclose(r.keypoints, kps, atol=1e-3)


# --------------------------------------------- argument checks (from test_hardening.py)
class TestDirectionArguments:
    def test_direction_vote_mask_ndim(self):
        d = np.ones((2, 2, 8, 8), np.float32)
        with pytest.raises(ValueError, match="^mask: expected shape"):
            direction_vote(d, np.ones((1, 8, 8)))
        with pytest.raises(ValueError, match="^mask: expected shape"):
            direction_vote(d[None], np.ones((8, 8)))

    def test_cos_threshold_names_itself(self):
        with pytest.raises(TypeError, match="cos_threshold"):
            direction_vote(np.ones((1, 2, 4, 4), np.float32), np.ones((4, 4)), cos_threshold="a")

    def test_nan_mask_pixels_are_refused(self):
        d = np.ones((1, 2, 8, 8), np.float32)
        with pytest.raises(ValueError, match="mask.*NaN"):
            direction_vote(d, np.full((8, 8), np.nan))

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"n_voters": 2**64}, "n_voters"),
            ({"seed": 2**64}, "seed"),
            ({"num_threads": -1}, "num_threads"),
        ],
    )
    def test_overflowing_integers(self, kw, name):
        with pytest.raises(ValueError, match=f"^{name}"):
            direction_vote(np.ones((1, 2, 8, 8), np.float32), np.ones((8, 8)), **kw)

    @pytest.mark.parametrize("bad", [10.5, 10.0, True, None])
    def test_field_size_must_be_integers(self, bad):
        with pytest.raises(TypeError, match="^height: expected an integer"):
            direction_field(np.array([[1.0, 2.0]]), bad, 8)
        with pytest.raises(TypeError, match="^width: expected an integer"):
            direction_field(np.array([[1.0, 2.0]]), 8, bad)
        assert direction_field(np.array([[1.0, 2.0]]), np.int64(3), 4).shape == (1, 2, 3, 4)
