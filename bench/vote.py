"""Benchmark: the Rust vote against a plain C/OpenMP float32 loop, a plain batched torch vote,
the torch backend and (optionally) the NumPy reference, all in this process on the same fields.

The paper's settings: K = 16 keypoints, 4096 voters, 1024 triplets (3072 hypotheses) and 64
triplets (192 hypotheses, the paper's run-time setting). Prints the ratios issue 12 asks for, the
preemptive strategy's speed and accuracy (synthetic scenes at three noise levels, and LM-O
ground-truth fields where ../shared/data has them), and scaling tables (time against n_voters,
hypotheses, K, threads and batch). Writes bench/results/vote.json and, with matplotlib,
bench/results/vote.png.

    python bench/vote.py [--repeats 21] [--size 256] [--reference] [--no-torch] [--no-scaling]
                         [--accuracy-scenes 24] [--lmo-instances 30]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import kdfvote
from kdfvote._io import atomic_write
from kdfvote.data.scenes import blob, corrupt, exact_field

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # bench/torch_baseline.py

RESULTS = HERE / "results"
DATA = Path(os.environ.get("KDFVOTE_DATA", HERE.parents[1] / "shared" / "data"))
FULL = dict(n_voters=4096, n_triplets=1024)
#: Field noise of the accuracy checks: (sigma px, outlier fraction); the first is the timing's.
NOISE_LEVELS = ((0.5, 0.2), (1.0, 0.4), (1.5, 0.5))
SMALL = dict(n_voters=4096, n_triplets=64)


def timed(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls after a warm-up. On this project's shared virtual machine
    medians moved by 1.5-2x between runs of the same code (the C loop's thread scaling came out
    at 0.96x in one); the minimum is the work itself, what ratios between two codes need."""
    fn()  # warm-up: pools, caches, lazy imports
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def timed_together(fns: dict, repeats: int) -> dict[str, float]:
    """The fastest of ``repeats`` calls of each of ``fns``, called in turns (one call of each
    per round) after a warm-up of each."""
    for fn in fns.values():
        fn()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def c_loop():
    """The compiled C loop as a callable, or None (with the reason) without a compiler."""
    cc = shutil.which(os.environ.get("CC", "cc"))
    if cc is None:
        return None, "no C compiler (cc) found"
    out = Path(tempfile.mkdtemp(prefix="kdfvote-bench-")) / "c_loop.so"
    cmd = [
        cc,
        "-O3",
        "-march=native",
        "-fopenmp",
        "-shared",
        "-fPIC",
        str(HERE / "c_loop.c"),
        "-o",
        str(out),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        return None, f"cc failed: {res.stderr.strip()[:200]}"
    lib = ctypes.CDLL(str(out))
    f = lib.count_inliers
    fp = ctypes.POINTER(ctypes.c_float)
    f.argtypes = [ctypes.c_int] * 4 + [fp] * 6 + [ctypes.POINTER(ctypes.c_int32)]
    return f, " ".join(cmd[:5])


def c_inputs(kdf, mask, n_voters, n_hyps, rng):
    """Voters (f32 coordinates, squared bounds) and random hypotheses for the C loop."""
    k = kdf.shape[0]
    pix = np.flatnonzero(mask)
    idx = np.stack([rng.choice(pix, min(n_voters, len(pix)), replace=False) for _ in range(k)])
    w = mask.shape[1]
    px, py = (idx % w).astype(np.float32), (idx // w).astype(np.float32)
    r = np.take_along_axis(kdf.reshape(k, -1), idx, 1).astype(np.float64)
    lo2 = np.where(r > 0.4, (r - 0.4) ** 2, -1.0).astype(np.float32)
    hi2 = ((r + 0.4) ** 2).astype(np.float32)
    hx = rng.uniform(0, w, (k, n_hyps)).astype(np.float32)
    hy = rng.uniform(0, mask.shape[0], (k, n_hyps)).astype(np.float32)
    return hx, hy, px, py, lo2, hi2


def run_c(fn, threads, arrays):
    hx, hy, px, py, lo2, hi2 = arrays
    out = np.empty(hx.shape, np.int32)
    fp = ctypes.POINTER(ctypes.c_float)
    fn(
        threads,
        hx.shape[0],
        hx.shape[1],
        px.shape[1],
        *(np.ascontiguousarray(a).ctypes.data_as(fp) for a in (hx, hy, px, py, lo2, hi2)),
        out.ctypes.data_as(ctypes.POINTER(ctypes.c_int32)),
    )
    return out


def within(result, kps, px=1.0):
    return float(100 * np.mean(np.linalg.norm(result.keypoints - kps, axis=-1) < px))


def lmo_accuracy(n_instances: int, noise=((0.5, 0.2), (1.0, 0.4))) -> dict | str:
    """Preemptive against exhaustive on LM-O ground-truth fields: each instance's 9 PVNet
    keypoints projected with its pose, exact distance fields over the 640 x 480 frame, corrupted
    (sigma px, outlier fraction), and the visible mask. Keypoints within 1 px, in %."""
    root = DATA / "lmo"
    if not root.exists():
        return f"skipped: no LM-O data at {root}"
    from kdfvote.data.bop import BOPDataset
    from kdfvote.geometry.projection import project
    from kdfvote.keypoints import pvnet_keypoints

    ds = BOPDataset(root)
    rng = np.random.default_rng(7)
    hits: dict[str, dict[str, list[float]]] = {}
    used = 0
    for i in np.linspace(0, len(ds) - 1, min(len(ds), 3 * n_instances)).astype(int):
        item = ds[int(i)]
        mask = item["mask_visib"]
        if mask.sum() < 300 or used == n_instances:  # heavily occluded: too few voters
            continue
        used += 1
        kps = pvnet_keypoints(ds.model_points(int(item["obj_id"])))
        kp2 = project(kps, item["K"], item["R"], item["t"])
        exact = exact_field(kp2, *mask.shape)
        for sigma, outliers in noise:
            f = corrupt(exact, rng, sigma=sigma, outliers=outliers)
            row = hits.setdefault(f"sigma {sigma} px, {outliers:.0%} outliers", {})
            for strat in ("exhaustive", "preemptive"):
                res = kdfvote.vote(f, mask, strategy=strat, seed=int(i), **FULL)
                row.setdefault(strat, []).append(within(res, kp2))
    out: dict = {name: {k: float(np.mean(v)) for k, v in row.items()} for name, row in hits.items()}
    out["instances"] = used
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21, help="calls per timing (the fastest counts)")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--keypoints", type=int, default=16)
    ap.add_argument("--reference", action="store_true", help="also time the NumPy reference")
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument(
        "--accuracy-scenes",
        type=int,
        default=24,
        help="synthetic scenes per noise level for the preemptive accuracy check",
    )
    ap.add_argument(
        "--lmo-instances",
        type=int,
        default=30,
        help="LM-O instances for the preemptive accuracy check on ground-truth fields (0: none)",
    )
    args = ap.parse_args(argv)
    rep = args.repeats
    threads = kdfvote._core.default_threads()

    rng = np.random.default_rng(0)
    s = args.size
    kps = rng.uniform(-0.2 * s, 1.2 * s, (args.keypoints, 2))
    exact = exact_field(kps, s, s)
    noisy = corrupt(exact, rng)
    mask = blob(s, s, rng, n=8)
    print(
        f"fields: {args.keypoints} x {s} x {s}, mask pixels: {int(mask.sum())}, "
        f"threads: {threads}, machine: {platform.processor() or platform.machine()}, "
        f"load average: {os.getloadavg()[0]:.1f}"
    )

    vote = kdfvote.vote
    # The 2-thread Rust timings in turns, so that a slow spell of this shared machine hits
    # all of them alike and not only the one being timed (the ratios compare them).
    t = timed_together(
        {
            "full_noisy": lambda: vote(noisy, mask, **FULL),
            "full_exact": lambda: vote(exact, mask, **FULL),
            "small_noisy": lambda: vote(noisy, mask, **SMALL),
            "small_exact": lambda: vote(exact, mask, **SMALL),
            "full_noisy_preemptive": lambda: vote(noisy, mask, strategy="preemptive", **FULL),
            "full_exact_preemptive": lambda: vote(exact, mask, strategy="preemptive", **FULL),
        },
        rep,
    )
    # Last: right after a run on a 1-thread pool, the 2-thread runs here came out ~1.6x slower
    # for some 100 ms (the scheduler still had both workers on one vCPU; measured 3.4 -> 5.6 ms
    # for the preemptive vote), so single-thread timings must not precede the others.
    t["full_noisy_1thread"] = timed(lambda: vote(noisy, mask, num_threads=1, **FULL), rep)

    fn, how = c_loop()
    if fn is None:
        print(f"C loop skipped: {how}")
    else:
        arrays = c_inputs(noisy, mask, 4096, 3 * FULL["n_triplets"], rng)
        t["c_loop_full"] = timed(lambda: run_c(fn, threads, arrays), rep)
        t["c_loop_full_1thread"] = timed(lambda: run_c(fn, 1, arrays), rep)

    if not args.no_torch:
        try:
            import torch
            from torch_baseline import plain_vote

            tk, tm = torch.from_numpy(noisy), torch.from_numpy(mask)
            t["torch_plain_full"] = timed(lambda: plain_vote(tk, tm, **FULL), 1)
            t["torch_backend_full"] = timed(lambda: vote(tk, tm, backend="torch", **FULL), 1)
            t["torch_threads"] = torch.get_num_threads()
        except ImportError:
            print("torch not installed: torch baselines skipped")
    if args.reference:
        t["reference_full"] = timed(lambda: vote(noisy, mask, backend="reference", **FULL), 1)

    ratios = {
        "full / C loop (done when <= 0.8)": ("full_noisy", "c_loop_full"),
        "192 hyps / C loop full (<= 0.12)": ("small_noisy", "c_loop_full"),
        "exact / noisy, full (<= 1.3)": ("full_exact", "full_noisy"),
        "exact / noisy, 192 hyps": ("small_exact", "small_noisy"),
        "1 thread / 2 threads (>= 1.8)": ("full_noisy_1thread", "full_noisy"),
        "C loop 1 thread / 2 threads": ("c_loop_full_1thread", "c_loop_full"),
        "exhaustive / preemptive (>= 4)": ("full_noisy", "full_noisy_preemptive"),
        "exhaustive / preemptive, exact": ("full_exact", "full_exact_preemptive"),
        "plain torch / Rust (>= 120)": ("torch_plain_full", "full_noisy"),
        "torch backend / plain torch (<= 1)": ("torch_backend_full", "torch_plain_full"),
        "reference / Rust": ("reference_full", "full_noisy"),
    }
    print(f"\n{'timing':<28} {'ms':>10}")
    for key, val in t.items():
        if key.endswith("_threads"):
            continue
        print(f"{key:<28} {1e3 * val:10.2f}")
    ratio_out = {}
    print(f"\n{'ratio':<40} {'value':>8}")
    for name, (a, b) in ratios.items():
        if a in t and b in t:
            ratio_out[name] = t[a] / t[b]
            print(f"{name:<40} {ratio_out[name]:8.3f}")

    # Preemptive accuracy: keypoints within 1 px on test scenes (seeds apart from the timing
    # scene's), the bench's noise and two harder levels, the same scenes for both strategies.
    accuracy: dict[str, dict[str, float]] = {}
    print(f"\nkeypoints within 1 px ({args.accuracy_scenes} scenes x {args.keypoints}):")
    for sigma, outliers in NOISE_LEVELS:
        acc: dict[str, list[float]] = {"exhaustive": [], "preemptive": []}
        for seed in range(args.accuracy_scenes):
            r = np.random.default_rng(5000 + seed)
            kp = r.uniform(-0.2 * s, 1.2 * s, (args.keypoints, 2))
            f = corrupt(exact_field(kp, s, s), r, sigma=sigma, outliers=outliers)
            m = blob(s, s, r, n=8)
            for strat in acc:
                acc[strat].append(within(vote(f, m, strategy=strat, seed=seed, **FULL), kp))
        name = f"sigma {sigma} px, {outliers:.0%} outliers"
        accuracy[name] = {k: float(np.mean(v)) for k, v in acc.items()}
        print(
            f"  {name}: exhaustive {accuracy[name]['exhaustive']:.2f} %, "
            f"preemptive {accuracy[name]['preemptive']:.2f} %"
        )

    lmo = lmo_accuracy(args.lmo_instances) if args.lmo_instances else "skipped (--lmo-instances 0)"
    if isinstance(lmo, str):
        print(f"\nLM-O ground-truth fields: {lmo}")
    else:
        print(
            f"\nkeypoints within 1 px, LM-O ground-truth fields ({lmo['instances']} instances x 9):"
        )
        for name, row in lmo.items():
            if name != "instances":
                print(
                    f"  {name}: exhaustive {row['exhaustive']:.2f} %, "
                    f"preemptive {row['preemptive']:.2f} %"
                )

    scaling = {}
    if not args.no_scaling:
        base = dict(FULL)
        sweeps = {
            "n_voters": [256, 1024, 4096],
            "hypotheses": [192, 768, 3072],
            "K": [1, 4, 16],
            "threads": [1, 2],
            "batch": [1, 2, 4],
        }
        for name, values in sweeps.items():
            rows = []
            for v in values:
                kw, f, m = dict(base), noisy, mask
                if name == "n_voters":
                    kw["n_voters"] = v
                elif name == "hypotheses":
                    kw["n_triplets"] = v // 3
                elif name == "K":
                    f = noisy[:v]
                elif name == "threads":
                    kw["num_threads"] = v
                else:
                    f, m = np.stack([noisy] * v), np.stack([mask] * v)
                rows.append((v, timed(lambda: vote(f, m, **kw), max(1, rep // 2))))
            scaling[name] = rows
            print(f"\n{name:>10} {'ms':>9}")
            for v, sec in rows:
                print(f"{v:>10} {1e3 * sec:9.2f}")

    meta = {
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "threads": threads,
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "kdfvote": kdfvote.__version__,
        "keypoints": args.keypoints,
        "size": s,
        "c_loop": how,
    }
    report = {
        "meta": meta,
        "times_s": t,
        "ratios": ratio_out,
        "accuracy_1px": accuracy,
        "accuracy_1px_lmo": lmo,
        "scaling_s": scaling,
    }
    atomic_write(RESULTS / "vote.json", json.dumps(report, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(scaling) + 1, figsize=(4 * (len(scaling) + 1), 3.4))
        axes = np.atleast_1d(axes)
        for ax, (name, rows) in zip(axes[:-1], scaling.items(), strict=True):
            ax.plot([v for v, _ in rows], [1e3 * x for _, x in rows], "o-")
            ax.set_xlabel(name)
            ax.set_ylabel("ms per vote")
            ax.set_xscale("log", base=2)
            ax.set_ylim(bottom=0)
        ax = axes[-1]
        bars = [
            (k, t[k])
            for k in (
                "full_noisy",
                "full_exact",
                "full_noisy_preemptive",
                "small_noisy",
                "c_loop_full",
            )
            if k in t
        ]
        ax.barh([k for k, _ in bars], [1e3 * v for _, v in bars])
        ax.set_xlabel("ms")
        fig.suptitle(
            f"Distance vote, {args.keypoints} x {s}x{s}, {os.cpu_count()} cores "
            f"(load {os.getloadavg()[0]:.1f})"
        )
        fig.tight_layout()
        tmp = RESULTS / "vote.tmp.png"
        fig.savefig(tmp, dpi=100)
        os.replace(tmp, RESULTS / "vote.png")
        print(f"wrote {RESULTS / 'vote.png'}")
    except ImportError:
        print("matplotlib not installed: no plot (pip install matplotlib)")
    print(f"wrote {RESULTS / 'vote.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
