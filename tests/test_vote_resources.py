"""The vote's resources: thread pools stay bounded and unshared, and a vote too big for memory
is a MemoryError, not an abort (each check in a subprocess, so a crash fails the test)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import kdfvote


def _run(code: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


class TestThreads:
    def test_num_threads_is_capped(self):
        kdf = np.ones((1, 8, 8), np.float32)
        mask = np.ones((8, 8), bool)
        for bad in (257, 1000):
            with pytest.raises(ValueError, match="num_threads"):
                kdfvote.vote(kdf, mask, num_threads=bad)
        kdfvote.vote(kdf, mask, num_threads=256)

    def test_many_sizes_leave_few_threads(self):
        out = _run(
            """
            import os, time, numpy as np, kdfvote
            kdf = np.ones((1, 8, 8), np.float32); mask = np.ones((8, 8), bool)
            base = len(os.listdir("/proc/self/task"))
            for n in range(1, 61):
                kdfvote.vote(kdf, mask, num_threads=n)
            for _ in range(100):  # dropped pools' threads exit asynchronously
                extra = len(os.listdir("/proc/self/task")) - base
                if extra <= 4 * os.cpu_count() + 16:
                    break
                time.sleep(0.05)
            print(extra)
            """
        )
        assert out.returncode == 0, out.stderr
        assert int(out.stdout) <= 4 * __import__("os").cpu_count() + 16

    def test_two_python_threads_with_one_thread_each(self):
        # Each call leases its own pool: both run at once, and both get the right answer.
        out = _run(
            """
            import threading, numpy as np, kdfvote
            rng = np.random.default_rng(0)
            kdf = rng.uniform(0, 60, (4, 96, 96)).astype(np.float32)
            mask = np.ones((96, 96), bool)
            want = kdfvote.vote(kdf, mask, num_threads=1).keypoints
            got, names, barrier = [], set(), threading.Barrier(2)
            def work():
                barrier.wait()
                for _ in range(3):
                    got.append(kdfvote.vote(kdf, mask, num_threads=1).keypoints)
            ts = [threading.Thread(target=work) for _ in range(2)]
            [t.start() for t in ts]; [t.join() for t in ts]
            assert len(got) == 6 and all(np.array_equal(g, want) for g in got)
            print("ok")
            """
        )
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == "ok"


class TestMemory:
    def test_huge_n_triplets_is_a_memory_error_under_an_address_space_limit(self):
        out = _run(
            """
            import resource, numpy as np, kdfvote
            kdf = np.ones((1, 16, 16), np.float32); mask = np.ones((16, 16), bool)
            kdfvote.vote(kdf, mask)  # imports, pools and code paths warm before the limit
            limit = 1 << 30
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            try:
                kdfvote.vote(kdf, mask, n_triplets=2**24, num_threads=1)
            except MemoryError as e:
                assert "n_triplets" in str(e), e
                print("memory error")
            # The interpreter is still usable, and so is a normal vote.
            print(kdfvote.vote(kdf, mask, num_threads=1).scores.shape)
            """
        )
        assert out.returncode == 0, out.stderr
        assert out.stdout.split("\n")[:2] == ["memory error", "(1,)"]

    @pytest.mark.parametrize(
        "call, arg",
        [
            # the direction vote's hypotheses and their scores grow with n_hypotheses
            (
                "direction_vote(np.ones((1, 2, 16, 16), np.float32), mask, "
                "n_hypotheses=2**24, num_threads=1)",
                "n_hypotheses",
            ),
            # the low-level twin's copies of the triplets and its 3N hypotheses grow with N
            ("_core.hypotheses(P, R, T)", "triplets"),
            # the scores of M hypotheses, and the copy of them, grow with M
            ("_core.score(H, P, R, 0.4, num_threads=1)", "hyps"),
        ],
        ids=["direction_vote", "core_hypotheses", "core_score"],
    )
    def test_other_large_buffers_are_memory_errors(self, call, arg):
        out = _run(
            f"""
            import resource, numpy as np, kdfvote
            from kdfvote import _core
            from kdfvote.voting.direction import direction_vote
            mask = np.ones((16, 16), bool)
            direction_vote(np.ones((1, 2, 16, 16), np.float32), mask)  # warm
            P = np.random.default_rng(0).uniform(0, 10, (100, 2)); R = np.ones(100)
            T = np.random.default_rng(0).integers(0, 100, (2**23, 3))  # 201 MB, before the limit
            H = np.zeros((2**24, 2))  # 268 MB
            _core.hypotheses(P, R, T[:10]); _core.score(H[:10], P, R, 0.4)
            used = int(open("/proc/self/statm").read().split()[0]) * resource.getpagesize()
            for extra in (100, 350):  # MB left: the first buffer fails, or a later one
                limit = used + extra * (1 << 20)
                resource.setrlimit(resource.RLIMIT_AS, (limit, resource.RLIM_INFINITY))
                try:
                    {call}
                    print("no error")
                except MemoryError as e:
                    assert "{arg}" in str(e), e
                    print("memory error")
            resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY,) * 2)
            print(_core.hypotheses(P, R, T[:10]).shape)
            """
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.split("\n")[:3] == ["memory error", "memory error", "(30, 2)"]
