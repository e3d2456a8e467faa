"""kdfvote.kdf: ground-truth fields, encode / decode, the r rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

import kdfvote
from kdfvote import kdf

from conftest import require


class TestField:
    def test_values_match_pixel_centres(self):
        kp = np.array([[2.0, 1.0]])
        d = kdf.field(kp, 3, 4)
        assert d.shape == (1, 3, 4) and d.dtype == np.float32
        assert d[0, 1, 2] == 0.0  # pixel [row 1, col 2] is (x=2, y=1)
        assert d[0, 0, 0] == pytest.approx(math.hypot(2, 1))
        assert d[0, 2, 3] == pytest.approx(math.hypot(1, 1))

    def test_keypoints_outside_image(self):
        kp = np.array([[-10.0, -20.0], [100.0, 5.0]])
        d = kdf.field(kp, 8, 6)
        assert d[0, 0, 0] == pytest.approx(math.hypot(10, 20))
        assert d[1, 5, 5] == pytest.approx(95.0)
        assert np.all(d > 0)

    def test_batched(self):
        kp = np.random.default_rng(0).uniform(-5, 40, size=(3, 4, 2))
        d = kdf.field(kp, 32, 24)
        assert d.shape == (3, 4, 32, 24)
        for b in range(3):
            np.testing.assert_array_equal(d[b], kdf.field(kp[b], 32, 24))

    def test_numpy_equals_torch(self):
        torch = require("torch")
        kp = np.random.default_rng(1).uniform(-10, 70, size=(2, 5, 2))
        d_np = kdf.field(kp, 40, 64)
        d_t = kdf.field(torch.from_numpy(kp), 40, 64)
        assert isinstance(d_t, torch.Tensor) and d_t.dtype == torch.float32
        np.testing.assert_allclose(d_t.numpy(), d_np, rtol=1e-6, atol=1e-4)

    def test_bad_shapes(self):
        with pytest.raises(ValueError, match="keypoints"):
            kdf.field(np.zeros((4, 3)), 8, 8)
        with pytest.raises(ValueError, match="height"):
            kdf.field(np.zeros((4, 2)), 0, 8)


class TestEncodeDecode:
    def test_values(self):
        d = np.array([16.0, 32.0, 8.0, 0.0], dtype=np.float32)
        t = kdf.encode(d, 16)
        np.testing.assert_allclose(t[:3], [0.0, math.log(2), -math.log(2)], atol=1e-6)
        assert t[3] == pytest.approx(math.log(kdf.MIN_DISTANCE / 16))  # the clamp
        assert np.all(np.isfinite(t))

    def test_round_trip(self):
        d = np.random.default_rng(2).uniform(0.01, 500, size=(3, 7, 9)).astype(np.float32)
        for r in (4.0, 16.0, 22.6):
            np.testing.assert_allclose(kdf.decode(kdf.encode(d, r), r), d, rtol=2e-6)

    def test_round_trip_torch(self):
        torch = require("torch")
        d = torch.rand(2, 3, 5, 5) * 300
        out = kdf.decode(kdf.encode(d, 16), 16)
        assert isinstance(out, torch.Tensor)
        torch.testing.assert_close(out, d.clamp_min(kdf.MIN_DISTANCE), rtol=2e-6, atol=1e-5)

    def test_bad_r(self):
        with pytest.raises(ValueError, match="r"):
            kdf.encode(np.ones(3), 0)
        with pytest.raises(ValueError, match="r"):
            kdf.decode(np.ones(3), -1)


class TestRadiusForSize:
    def test_paper_value(self):
        assert kdf.radius_for_size(256, 256) == 16.0

    def test_other_sizes(self):
        assert kdf.radius_for_size(64, 64) == 8.0
        assert kdf.radius_for_size(250, 300) == pytest.approx(math.sqrt(300))


class TestVoteOnGroundTruth:
    def test_decoded_field_recovers_keypoints(self):
        rng = np.random.default_rng(3)
        kp = np.column_stack([rng.uniform(-20, 84, 6), rng.uniform(-20, 84, 6)])
        h = w = 64
        r = kdf.radius_for_size(h, w)
        d = kdf.decode(kdf.encode(kdf.field(kp, h, w), r), r)
        mask = np.zeros((h, w), bool)
        mask[16:48, 20:44] = True
        res = kdfvote.vote(d, mask, seed=0)
        np.testing.assert_allclose(res.keypoints, kp, atol=1e-3)
