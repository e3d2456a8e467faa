"""``kdfvote bench``: a quick timing of the native vote against the NumPy reference on one
synthetic scene (the full benchmark is ``python bench/vote.py``)."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

EXTRAS: tuple[str, ...] = ()  # NumPy and the native core only


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--keypoints", type=int, default=16)
    p.add_argument("--triplets", type=int, default=1024)


def _best_of(fn: Callable[[], object], n: int) -> float:
    fn()  # warm-up: the thread pool, caches
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def run(args: argparse.Namespace) -> int:
    import kdfvote
    from kdfvote.data.scenes import synthetic_scene

    kdf, mask, _ = synthetic_scene(256, args.keypoints, 0.5, 0.2, 0)
    opts = dict(n_voters=4096, n_triplets=args.triplets)
    native = _best_of(lambda: kdfvote.vote(kdf, mask, **opts), 5)
    ref = _best_of(lambda: kdfvote.vote(kdf, mask, backend="reference", **opts), 1)
    print(
        f"{args.keypoints} keypoints, 4096 voters, {3 * args.triplets} hypotheses: "
        f"native {1e3 * native:.1f} ms, NumPy reference {1e3 * ref:.0f} ms "
        f"({ref / native:.0f}x); full benchmark: python bench/vote.py"
    )
    return 0
