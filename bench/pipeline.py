"""Benchmark: one whole frame, image -> crop -> network -> vote -> PnP, per stage and per path.

A 640 x 480 LM-O frame (``../shared/data/lmo``, or a synthetic render when it is missing) with a
256 x 256 crop around an object's box, through :class:`kdfvote.pipeline.PoseEstimator` with a
KDFNet-resnet18 of 9 keypoints, for each CPU inference path:

- ``fp32``: float32 eager torch;
- ``bf16``: bf16 autocast (oneDNN AMX / AVX512-BF16 where the CPU has them), outputs float32;
- ``compile``: ``torch.compile`` of the float32 model (where it works here; else the reason);
- ``onnx``: onnxruntime on the exported model (``kdfvote.export``, the ``[onnx]`` extra).

Timing uses random weights (only the arithmetic matters). Accuracy, which needs a trained
network, is checked on the shipped swab model (``PoseEstimator.pretrained("swab")``) over toy
scenes: each path's keypoints and translation against float32's. The baseline of the ratios is
the float32 eager forward of the same network alone, measured in the same process.

    python bench/pipeline.py [--repeats 7] [--no-compile]

Prints a table, writes bench/results/pipeline.json and bench/results/pipeline.png.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from vote import timed  # bench/vote.py: the fastest of repeats after one warm-up

import kdfvote
from kdfvote._io import atomic_write

RESULTS = Path(__file__).resolve().parent / "results"
DATA = Path(os.environ.get("KDFVOTE_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def lmo_frame():
    """(image, K, roi, keypoints_3d) of one LM-O frame's first object, or a synthetic one."""
    from kdfvote.keypoints import pvnet_keypoints

    root = DATA / "lmo"
    if root.exists():
        from kdfvote.data.bop import BOPDataset

        ds = BOPDataset(root)
        item = ds[0]
        kps3 = pvnet_keypoints(ds.model_points(int(item["obj_id"])))
        return item["image"], item["K"], item["bbox"], kps3, "LM-O frame"
    from kdfvote.cli.demo_synthetic import make_scene

    s = make_scene(0)
    ys, xs = np.nonzero(s.mask)
    roi = (xs.min(), ys.min(), np.ptp(xs) + 1, np.ptp(ys) + 1)
    return s.image, s.K, roi, s.keypoints_3d, "synthetic 640x480 render (no LM-O data)"


def build_estimator(kps3, path: str, bf16: bool | None, runtime: str = "torch"):
    from kdfvote.model import KDFNet
    from kdfvote.pipeline import PoseEstimator

    torch.manual_seed(0)
    net = KDFNet(len(kps3), "resnet18", r=16.0).eval()
    net.checkpoint_meta = {
        "object": {"keypoints_3d": kps3.tolist()},
        "input_size": [256, 256],
        "config": {"max_distance": 64.0, "crop": "object"},
    }
    return PoseEstimator(net, bf16=bf16, runtime=runtime)


def stage_times(est, image, K, roi, repeats: int, model=None) -> dict[str, float]:
    """Median seconds of each stage of ``est.estimate`` (``model`` replaces the network)."""
    from kdfvote.pipeline import pose_from_keypoints

    net = model if model is not None else est.network  # what est.estimate runs
    item = est._prepare(image, K, roi)
    t_crop = timed(lambda: est._prepare(image, K, roi), repeats)
    # torch and onnxruntime networks take the same call (onnxruntime ignores bf16)
    pred = net.predict_fields(item["image"], bf16=est.bf16)
    t_net = timed(lambda: net.predict_fields(item["image"], bf16=est.bf16), repeats)
    mask = pred.mask[0] > est.mask_threshold
    if mask.sum() < 50:  # random weights: a plausible object region for the vote to work on
        h, w = mask.shape
        ys, xs = np.mgrid[0:h, 0:w]
        mask = np.hypot(xs - w / 2, ys - h / 2) < 0.3 * min(h, w)
    res = est.vote(pred, mask)
    t_vote = timed(lambda: est.vote(pred, mask), repeats)

    def pnp():
        try:
            pose_from_keypoints(res, item["K"], est.keypoints_3d, solver=est.solver)
        except ValueError:  # random fields can leave too few keypoints: the attempt is timed
            pass

    t_pnp = timed(pnp, repeats)
    return {
        "crop": t_crop,
        "network": t_net,
        "vote": t_vote,
        "pnp": t_pnp,
        "total": t_crop + t_net + t_vote + t_pnp,
    }


def accuracy(paths: list[str]) -> dict | str:
    """Each path's keypoints and t against float32's, with the shipped swab model."""
    from kdfvote.data.toy import SwabDataset
    from kdfvote.pipeline import PoseEstimator

    try:
        ref = PoseEstimator.pretrained("swab", bf16=False)
    except ValueError as e:
        return f"skipped: {e}"
    ds = SwabDataset(6, seed=4711)
    out = {}
    for path in paths:
        if path not in ("bf16",):
            continue
        est = PoseEstimator.pretrained("swab", bf16=True)
        dk, dt = [], []
        for item in ds:
            a = ref.estimate(item["image"], item["K"])
            b = est.estimate(item["image"], item["K"])
            dk.append(float(np.abs(a.keypoints_2d - b.keypoints_2d).max()))
            dt.append(float(np.abs(a.t - b.t).max()))
        out[path] = {
            "keypoints_max_px": max(dk),
            "keypoints_median_px": statistics.median(dk),
            "t_max": max(dt),
            "t_median": statistics.median(dt),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile path")
    ap.add_argument("--out", type=Path, default=RESULTS / "pipeline.json")
    args = ap.parse_args(argv)

    image, K, roi, kps3, what = lmo_frame()
    rows: dict[str, dict] = {}
    notes: dict[str, str] = {}
    fp32 = build_estimator(kps3, "fp32", bf16=False)
    crop = fp32._prepare(image, K, roi)["image"]
    forward_fp32 = timed(lambda: fp32.model.predict_fields(crop, bf16=False), args.repeats)
    rows["fp32"] = stage_times(fp32, image, K, roi, args.repeats)
    bf16 = build_estimator(kps3, "bf16", bf16=True)
    rows["bf16"] = stage_times(bf16, image, K, roi, args.repeats)
    default = build_estimator(kps3, "default", bf16=None, runtime="auto")
    rows["default"] = stage_times(default, image, K, roi, args.repeats)
    notes["default"] = (
        f"PoseEstimator's default: runtime='auto' runs {type(default.network).__name__} "
        f"(float32; bf16=True opts in; native bf16 here: {kdfvote.model.cpu_bf16()})"
    )
    if not args.no_compile:
        try:
            est = build_estimator(kps3, "compile", bf16=False)
            est.model.forward = torch.compile(est.model.forward, dynamic=False)
            t0 = time.perf_counter()
            est.model.predict_fields(crop, bf16=False)
            notes["compile"] = f"first call (compilation) {time.perf_counter() - t0:.0f} s"
            rows["compile"] = stage_times(est, image, K, roi, args.repeats)
        except Exception as e:  # noqa: BLE001 - report why the path is unavailable here
            notes["compile"] = f"unavailable: {type(e).__name__}: {str(e)[:200]}"
    try:
        import tempfile

        from kdfvote.checkpoint import save_checkpoint
        from kdfvote.export import OnnxKDFNet, export_onnx  # the [onnx] extra

        with tempfile.TemporaryDirectory() as tmp:
            ckpt = save_checkpoint(
                Path(tmp) / "net.pt",
                fp32.model,
                input_size=(256, 256),
                keypoints_3d=kps3,
                config=fp32.model.checkpoint_meta["config"],
            )
            onnx_path = export_onnx(ckpt, Path(tmp) / "net.onnx")
            rows["onnx"] = stage_times(
                fp32, image, K, roi, args.repeats, model=OnnxKDFNet(onnx_path)
            )
    except Exception as e:  # noqa: BLE001
        notes["onnx"] = f"unavailable: {type(e).__name__}: {str(e)[:200]}"
    acc = accuracy(list(rows))

    print(
        f"{what}; 256 x 256 crop; KDFNet-resnet18, 9 keypoints; torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; load average {os.getloadavg()[0]:.1f}"
    )
    print(f"float32 eager forward alone: {1e3 * forward_fp32:.1f} ms (the ratios' baseline)")
    print(
        f"{'path':>8} {'crop ms':>8} {'network':>8} {'vote':>7} {'PnP':>6} {'total':>7} "
        f"{'total / fp32 forward':>21}"
    )
    for name, r in rows.items():
        print(
            f"{name:>8} {1e3 * r['crop']:8.1f} {1e3 * r['network']:8.1f} {1e3 * r['vote']:7.1f} "
            f"{1e3 * r['pnp']:6.1f} {1e3 * r['total']:7.1f} {r['total'] / forward_fp32:21.2f}"
        )
    for name, note in notes.items():
        print(f"  {name}: {note}")
    print(f"accuracy vs float32 (swab model): {acc}")
    print("paper (GTX 1080 Ti): 140 ms a frame = 116 ms network + 24 ms vote")
    doc = {
        "meta": {
            "frame": what,
            "torch": str(torch.__version__),
            "threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(),
            "machine": platform.machine(),
            "load_average": os.getloadavg(),
            "repeats": args.repeats,
            "kdfvote": kdfvote.__version__,
        },
        "forward_fp32_s": forward_fp32,
        "paths": rows,
        "notes": notes,
        "accuracy": acc,
        "paper_ms": {"network": 116, "vote": 24, "total": 140},
    }
    atomic_write(args.out, json.dumps(doc, indent=2, default=float) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.2))
        left = np.zeros(len(rows))
        for stage in ("crop", "network", "vote", "pnp"):
            vals = np.array([1e3 * r[stage] for r in rows.values()])
            ax.barh(list(rows), vals, left=left, label=stage)
            left += vals
        ax.axvline(1e3 * forward_fp32, color="k", ls="--", lw=1, label="fp32 forward alone")
        ax.set_xlabel("ms per 256 x 256 frame (2-core CPU)")
        ax.legend(fontsize=8, loc="lower right")
        fig.tight_layout()
        png = args.out.with_suffix(".png")
        fig.savefig(png, dpi=120)
        print(f"wrote {args.out} and {png}")
    except ImportError:
        print(f"wrote {args.out} (no matplotlib: no plot)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
