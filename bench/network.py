"""Benchmark: the network for a CPU (EfficientNet-Lite0 + light decoder) against the resnet18
KDFNet, and what coarse fields cost the vote; issue 18's targets as ratios from one run.

In this process, on the same inputs:

- ``forward``: a 256 x 256 batch-1 eval forward of each network (float32, and bf16 autocast
  where the CPU has native bf16, ``kdfvote.model.cpu_bf16``); target: Lite0 <= 0.25 x resnet18.
- ``train``: one training step at 256 x 256, batch 8 (forward, soft-L1 + BCE, backward, AdamW)
  in each network's fastest precision; target: Lite0 >= 2 x the resnet18 KDFNet's images/s.
- ``frame``: the shipped swab model's whole frame, ``PoseEstimator.pretrained("swab").estimate``
  (image -> network -> vote over the predicted mask -> axis pose) on 8 held-out 256 x 256 toy
  scenes, with the default runtime (onnxruntime where installed) and with torch, against a plain
  torchvision resnet18 classifier forward at 256 x 256; target: <= 1.0 x and under 40 ms.
- ``stride``: exact fields of 9 keypoints sampled at stride 1, 2, 4 and 8, the log fields
  upsampled bilinearly as :class:`kdfvote.encoders.LightDecoder` does, voted over an object
  mask; the keypoint error they leave (px, median and max over scenes).

Median of ``--repeats`` timed runs after warm-up (the forwards: 3 x ``--repeats``, the networks
in turn within each). Prints a table; writes
bench/results/network.json and bench/results/network.png.

    python bench/network.py [--repeats 7] [--threads 2] [--scenes 20] [--swab NAME_OR_FILE]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

import kdfvote
from kdfvote import kdf
from kdfvote._io import atomic_write
from kdfvote.model import KDFNet, cpu_bf16

RESULTS = Path(__file__).resolve().parent / "results"


def median_time(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def precisions() -> list[bool]:
    return [False, True] if cpu_bf16() else [False]


def interleaved_medians(fns: dict, repeats: int, warmup: int = 2) -> dict:
    """The median time of each function, run in turn within every repeat: a change in the
    machine's load (another process, the CPU's clock) reaches every function alike, so their
    ratios hold better than with one function's repeats after another's."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def bench_forward(nets: dict, repeats: int) -> dict:
    x = torch.rand(1, 3, 256, 256).contiguous(memory_format=torch.channels_last)
    fns = {}
    for name, net in nets.items():
        for bf16 in precisions():

            def fwd(net=net, bf16=bf16):
                with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                    net(x)

            fns[f"{name} {'bf16' if bf16 else 'fp32'}"] = fwd
    return interleaved_medians(fns, 3 * repeats)


def bench_train(nets: dict, repeats: int, batch: int = 8) -> dict:
    x = torch.rand(batch, 3, 256, 256).contiguous(memory_format=torch.channels_last)
    mask = (torch.rand(batch, 256, 256) > 0.5).float()
    out = {}
    for name, net in nets.items():
        net.train()
        opt = torch.optim.AdamW(net.parameters(), 1e-4)
        target = torch.zeros(batch, net.num_keypoints, 256, 256)
        for bf16 in precisions():

            def step(net=net, opt=opt, target=target, bf16=bf16):
                with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                    o = net(x)
                loss = (o["kdf"].float() - target).abs().mean()
                loss = loss + F.binary_cross_entropy_with_logits(o["mask"].float()[:, 0], mask)
                opt.zero_grad()
                loss.backward()
                opt.step()

            t = median_time(step, max(3, repeats // 2), warmup=1)
            out[f"{name} {'bf16' if bf16 else 'fp32'}"] = batch / t
        net.eval()
    return out


def _estimator(model: str, runtime: str):
    """A shipped model by name, else a checkpoint or weights file."""
    from kdfvote.pipeline import PoseEstimator
    from kdfvote.weights import PRETRAINED

    if model in PRETRAINED:
        return PoseEstimator.pretrained(model, runtime=runtime)
    return PoseEstimator.from_checkpoint(model, runtime=runtime)


def bench_frame(repeats: int, model: str = "swab", scenes: int = 8) -> dict:
    """The shipped swab model's ``PoseEstimator.estimate`` on held-out toy scenes (the mean over
    the scenes of each scene's median time), with the default runtime (onnxruntime where it is
    installed) and with torch, against a plain torchvision resnet18 classifier forward."""
    import torchvision

    from kdfvote.data.toy import SwabDataset

    items = SwabDataset(scenes, seed=777, size=256).items(range(scenes))
    out = {}
    for runtime in ("auto", "torch"):
        est = _estimator(model, runtime)
        times = [
            median_time(lambda it=it: est.estimate(it["image"], it["K"]), repeats, warmup=1)
            for it in items
        ]
        ran = "torch" if est.network is est.model else "onnxruntime"
        out[f"frame ({runtime}: {ran})"] = statistics.mean(times)
        if runtime == "auto":
            out["frame"] = out[f"frame ({runtime}: {ran})"]
    clf = torchvision.models.resnet18(weights=None).eval()
    x = torch.rand(1, 3, 256, 256)

    def classify():
        with torch.no_grad():
            clf(x)

    out["resnet18 classifier"] = median_time(classify, repeats)
    return out


def bench_stride(scenes: int) -> dict:
    rng = np.random.default_rng(0)
    h = w = 128
    out: dict[int, list[float]] = {1: [], 2: [], 4: [], 8: []}
    r = kdf.radius_for_size(h, w)
    for _ in range(scenes):
        kp = rng.uniform(20, 108, (9, 2))
        yy, xx = np.mgrid[0:h, 0:w]
        mask = (xx - 64) ** 2 / 40**2 + (yy - 64) ** 2 / 30**2 < 1
        for s in out:
            # the field at the coarse pixels' centres, as a stride-s head sees them
            ys = (np.arange(h // s) + 0.5) * s - 0.5
            xs = (np.arange(w // s) + 0.5) * s - 0.5
            d = np.hypot(xs[None, None] - kp[:, :1, None], ys[None, :, None] - kp[:, 1:, None])
            t = torch.from_numpy(kdf.encode(d.astype(np.float32), r))[None]
            if s > 1:
                t = F.interpolate(t, scale_factor=float(s), mode="bilinear")
            field = kdf.decode(t[0].numpy(), r)
            res = kdfvote.vote(field, mask, max_distance=64.0)
            out[s].append(float(np.linalg.norm(res.keypoints - kp, axis=1).max()))
    return {s: {"median": statistics.median(v), "max": max(v)} for s, v in out.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument(
        "--swab", default="swab", help="the whole frame's swab model: a shipped name or a file"
    )
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    nets = {
        "lite0": KDFNet(9, "efficientnet-lite0").to(memory_format=torch.channels_last).eval(),
        "resnet18": KDFNet(9, "resnet18").to(memory_format=torch.channels_last).eval(),
    }
    fwd = bench_forward(nets, args.repeats)
    train = bench_train(nets, args.repeats)
    frame = bench_frame(args.repeats, args.swab)
    swab_arch = _estimator(args.swab, "torch").model.backbone_name
    stride = bench_stride(args.scenes)
    best = {n: max(v for k, v in train.items() if k.startswith(n)) for n in nets}
    fbest = {n: min(v for k, v in fwd.items() if k.startswith(n)) for n in nets}
    ratios = {
        "forward lite0 / resnet18 (<= 0.25)": fbest["lite0"] / fbest["resnet18"],
        "train images/s lite0 / resnet18 (>= 2)": best["lite0"] / best["resnet18"],
        "frame / resnet18 classifier (<= 1.0)": frame["frame"] / frame["resnet18 classifier"],
    }
    print(f"{'forward 256x256, batch 1':40s}")
    for k, v in fwd.items():
        print(f"  {k:38s} {v * 1e3:8.1f} ms")
    print("train step 256x256, batch 8")
    for k, v in train.items():
        print(f"  {k:38s} {v:8.2f} images/s")
    print(f"whole frame (swab model {args.swab}: {swab_arch})")
    for k, v in frame.items():
        if k != "frame":  # the default runtime's, printed under its name
            print(f"  {k:38s} {v * 1e3:8.1f} ms")
    print("vote on fields at stride s, upsampled (max keypoint error per scene, px)")
    for s, v in stride.items():
        print(f"  stride {s}: median {v['median']:.3f}  max {v['max']:.3f}")
    for k, v in ratios.items():
        print(f"  {k:44s} {v:6.3f}")
    RESULTS.mkdir(exist_ok=True)
    record = {
        "machine": platform.processor() or platform.machine(),
        "threads": args.threads,
        "bf16": cpu_bf16(),
        "torch": torch.__version__,
        "forward_s": fwd,
        "train_images_per_s": train,
        "frame_s": frame,
        "frame_model": swab_arch,
        "stride_error_px": {str(k): v for k, v in stride.items()},
        "ratios": ratios,
    }
    atomic_write(RESULTS / "network.json", json.dumps(record, indent=2).encode())
    _plot(record, RESULTS / "network.png")
    return 0


def _plot(record: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    f = record["forward_s"]
    ax[0].barh(list(f), [v * 1e3 for v in f.values()], color="tab:blue")
    ax[0].set_xlabel("ms")
    ax[0].set_title("forward 256x256, batch 1")
    t = record["train_images_per_s"]
    ax[1].barh(list(t), list(t.values()), color="tab:green")
    ax[1].set_xlabel("images / s")
    ax[1].set_title("training step 256x256, batch 8")
    s = record["stride_error_px"]
    ax[2].plot([int(k) for k in s], [v["median"] for v in s.values()], "o-", label="median")
    ax[2].plot([int(k) for k in s], [v["max"] for v in s.values()], "s--", label="max")
    ax[2].set_xlabel("output stride")
    ax[2].set_ylabel("keypoint error, px")
    ax[2].set_title("vote on upsampled coarse fields")
    ax[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
