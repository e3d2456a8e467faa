"""``kdfvote demo``: the shipped swab network on held-out toy scenes (default), the synthetic
render with corrupted ground-truth fields (``--fields synthetic``), or a vote on synthetic fields
that needs nothing but NumPy (``--fields-only``)."""

from __future__ import annotations

import argparse
import time

from . import _extras
from ._args import add_no_progress

EXTRAS: tuple[str, ...] = ()  # --fields-only needs none; the others load torch / OpenCV


def add_arguments(demo: argparse.ArgumentParser) -> None:
    demo.add_argument(
        "--fields",
        choices=("trained", "synthetic"),
        default="trained",
        help="trained: the shipped swab model; synthetic: corrupted GT fields",
    )
    demo.add_argument("--n", type=int, default=4, help="trained: scenes to run")
    demo.add_argument("--sigma", type=float, default=1.0, help="synthetic: field noise (px)")
    demo.add_argument(
        "--outliers", type=float, default=0.1, help="synthetic: fraction of random pixels"
    )
    demo.add_argument("--seed", type=int, default=None)
    demo.add_argument(
        "--out",
        default=None,
        help="trained: folder of PNGs (kdfvote-demo/); synthetic: the PNG (kdfvote-demo.png)",
    )
    add_no_progress(demo)
    demo.add_argument(
        "--fields-only",
        action="store_true",
        help="only vote on synthetic fields (needs nothing but NumPy)",
    )
    demo.add_argument("--size", type=int, default=256, help="with --fields-only")
    demo.add_argument("--keypoints", type=int, default=9, help="with --fields-only")


def run(args: argparse.Namespace) -> int:
    if args.fields == "trained" and not args.fields_only:
        # the shipped model runs in torch, or without it in onnxruntime (its ONNX file)
        net = _extras.network_extras()
        _extras.check("demo", (*net, "geometry") if net == ("torch",) else net)
        from .demo_swab import DEMO_SEED, run_swab_demo

        out = args.out if args.out is not None else "kdfvote-demo"
        seed = DEMO_SEED if args.seed is None else args.seed
        res = run_swab_demo(args.n, seed=seed, out=out, progress=args.progress)
        print(res["report"])
        return 0 if res["mean"] else 1
    if not args.fields_only:
        _extras.check("demo --fields synthetic", ("geometry",))
        from .demo_synthetic import run_demo

        res = run_demo(args.seed or 0, args.sigma, args.outliers, args.out or "kdfvote-demo.png")
        print(res["report"])
        return 0
    return _fields_only(args)


def _fields_only(args: argparse.Namespace) -> int:
    import numpy as np

    import kdfvote
    from kdfvote.data.scenes import synthetic_scene

    kdf, mask, kps = synthetic_scene(
        args.size, args.keypoints, args.sigma, args.outliers, args.seed or 0
    )
    print(
        f"synthetic scene: {args.keypoints} keypoints, {args.size}x{args.size} fields, "
        f"{int(mask.sum())} object pixels, noise {args.sigma} px, {args.outliers:.0%} outliers"
    )
    t0 = time.perf_counter()
    res = kdfvote.vote(kdf, mask, refine=True, seed=args.seed or 0)
    dt = time.perf_counter() - t0
    err = np.linalg.norm(res.keypoints - kps, axis=1)
    print(
        f"{'k':>3} {'true x':>9} {'true y':>9} {'voted x':>9} {'voted y':>9} {'err px':>7} "
        f"{'inliers':>8}"
    )
    for i, (t, v, e, r) in enumerate(zip(kps, res.keypoints, err, res.inlier_ratio, strict=True)):
        print(f"{i:>3} {t[0]:9.2f} {t[1]:9.2f} {v[0]:9.2f} {v[1]:9.2f} {e:7.3f} {r:8.1%}")
    print(
        f"median error {np.median(err):.3f} px, max {err.max():.3f} px; "
        f"vote took {1e3 * dt:.1f} ms ({kdfvote._core.default_threads()} threads)"
    )
    return 0
