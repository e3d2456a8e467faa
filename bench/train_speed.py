"""Benchmark: KDF network training throughput (images/s) on this machine.

For each input size it times, in this process and on the same batch:

- ``kdfnet``: one full training step of ``kdfvote.model.KDFNet`` (forward, distance-limited
  soft-L1 + mask BCE, backward, AdamW step), the step ``kdfvote.train.train`` runs;
- ``classifier``: the same step for a plain torchvision ResNet classifier of the same backbone
  (cross-entropy on 1000 classes), the baseline: the ratio shows what the decoder costs;
- ``data``: ``KDFTrainingSet`` items/s in one process (toy render + random crop + photometric
  augmentation + field + encoding), to size ``--workers``.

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
from kdfvote.train import KDFTrainingSet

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
        ds = KDFTrainingSet(SwabDataset(args.batch_size, seed=0, size=size), input_size=size,
                            r=r, seed=0)
        t0 = time.perf_counter()
        items = [ds[i] for i in range(args.batch_size)]
        data_per_s = args.batch_size / (time.perf_counter() - t0)
        x = torch.stack([it["image"] for it in items]).to(device)
        x = x.contiguous(memory_format=torch.channels_last)  # as kdfvote.train does
        target = torch.stack([it["kdf"] for it in items]).to(device)
        mask = torch.stack([it["mask"] for it in items]).to(device)
        labels = torch.zeros(args.batch_size, dtype=torch.long, device=device)

        net = KDFNet(args.keypoints, args.backbone, r=r).to(device).train()
        net = net.to(memory_format=torch.channels_last)
        opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
        scaler = torch.amp.GradScaler("cuda") if use_amp else None

        def kdf_step():
            with torch.autocast(device.type, dtype=torch.float16, enabled=use_amp):
                out = net(x)
            loss = losses.distance_limited_kdf_loss(out["kdf"].float(), target, r=r) \
                + losses.mask_loss(out["mask"].float(), mask)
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
        t_cls = time_steps(cls_step, args.warmup, args.steps, sync)
        rows.append({
            "size": size,
            "batch_size": args.batch_size,
            "kdfnet_images_per_s": args.batch_size / t_kdf,
            "kdfnet_step_s": t_kdf,
            "classifier_images_per_s": args.batch_size / t_cls,
            "classifier_step_s": t_cls,
            "kdfnet_vs_classifier": t_kdf / t_cls,
            "data_items_per_s_one_process": data_per_s,
        })

    head = (f"{'size':>9} {'batch':>5} {'KDFNet img/s':>13} {'step s':>7} "
            f"{'classifier img/s':>17} {'KDFNet/cls time':>16} {'data items/s':>13}")
    print(f"{args.backbone}, {device}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    print(head)
    for row in rows:
        print(f"{row['size']:>4}x{row['size']:<4} {row['batch_size']:>5} "
              f"{row['kdfnet_images_per_s']:>13.2f} {row['kdfnet_step_s']:>7.2f} "
              f"{row['classifier_images_per_s']:>17.2f} {row['kdfnet_vs_classifier']:>16.2f} "
              f"{row['data_items_per_s_one_process']:>13.1f}")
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
    atomic_write(args.out, json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
