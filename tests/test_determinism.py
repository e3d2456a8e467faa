"""Same inputs and seed give the same output, whatever the thread count, and forks are safe."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np

import kdfvote
from kdfvote.data.scenes import blob, corrupt, exact_field

H, W = 96, 96


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    kps = rng.uniform(-20, 110, (5, 2))
    return corrupt(exact_field(kps, H, W), rng), blob(H, W, rng)


class TestDeterminism:
    def test_thread_counts_agree(self):
        kdf, mask = _scene()
        batch = np.stack([kdf, kdf[::-1].copy()]), np.stack([mask, mask[::-1]])
        runs = [kdfvote.vote(*batch, refine=True, num_threads=n) for n in (1, 2, 3, 7)]
        for r in runs[1:]:
            np.testing.assert_array_equal(r.keypoints, runs[0].keypoints)
            np.testing.assert_array_equal(r.scores, runs[0].scores)
            np.testing.assert_array_equal(r.covariance, runs[0].covariance)

    def test_repeatable_and_seed_dependent(self):
        kdf, mask = _scene(1)
        a = kdfvote.vote(kdf, mask, n_voters=200, n_triplets=50, seed=3)
        b = kdfvote.vote(kdf, mask, n_voters=200, n_triplets=50, seed=3)
        c = kdfvote.vote(kdf, mask, n_voters=200, n_triplets=50, seed=4)
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
        assert not np.array_equal(a.keypoints, c.keypoints)

    def test_batch_item_equals_single_call_with_its_task_index(self):
        # Batch item b, keypoint k uses sampling task b*K + k: item 0 equals a single call.
        kdf, mask = _scene(2)
        single = kdfvote.vote(kdf, mask, n_voters=300)
        batched = kdfvote.vote(np.stack([kdf, kdf]), np.stack([mask, mask]), n_voters=300)
        np.testing.assert_array_equal(batched.keypoints[0], single.keypoints)

    def test_reference_backend_agrees(self):
        kdf, mask = _scene(3)
        a = kdfvote.vote(kdf, mask, n_voters=500, n_triplets=100)
        b = kdfvote.vote(kdf, mask, n_voters=500, n_triplets=100, backend="reference")
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-6)
        np.testing.assert_array_equal(a.scores, b.scores)


class TestFork:
    def test_vote_in_forked_children_after_parent_used_the_pool(self):
        # A child forked after the parent voted must not wait on the parent's (dead) threads.
        code = textwrap.dedent(
            """
            import multiprocessing as mp, numpy as np, kdfvote
            rng = np.random.default_rng(0)
            kdf = rng.uniform(0, 50, (4, 64, 64)).astype(np.float32)
            mask = np.ones((64, 64), bool)
            want = kdfvote.vote(kdf, mask, n_voters=500).keypoints
            def child(_):
                return kdfvote.vote(kdf, mask, n_voters=500, num_threads=2).keypoints
            with mp.get_context("fork").Pool(2) as pool:
                got = pool.map(child, range(4))
            assert all(np.array_equal(g, want) for g in got)
            print("ok")
            """
        )
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
        )
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == "ok"
