"""Benchmark: the GPU path (issue 12, part 6), one prepared script for a machine with a GPU.

1. The torch vote on CUDA tensors against the CPU core: the same fields, seed and settings,
   keypoints and scores compared, both timed.
2. The network's forward on the GPU: KDFNet-resnet18 (9 keypoints, 256 x 256, random weights)
   in float32, fp16 and bf16 autocast, batch 1 and 8, timed; and on the shipped swab model (the
   trained one) fp16 / bf16 fields and voted keypoints against float32's.

    python bench/gpu.py [--out results/gpu.json] [--repeats 20]
    python bench/gpu.py --device cpu --repeats 2   # a smoke test of the script itself

Writes the results (with the card's name) as JSON next to a printed table. Nothing is downloaded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

import kdfvote
from kdfvote._io import atomic_write
from kdfvote.data.scenes import blob, corrupt, exact_field

RESULTS = Path(__file__).resolve().parent / "results"


def timed(fn, repeats: int, device: torch.device) -> float:
    """The fastest of ``repeats`` calls after a warm-up, synchronised on a GPU."""

    def run():
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - t0

    run()
    return min(run() for _ in range(repeats))


def vote_on_device(device: torch.device, repeats: int) -> dict:
    """The torch backend on ``device`` against the native core on the CPU, same inputs."""
    rng = np.random.default_rng(0)
    kps = rng.uniform(-0.2 * 256, 1.2 * 256, (16, 2))
    kdf = corrupt(exact_field(kps, 256, 256), rng)
    mask = blob(256, 256, rng, n=8)
    kw = dict(n_voters=4096, n_triplets=1024, seed=0)
    cpu = kdfvote.vote(kdf, mask, **kw)
    tk, tm = torch.from_numpy(kdf).to(device), torch.from_numpy(mask).to(device)
    dev = kdfvote.vote(tk, tm, backend="torch", **kw)
    err = np.linalg.norm(np.asarray(dev.keypoints) - np.asarray(cpu.keypoints), axis=-1)
    return {
        "keypoints_max_diff_px": float(err.max()),
        "scores_equal": float(np.mean(np.asarray(dev.scores) == np.asarray(cpu.scores))),
        "native_cpu_ms": 1e3 * timed(lambda: kdfvote.vote(kdf, mask, **kw), repeats, device),
        "torch_device_ms": 1e3
        * timed(lambda: kdfvote.vote(tk, tm, backend="torch", **kw), repeats, device),
    }


def forward_times(device: torch.device, repeats: int) -> dict:
    """Forward passes of a KDFNet-resnet18 (random weights: only the arithmetic is timed)."""
    from kdfvote.model import KDFNet

    torch.manual_seed(0)
    net = KDFNet(9, "resnet18").to(device).eval()
    out = {}
    for batch in (1, 8):
        x = torch.rand(batch, 3, 256, 256, device=device).contiguous(
            memory_format=torch.channels_last
        )
        for name, dtype in (("fp32", None), ("fp16", torch.float16), ("bf16", torch.bfloat16)):
            if dtype is torch.float16 and device.type == "cpu":
                continue  # no fast fp16 convolution on the CPU (docs/speed.md)

            def fwd(dtype=dtype, x=x):
                with (
                    torch.no_grad(),
                    torch.autocast(device.type, dtype=dtype or torch.float32, enabled=bool(dtype)),
                ):
                    net(x)

            out[f"{name}_batch{batch}_ms"] = 1e3 * timed(fwd, repeats, device)
    return out


def trained_accuracy(device: torch.device, n_scenes: int) -> dict | str:
    """The shipped swab model's fields and voted keypoints in fp16 / bf16 against float32."""
    from kdfvote.data.toy import SwabDataset
    from kdfvote.model import Prediction
    from kdfvote.pipeline import PoseEstimator

    try:
        est = PoseEstimator.pretrained("swab", runtime="torch")
    except ValueError as e:
        return f"skipped: {e}"
    net = est.model.to(device).eval()
    rows: dict[str, list[tuple[float, float]]] = {}
    for item in SwabDataset(n_scenes, seed=4242):
        img = est._prepare(item["image"], item["K"], None)["image"]
        x = torch.from_numpy(img).permute(2, 0, 1)[None].float().div(255).to(device)
        fields = {}
        for name, dtype in (("fp32", None), ("fp16", torch.float16), ("bf16", torch.bfloat16)):
            if dtype is torch.float16 and device.type == "cpu":
                continue
            with (
                torch.no_grad(),
                torch.autocast(device.type, dtype=dtype or torch.float32, enabled=bool(dtype)),
            ):
                out = net(x)
            t = out["kdf"].float()
            fields[name] = Prediction(
                kdfvote.kdf.decode(t, net.r)[0].cpu().numpy()[None],
                torch.sigmoid(out["mask"].float())[:, 0].cpu().numpy(),
                t.cpu().numpy(),
            )
        ref = fields.pop("fp32")
        mask = ref.mask[0] > est.mask_threshold
        k_ref = np.asarray(est.vote(ref, mask).keypoints)
        for name, pred in fields.items():
            dt = float(np.abs(pred.t[0][:, mask] - ref.t[0][:, mask]).max())
            dk = float(np.abs(np.asarray(est.vote(pred, mask).keypoints) - k_ref).max())
            rows.setdefault(name, []).append((dt, dk))
    return {
        name: {
            "t_max": max(r[0] for r in v),
            "keypoints_median_px": float(np.median([r[1] for r in v])),
            "keypoints_max_px": max(r[1] for r in v),
        }
        for name, v in rows.items()
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda", help="cuda (default) or cpu (a smoke test)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--scenes", type=int, default=16, help="swab scenes for the accuracy check")
    ap.add_argument("--out", type=Path, default=RESULTS / "gpu.json")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.scenes < 1:
        ap.error("--repeats and --scenes: expected integers >= 1")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: no CUDA device here (use --device cpu for a smoke test)")
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor()
    doc = {
        "meta": {
            "device": str(device),
            "card": card,
            "torch": str(torch.__version__),
            "kdfvote": kdfvote.__version__,
            "cpu_threads": os.cpu_count(),
        },
        "vote": vote_on_device(device, args.repeats),
        "forward": forward_times(device, args.repeats),
        "trained_accuracy": trained_accuracy(device, args.scenes),
    }
    print(f"device: {device} ({card}), torch {torch.__version__}")
    for part in ("vote", "forward"):
        for k, v in doc[part].items():
            print(f"  {part:<8} {k:<26} {v:10.3f}")
    print(f"  trained model, fp16/bf16 against float32: {doc['trained_accuracy']}")
    atomic_write(args.out, json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
