"""``kdfvote bench``: a quick timing of the native vote against the NumPy reference on one
synthetic scene (the full benchmark is ``python bench/vote.py``)."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

EXTRAS: tuple[str, ...] = ()  # NumPy and the native core only


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..voting.defaults import N_TRIPLETS

    p.add_argument("--keypoints", type=int, default=16)
    p.add_argument("--triplets", type=int, default=N_TRIPLETS)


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
    from kdfvote.voting.defaults import N_VOTERS

    kdf, mask, _ = synthetic_scene(256, args.keypoints, 0.5, 0.2, 0)
    opts = dict(n_voters=N_VOTERS, n_triplets=args.triplets)
    native = _best_of(lambda: kdfvote.vote(kdf, mask, **opts), 5)
    ref = _best_of(lambda: kdfvote.vote(kdf, mask, backend="reference", **opts), 1)
    print(
        f"{args.keypoints} keypoints, {N_VOTERS} voters, {3 * args.triplets} hypotheses: "
        f"native {1e3 * native:.1f} ms, NumPy reference {1e3 * ref:.0f} ms "
        f"({ref / native:.0f}x); full benchmark: python bench/vote.py"
    )
    return 0
