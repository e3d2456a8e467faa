"""Benchmark: the Rust vote against the NumPy reference and a batched torch CPU vote.

All three run in this process on the same fields, at the paper's settings: K = 16 keypoints,
4096 voters, 1024 triplets (3072 hypotheses) and 64 triplets (192 hypotheses, the paper's run-time
setting). Prints a table of median times and speed-up ratios; writes bench/results/vote.json and,
with matplotlib installed, bench/results/vote.png.

    python bench/vote.py [--repeats 5] [--size 256]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import kdfvote
from kdfvote._io import atomic_write

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scenes import blob, corrupt, exact_field  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def timed(fn, repeats: int) -> float:
    fn()  # warm-up: pools, caches, lazy imports
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--keypoints", type=int, default=16)
    ap.add_argument("--skip-reference", action="store_true")
    args = ap.parse_args(argv)

    rng = np.random.default_rng(0)
    s = args.size
    kps = rng.uniform(-0.2 * s, 1.2 * s, (args.keypoints, 2))
    kdf = corrupt(exact_field(kps, s, s), rng)
    mask = blob(s, s, rng, n=8)
    print(f"fields: {args.keypoints} x {s} x {s}, mask pixels: {int(mask.sum())}, "
          f"threads: {kdfvote._core.default_threads()}")

    rows = []
    for n_triplets in (1024, 64):
        opts = dict(n_voters=4096, n_triplets=n_triplets)
        native = timed(lambda: kdfvote.vote(kdf, mask, **opts), args.repeats)
        row = {"n_triplets": n_triplets, "hypotheses": 3 * n_triplets, "native_s": native}
        try:
            import torch

            tk, tm = torch.from_numpy(kdf), torch.from_numpy(mask)
            row["torch_s"] = timed(
                lambda: kdfvote.vote(tk, tm, backend="torch", **opts), max(1, args.repeats // 3)
            )
            row["torch_threads"] = torch.get_num_threads()
        except ImportError:
            pass
        if not args.skip_reference:
            row["reference_s"] = timed(
                lambda: kdfvote.vote(kdf, mask, backend="reference", **opts), 1
            )
        for base in ("reference", "torch"):
            if f"{base}_s" in row:
                row[f"speedup_vs_{base}"] = row[f"{base}_s"] / native
        rows.append(row)

    head = f"{'hypotheses':>10} {'native ms':>10} {'torch ms':>10} {'numpy ms':>10} " \
           f"{'x torch':>8} {'x numpy':>8}"
    print(head)
    for r in rows:
        def ms(key):
            return f"{1e3 * r[key]:10.1f}" if key in r else f"{'-':>10}"

        def x(key):
            return f"{r[key]:8.1f}" if key in r else f"{'-':>8}"

        print(f"{r['hypotheses']:>10} {ms('native_s')} {ms('torch_s')} {ms('reference_s')} "
              f"{x('speedup_vs_torch')} {x('speedup_vs_reference')}")

    meta = {
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "kdfvote": kdfvote.__version__,
        "keypoints": args.keypoints,
        "size": s,
        "n_voters": 4096,
    }
    atomic_write(RESULTS / "vote.json", json.dumps({"meta": meta, "rows": rows}, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        labels = [f"{r['hypotheses']} hyps" for r in rows]
        x = np.arange(len(rows))
        for i, (key, name) in enumerate(
            [("native_s", "kdfvote (Rust)"), ("torch_s", "torch CPU"), ("reference_s", "NumPy")]
        ):
            vals = [1e3 * r.get(key, np.nan) for r in rows]
            ax.bar(x + (i - 1) * 0.27, vals, 0.27, label=name)
        ax.set_yscale("log")
        ax.set_xticks(x, labels)
        ax.set_ylabel(f"ms per vote of {args.keypoints} fields")
        ax.set_title(f"Distance vote, {s}x{s}, 4096 voters, {os.cpu_count()} cores")
        ax.legend()
        fig.tight_layout()
        tmp = RESULTS / "vote.tmp.png"
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, RESULTS / "vote.png")
    except ImportError:
        pass
    print(f"wrote {RESULTS / 'vote.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
