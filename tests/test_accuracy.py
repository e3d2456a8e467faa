"""Accuracy of the vote on synthetic fields: exact, noisy, with outliers, many kinds of scene."""

from __future__ import annotations

import numpy as np
import pytest

import kdfvote
from kdfvote.data.scenes import blob, corrupt, disc, exact_field, stick

H, W = 256, 256
RNG = np.random.default_rng(1234)
INSIDE = RNG.uniform(10, 246, (6, 2))
OUTSIDE = np.array([[-100.0, 50.0], [400.0, 300.0], [128.0, -200.0], [-60.0, -40.0], [900.0, 90.0]])
KEYPOINTS = np.concatenate([INSIDE, OUTSIDE])
AXIS = np.array([[40.0, 60.0], [100.0, 103.3], [160.0, 146.7], [220.0, 190.0], [260.0, 218.6]])

SCENES = {
    "disc": (disc(H, W, (128, 128), 60), KEYPOINTS),
    "blob": (blob(H, W, np.random.default_rng(7)), KEYPOINTS),
    "stick": (stick(H, W, (40, 60), (220, 190), 2.5), KEYPOINTS),
    # The toy set's case: keypoints on a long thin object's axis, voters nearly collinear.
    "stick-axis": (stick(H, W, (40, 60), (220, 190), 2.5), AXIS),
    "full-image": (np.ones((H, W), bool), KEYPOINTS),
    "corner": (disc(H, W, (10, 240), 25), KEYPOINTS),
}


def _errors(result, keypoints):
    return np.linalg.norm(result.keypoints - keypoints, axis=-1)


class TestExactFields:
    @pytest.mark.parametrize("name", list(SCENES))
    def test_every_keypoint_within_a_hundredth(self, name):
        mask, kps = SCENES[name]
        kdf = exact_field(kps, H, W)
        for refine in (False, True):
            err = _errors(kdfvote.vote(kdf, mask, refine=refine), kps)
            assert err.max() < 0.01, (name, refine, err)

    def test_other_image_sizes(self):
        for h, w in ((37, 91), (480, 640)):
            kps = np.array([[w * 0.3, h * 0.6], [-0.5 * w, 2.0 * h], [w + 40.0, -30.0]])
            mask = disc(h, w, (w / 2, h / 2), min(h, w) / 3)
            err = _errors(kdfvote.vote(exact_field(kps, h, w), mask), kps)
            assert err.max() < 0.01, ((h, w), err)

    def test_keypoint_exactly_on_a_pixel(self):
        kps = np.array([[128.0, 128.0], [0.0, 0.0]])
        mask, _ = SCENES["disc"]
        err = _errors(kdfvote.vote(exact_field(kps, H, W), mask), kps)
        assert err.max() < 0.01


class TestNoisyFields:
    """σ = 0.5 px noise on every pixel and 20 % of the pixels replaced by random distances."""

    @pytest.mark.parametrize("name", ["disc", "blob", "stick", "full-image"])
    def test_median_error_below_0_3_px(self, name):
        mask, kps = SCENES[name]
        kdf = exact_field(kps, H, W)
        errs = [
            _errors(kdfvote.vote(corrupt(kdf, np.random.default_rng(s)), mask, seed=s), kps)
            for s in range(3)
        ]
        assert np.median(errs) < 0.3, (name, np.median(errs))

    def test_lmo_sized_frame(self):
        h, w = 480, 640
        rng = np.random.default_rng(5)
        kps = np.concatenate([rng.uniform(0, [w, h], (6, 2)), [[-200.0, 100.0], [800.0, -60.0]]])
        mask = blob(h, w, rng)
        err = _errors(kdfvote.vote(corrupt(exact_field(kps, h, w), rng), mask), kps)
        assert np.median(err) < 0.3, err

    def test_refinement_improves_noisy_fields(self):
        mask, kps = SCENES["blob"]
        kdf = exact_field(kps, H, W)
        plain, refined = [], []
        for s in range(3):
            noisy = corrupt(kdf, np.random.default_rng(100 + s))
            plain.append(_errors(kdfvote.vote(noisy, mask, seed=s), kps))
            refined.append(_errors(kdfvote.vote(noisy, mask, seed=s, refine=True), kps))
        assert np.median(refined) < 0.75 * np.median(plain), (np.median(refined), np.median(plain))

    def test_covariance_reflects_the_noise(self):
        mask, kps = SCENES["disc"]
        kdf = exact_field(kps[:4], H, W)
        lo = kdfvote.vote(corrupt(kdf, np.random.default_rng(0), sigma=0.2), mask, refine=True)
        hi = kdfvote.vote(corrupt(kdf, np.random.default_rng(0), sigma=1.0), mask, refine=True)
        tr = lambda c: np.trace(c, axis1=-2, axis2=-1)  # noqa: E731
        assert np.all(tr(hi.covariance) > tr(lo.covariance))

    def test_heavy_outliers_still_vote(self):
        mask, kps = SCENES["disc"]
        kdf = exact_field(kps, H, W)
        noisy = corrupt(kdf, np.random.default_rng(9), sigma=0.3, outliers=0.5)
        err = _errors(kdfvote.vote(noisy, mask), kps)
        assert np.median(err) < 0.5

    def test_max_distance_keeps_the_near_voters(self):
        # A field trained only within 64 px (the paper's distance-limited loss): garbage beyond.
        mask = np.ones((H, W), bool)
        kps = np.array([[100.0, 120.0], [30.0, 200.0]])
        kdf = exact_field(kps, H, W)
        rng = np.random.default_rng(3)
        far = kdf >= 64
        kdf[far] = rng.uniform(0, 64, far.sum())
        assert _errors(kdfvote.vote(kdf, mask, max_distance=64.0), kps).max() < 0.01
