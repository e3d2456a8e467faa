"""The PVNet-style direction vote (the paper's baseline)."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.direction import direction_field, direction_vote

from scenes import disc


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
        bad = f.copy()
        bad[0, 0, 2, 2] = np.nan
        with pytest.raises(ValueError, match="directions"):
            direction_vote(bad, m)
