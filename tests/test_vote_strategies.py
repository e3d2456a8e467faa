"""The vote's scoring paths: the f32 kernel's exact winner on exact and noisy fields, and the
preemptive strategy, each held to ``kdfvote.voting.reference``."""

from __future__ import annotations

import numpy as np
import pytest

import kdfvote
from kdfvote.data.scenes import blob, corrupt, disc, exact_field, stick
from kdfvote.voting import reference

from conftest import require

H, W = 64, 72


def _scene(seed, noisy):
    rng = np.random.default_rng(seed)
    kps = rng.uniform(-30, 100, (4, 2))
    kdf = exact_field(kps, H, W)
    if noisy:
        kdf = corrupt(kdf, rng)
    return kdf, blob(H, W, rng), kps


class TestExactWinner:
    """The f32 kernel only proposes candidates; the winner and its score are decided in f64."""

    @pytest.mark.parametrize("seed", range(4))
    @pytest.mark.parametrize("noisy", [False, True])
    def test_matches_reference(self, seed, noisy):
        kdf, mask, _ = _scene(seed, noisy)
        kw = dict(n_voters=600, n_triplets=300, seed=seed)
        a = kdfvote.vote(kdf, mask, **kw)
        b = reference.vote(kdf, mask, **kw)
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-6)

    def test_exact_fields_all_voters_tie(self):
        # Every voter supports the winner: the certified tie-break path decides among thousands.
        kdf, mask, kps = _scene(9, noisy=False)
        r = kdfvote.vote(kdf, mask, n_triplets=1024)
        np.testing.assert_array_equal(r.scores, r.n_voters)
        assert np.linalg.norm(r.keypoints - kps, axis=1).max() < 1e-3
        ref = reference.vote(kdf, mask, n_triplets=1024)
        np.testing.assert_allclose(r.keypoints, ref.keypoints, atol=1e-6)

    def test_near_exact_fields_with_a_few_bad_voters(self):
        # Not every voter can be an inlier: the general path with early exits decides.
        kdf, mask, _ = _scene(5, noisy=False)
        kdf = kdf.copy()
        kdf[:, ::9, ::7] += 5.0
        kw = dict(n_voters=800, n_triplets=200)
        a, b = kdfvote.vote(kdf, mask, **kw), reference.vote(kdf, mask, **kw)
        assert (a.scores < a.n_voters).all()
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-6)

    def test_large_coordinates_stay_exact(self):
        # Keypoints thousands of pixels away: wide f32 margins, the same winner as f64.
        ys, xs = np.mgrid[0:40, 0:40]
        kps = np.array([[3000.5, -2500.25], [-4000.0, 10.0]])
        kdf = np.stack([np.hypot(xs - x, ys - y) for x, y in kps]).astype(np.float32)
        kdf = np.abs(kdf + np.random.default_rng(0).normal(0, 0.3, kdf.shape)).astype(np.float32)
        mask = np.ones((40, 40), bool)
        a, b = kdfvote.vote(kdf, mask, n_voters=500), reference.vote(kdf, mask, n_voters=500)
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-6)

    def test_thin_object(self):
        kps = np.array([[10.0, 50.0], [60.0, 12.0]])
        kdf = exact_field(kps, H, W)
        mask = stick(H, W, (5, 5), (60, 55), 1.5)
        a, b = kdfvote.vote(kdf, mask), reference.vote(kdf, mask)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-6)
        np.testing.assert_array_equal(a.scores, b.scores)


class TestPreemptive:
    @pytest.mark.parametrize("seed", range(3))
    @pytest.mark.parametrize("noisy", [False, True])
    def test_matches_reference(self, seed, noisy):
        kdf, mask, _ = _scene(seed, noisy)
        kw = dict(n_voters=700, n_triplets=400, seed=seed, strategy="preemptive")
        a, b = kdfvote.vote(kdf, mask, **kw), reference.vote(kdf, mask, **kw)
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-6)

    def test_close_to_exhaustive_on_noisy_fields(self):
        rng = np.random.default_rng(3)
        kps = rng.uniform(20, 230, (8, 2))
        kdf = corrupt(exact_field(kps, 256, 256), rng)
        mask = disc(256, 256, (128, 128), 90)
        ex = kdfvote.vote(kdf, mask)
        pre = kdfvote.vote(kdf, mask, strategy="preemptive")
        err_ex = np.linalg.norm(ex.keypoints - kps, axis=1)
        err_pre = np.linalg.norm(pre.keypoints - kps, axis=1)
        assert err_pre.max() < 1.0, err_pre
        # Its winner is one exhaustive scoring could pick, at most a few inliers behind.
        assert (pre.scores <= ex.scores).all()
        assert (pre.scores >= 0.97 * ex.scores).all()
        assert np.median(err_pre) < 2 * np.median(err_ex) + 0.1

    def test_as_accurate_as_exhaustive_on_hard_fields(self):
        # sigma 1 px and 40 % outliers, where Nistér's plain halving down to 8 finalists fell
        # 1.7 points behind within 1 px (docs/speed.md); the schedule keeps within 0.5 over
        # 120 scenes, and within 2 (a few of the 160 keypoints) over these 10.
        hits = {"exhaustive": [], "preemptive": []}
        for seed in range(10):
            rng = np.random.default_rng(9000 + seed)
            kps = rng.uniform(-50, 300, (16, 2))
            kdf = corrupt(exact_field(kps, 256, 256), rng, sigma=1.0, outliers=0.4)
            mask = blob(256, 256, rng, n=8)
            for strategy, h in hits.items():
                res = kdfvote.vote(kdf, mask, strategy=strategy, seed=seed)
                h.extend(np.linalg.norm(res.keypoints - kps, axis=1) < 1.0)
        within = {k: 100 * np.mean(v) for k, v in hits.items()}
        assert within["exhaustive"] > 85, within  # the fields are hard, not hopeless
        assert abs(within["preemptive"] - within["exhaustive"]) <= 2.0, within

    def test_thread_counts_agree(self):
        kdf, mask, _ = _scene(1, noisy=True)
        runs = [
            kdfvote.vote(kdf, mask, strategy="preemptive", refine=True, num_threads=n)
            for n in (1, 2, 3)
        ]
        for r in runs[1:]:
            np.testing.assert_array_equal(r.keypoints, runs[0].keypoints)
            np.testing.assert_array_equal(r.covariance, runs[0].covariance)

    def test_stride_order_matches_the_core(self):
        for n in (3, 4, 10, 97, 4096):
            o = reference.stride_order(n)
            assert sorted(o.tolist()) == list(range(n))

    def test_bad_strategy(self):
        kdf, mask, _ = _scene(0, noisy=False)
        with pytest.raises(ValueError, match="strategy"):
            kdfvote.vote(kdf, mask, strategy="fast")

        def core_vote(**kw):
            return kdfvote._core.vote(
                kdf[None],
                mask[None].astype(np.uint8),
                n_voters=10,
                n_triplets=10,
                threshold=0.4,
                max_distance=None,
                seed=0,
                num_threads=None,
                **kw,
            )

        with pytest.raises(ValueError, match="strategy"):
            core_vote(refine="none", strategy="fast")
        with pytest.raises(ValueError, match="refine"):  # the core checks its own names too
            core_vote(refine="yes")

    def test_torch_backend_refuses_preemptive(self):
        torch = require("torch")
        kdf, mask, _ = _scene(0, noisy=False)
        with pytest.raises(ValueError, match="strategy"):
            kdfvote.vote(
                torch.from_numpy(kdf),
                torch.from_numpy(mask),
                backend="torch",
                strategy="preemptive",
            )
