"""Benchmark: KDF network training throughput (images/s) on this machine.

For each input size it times, in this process and on the same batch:

- ``kdfnet``: one full training step of ``kdfvote.model.KDFNet`` (forward, distance-limited
  soft-L1 + mask BCE, backward, AdamW step), the step ``kdfvote.training.train`` runs;
- ``classifier``: the same step for a plain torchvision ResNet classifier of the same backbone
  (cross-entropy on 1000 classes), the baseline: the ratio shows what the decoder costs;
- ``data``: ``KDFTrainingSet`` items/s in one process (toy render + random crop + photometric
  augmentation + field + encoding), to size ``--workers``.

Each network step is timed twice on the CPU, side by side: float32 and bf16 autocast (what
``kdfvote train`` uses where the CPU has native bf16, ``kdfvote.model.cpu_bf16``; the loss and
the 1x1 output head stay float32), and so is the batch-1 inference forward (``predict_fields``).

``--quality-steps N`` also trains two copies of one network from the same initialisation on the
same batches for N steps, float32 and bf16, and reports both training losses and the loss on a
held-out batch: bf16 vs fp32 at an equal number of steps.

Median of ``--steps`` timed steps after ``--warmup`` untimed ones. Prints a table; writes
bench/results/train_speed.json.

    python bench/train_speed.py [--sizes 256 128] [--batch-size 8] [--backbone resnet18]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch

import kdfvote
from kdfvote import kdf, losses
from kdfvote._io import atomic_write
from kdfvote.model import KDFNet
from kdfvote.training import KDFTrainingSet

RESULTS = Path(__file__).resolve().parent / "results"


def time_steps(step, warmup: int, steps: int, sync) -> float:
    for _ in range(warmup):
        step()
    times = []
    for _ in range(steps):
        sync()
        t0 = time.perf_counter()
        step()
        sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 128])
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--backbone", default="resnet18")
    ap.add_argument("--keypoints", type=int, default=4)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=RESULTS / "train_speed.json")
    ap.add_argument(
        "--quality-steps",
        type=int,
        default=0,
        help="also train fp32 and bf16 copies this many steps and compare losses",
    )
    ap.add_argument("--quality-size", type=int, default=96)
    args = ap.parse_args(argv)

    import torchvision

    from kdfvote.data.toy import SwabDataset

    device = torch.device(args.device)
    use_amp = device.type == "cuda"

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    rows = []
    for size in args.sizes:
        torch.manual_seed(0)
        r = kdf.radius_for_size(size, size)
        ds = KDFTrainingSet(
            SwabDataset(args.batch_size, seed=0, size=size), input_size=size, r=r, seed=0
        )
        t0 = time.perf_counter()
        items = [ds[i] for i in range(args.batch_size)]
        data_per_s = args.batch_size / (time.perf_counter() - t0)
        x = torch.stack([it["image"] for it in items]).to(device)
        x = x.contiguous(memory_format=torch.channels_last)  # as kdfvote.training does
        target = torch.stack([it["kdf"] for it in items]).to(device)
        mask = torch.stack([it["mask"] for it in items]).to(device)
        labels = torch.zeros(args.batch_size, dtype=torch.long, device=device)

        net = KDFNet(args.keypoints, args.backbone, r=r).to(device).train()
        net = net.to(memory_format=torch.channels_last)
        opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
        scaler = torch.amp.GradScaler("cuda") if use_amp else None

        bf16 = {"on": False}

        def kdf_step():
            dtype = torch.bfloat16 if bf16["on"] else torch.float16
            with torch.autocast(device.type, dtype=dtype, enabled=use_amp or bf16["on"]):
                out = net(x)
            loss = losses.distance_limited_kdf_loss(
                out["kdf"].float(), target, r=r
            ) + losses.mask_loss(out["mask"].float(), mask)
            opt.zero_grad(set_to_none=True)
            if scaler is None:
                loss.backward()
                opt.step()
            else:
                scaler.scale(loss).backward()
                scaler.step(opt)
                scaler.update()

        cls = getattr(torchvision.models, args.backbone)(weights=None).to(device).train()
        cls = cls.to(memory_format=torch.channels_last)
        opt_c = torch.optim.AdamW(cls.parameters(), lr=1e-4)
        mean = torch.tensor([0.485, 0.456, 0.406], device=device).view(1, 3, 1, 1)
        std = torch.tensor([0.229, 0.224, 0.225], device=device).view(1, 3, 1, 1)

        def cls_step():
            with torch.autocast(device.type, dtype=torch.float16, enabled=use_amp):
                loss = torch.nn.functional.cross_entropy(cls((x - mean) / std), labels)
            opt_c.zero_grad(set_to_none=True)
            loss.backward()
            opt_c.step()

        t_kdf = time_steps(kdf_step, args.warmup, args.steps, sync)
        t_bf16 = float("nan")
        infer = {"fp32": float("nan"), "bf16": float("nan")}
        if device.type == "cpu":
            bf16["on"] = True
            t_bf16 = time_steps(kdf_step, args.warmup, args.steps, sync)
            bf16["on"] = False
            img = (x[0].permute(1, 2, 0).cpu().numpy() * 255).astype("uint8")
            for name, flag in (("fp32", False), ("bf16", True)):
                infer[name] = time_steps(
                    lambda f=flag: net.predict_fields(img, bf16=f), args.warmup, args.steps, sync
                )
        t_cls = time_steps(cls_step, args.warmup, args.steps, sync)
        rows.append(
            {
                "size": size,
                "batch_size": args.batch_size,
                "kdfnet_images_per_s": args.batch_size / t_kdf,
                "kdfnet_step_s": t_kdf,
                "kdfnet_bf16_images_per_s": args.batch_size / t_bf16,
                "bf16_speedup": t_kdf / t_bf16,
                "inference_fp32_ms": 1e3 * infer["fp32"],
                "inference_bf16_ms": 1e3 * infer["bf16"],
                "classifier_images_per_s": args.batch_size / t_cls,
                "classifier_step_s": t_cls,
                "kdfnet_vs_classifier": t_kdf / t_cls,
                "data_items_per_s_one_process": data_per_s,
            }
        )

    head = (
        f"{'size':>9} {'batch':>5} {'fp32 img/s':>11} {'bf16 img/s':>11} {'bf16 x':>7} "
        f"{'infer fp32 ms':>14} {'infer bf16 ms':>14} "
        f"{'classifier img/s':>17} {'KDFNet/cls time':>16} {'data items/s':>13}"
    )
    print(
        f"{args.backbone}, {device}, torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    print(head)
    for row in rows:
        print(
            f"{row['size']:>4}x{row['size']:<4} {row['batch_size']:>5} "
            f"{row['kdfnet_images_per_s']:>11.2f} {row['kdfnet_bf16_images_per_s']:>11.2f} "
            f"{row['bf16_speedup']:>7.2f} {row['inference_fp32_ms']:>14.1f} "
            f"{row['inference_bf16_ms']:>14.1f} "
            f"{row['classifier_images_per_s']:>17.2f} {row['kdfnet_vs_classifier']:>16.2f} "
            f"{row['data_items_per_s_one_process']:>13.1f}"
        )
    quality = None
    if args.quality_steps > 0:
        quality = equal_steps(
            args.backbone, args.keypoints, args.quality_size, args.batch_size, args.quality_steps
        )
        print(
            f"bf16 vs fp32 after {args.quality_steps} equal steps ({args.quality_size} px, batch "
            f"{args.batch_size}): train loss fp32 {quality['fp32']['train_loss']:.4f} / bf16 "
            f"{quality['bf16']['train_loss']:.4f}; held-out KDF loss fp32 "
            f"{quality['fp32']['heldout_kdf_loss']:.4f} / bf16 "
            f"{quality['bf16']['heldout_kdf_loss']:.4f}"
        )
    meta = {
        "backbone": args.backbone,
        "keypoints": args.keypoints,
        "device": str(device),
        "amp": use_amp,
        "torch": str(torch.__version__),
        "kdfvote": str(kdfvote.__version__),
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "steps": args.steps,
        "warmup": args.warmup,
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
    }
    doc = {"meta": meta, "results": rows, "bf16_vs_fp32_equal_steps": quality}
    atomic_write(args.out, json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


def equal_steps(backbone: str, keypoints: int, size: int, batch: int, steps: int) -> dict:
    """Train fp32 and bf16 copies of one network on identical batches; compare the losses."""
    from kdfvote.data.toy import SwabDataset

    r = 16.0
    src = SwabDataset(batch * (steps + 1), seed=5, size=2 * size)
    ds = KDFTrainingSet(src, input_size=size, r=r, seed=0, crop="window")
    held = [ds[len(ds) - 1 - i] for i in range(batch)]
    hx = torch.stack([it["image"] for it in held]).contiguous(memory_format=torch.channels_last)
    ht, hm = torch.stack([it["kdf"] for it in held]), torch.stack([it["mask"] for it in held])
    torch.manual_seed(0)
    init = KDFNet(keypoints, backbone, r=r).state_dict()
    out = {}
    for name, on in (("fp32", False), ("bf16", True)):
        torch.manual_seed(1)
        net = KDFNet(keypoints, backbone, r=r).to(memory_format=torch.channels_last).train()
        net.load_state_dict(init)
        opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
        last = []
        for s in range(steps):
            items = [ds[s * batch + i] for i in range(batch)]
            x = torch.stack([it["image"] for it in items]).contiguous(
                memory_format=torch.channels_last
            )
            t = torch.stack([it["kdf"] for it in items])
            m = torch.stack([it["mask"] for it in items])
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=on):
                o = net(x)
            loss = losses.distance_limited_kdf_loss(o["kdf"].float(), t, r=r) + losses.mask_loss(
                o["mask"].float(), m
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            last.append(float(loss.detach()))
        net.eval()
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=on):
            o = net(hx)
        held_kdf = float(losses.distance_limited_kdf_loss(o["kdf"].float(), ht, r=r))
        out[name] = {
            "train_loss": sum(last[-10:]) / len(last[-10:]),
            "heldout_kdf_loss": held_kdf,
            "heldout_mask_loss": float(losses.mask_loss(o["mask"].float(), hm)),
        }
    return out


if __name__ == "__main__":
    raise SystemExit(main())
