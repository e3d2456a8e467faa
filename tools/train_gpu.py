"""Maintainers: the one prepared script that trains the LM-O model on a machine with a GPU, for a
wall-clock budget, and writes compact weights out as it goes (issue 18).

The GPU machine has torch, NumPy and OpenCV but no network and no ``../shared``: the meshes and
the training photographs travel inside the checkout, in a folder git ignores, with the built core.

Here, once::

    python tools/train_gpu.py --stage .gpu        # copies the 8 meshes and the 140 photographs
    echo /.gpu/ >> .git/info/exclude

There (one command; carry ``.gpu`` and ``python/kdfvote/_core.abi3.so``)::

    PYTHONPATH=python python tools/train_gpu.py --data .gpu --minutes 8 --out $OUT

Then, here, from what came back::

    python tools/ship_lmo.py OUT/lmo-gpu.pt --continues python/kdfvote/pretrained/lmo.pt \
        --log OUT/metrics.jsonl --keypoint-scale HELD_OUT

The recipe is the CPU runs' (docs/training.md, "The shipped LM-O model"): the same meshes, camera,
ranges and photographs, from the shipped weights, with a larger batch (``--batch-size``, the peak
rate scaled by its square root) and as many loader workers as the cores allow. The number of
steps is set from the rate measured first (renders from the loader and the network's step on the
device, the slower of the two), so that the cosine schedule ends inside the budget. While it
trains, a thread turns each new checkpoint into compact weights under ``--out`` (``lmo-gpu.pt``,
float16, with ``metrics.jsonl`` and ``config.json``), so a run stopped at the machine's limit
still leaves its last milestone. ``--amodal`` trains the amodal head as well (``kdfvote train
--amodal``; from weights without it, the head starts from the segmentation). ``--device cpu
--minutes 0.5`` is the smoke test of the script.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
#: The photometric jitter of the recipe since run 5's step 5200 (docs/training.md): more blur,
#: noise and colour than the defaults, which the real LM-O crops answered at once. Since run 6
#: it runs at the camera's resolution (--sensor-resolution); since run 10 half the crops go
#: through a JPEG round trip, and the renders carry highlights (SPECULAR, --specular).
PHOTOMETRIC = (
    '{"brightness": 0.4, "contrast": 0.4, "saturation": 0.4, "hue": 0.05, "blur_prob": 0.8, '
    '"blur_sigma": [0.4, 2.0], "noise_std": [0, 12], "jpeg_prob": 0.5, "jpeg_quality": [40, 95]}'
)
SPECULAR = "0,0.6"
HOLD_OUT_EVERY = 8  # every eighth photograph (sorted by name) is held out for tests
CPU_BATCH, CPU_LR = 16, 1e-3  # the CPU runs' batch and peak rate


def stage(shared: Path, dest: Path) -> None:
    """Copy the eight LM-O meshes and the training photographs into ``dest`` (``models/``,
    ``backgrounds/``): every photograph but each eighth, which the tests hold out."""
    from kdfvote.data.backgrounds import IMAGE_SUFFIXES

    (dest / "models").mkdir(parents=True, exist_ok=True)
    (dest / "backgrounds").mkdir(parents=True, exist_ok=True)
    for i in LMO_IDS:
        shutil.copy2(shared / "lmo" / "models" / f"obj_{i:06d}.ply", dest / "models")
    photos = sorted(
        p for p in (shared / "backgrounds").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
    )
    kept = [p for k, p in enumerate(photos) if k % HOLD_OUT_EVERY != HOLD_OUT_EVERY - 1]
    for p in kept:
        shutil.copy2(p, dest / "backgrounds")
    print(f"staged {len(LMO_IDS)} meshes and {len(kept)} of {len(photos)} photographs in {dest}")


def train_args(data: Path, run_dir: Path, a: argparse.Namespace, lr: float) -> list:
    """The ``kdfvote train`` arguments of the recipe (without ``--steps``)."""
    meshes = [x for i in LMO_IDS for x in ("--mesh", str(data / "models" / f"obj_{i:06d}.ply"))]
    return [
        *meshes,
        *("--K", "572.4114,573.57043,325.2611,242.04899", "--size", "640x480"),
        *("--distance", "500,1300", "--inplane", "45", "--backgrounds", str(data / "backgrounds")),
        *("--input-size", "128", "--batch-size", str(a.batch_size)),
        *("--decoder", '{"coords": true}', "--photometric", PHOTOMETRIC, "--sensor-resolution"),
        *("--specular", SPECULAR),
        *("--pretrained", str(a.start), "--n", str(a.n), "--lr", f"{lr:g}"),
        *("--warmup", str(a.warmup), "--workers", str(a.workers), "--device", a.device),
        *("--seed", str(a.seed), "--log-every", "10", "--no-progress", "--out", str(run_dir)),
        *(("--amodal",) if a.amodal else ()),
    ]


def loader_rate(config, seconds: float) -> float:
    """Training samples per second from the loader, as :func:`kdfvote.training.train` builds it."""
    from torch.utils.data import DataLoader

    from kdfvote.training.dataset import KDFTrainingSet, make_source, worker_init

    ds = KDFTrainingSet.from_config(make_source(config), config)
    loader = DataLoader(
        ds,
        batch_size=config.batch_size,
        shuffle=True,
        num_workers=config.num_workers,
        worker_init_fn=worker_init if config.num_workers > 0 else None,
        persistent_workers=False,
    )
    n, t0 = 0, None
    for k, batch in enumerate(loader):
        if k == max(2, config.num_workers):  # every worker has started
            n, t0 = 0, time.perf_counter()
        elif t0 is not None:
            n += batch["image"].shape[0]
            if time.perf_counter() - t0 > seconds:
                break
    return n / max(time.perf_counter() - t0, 1e-9) if t0 else 0.0


def network_rate(config, repeats: int = 10) -> float:
    """Training images per second of the network's forward and backward alone on the device."""
    import torch

    from kdfvote.model import load_model

    device = torch.device(config.device)
    net = load_model(config.pretrained).to(device).train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-6)
    x = torch.rand(config.batch_size, 3, config.input_size, config.input_size, device=device)
    objects = torch.zeros(config.batch_size, dtype=torch.long, device=device)
    amp = dict(device_type=device.type, dtype=torch.float16, enabled=device.type == "cuda")

    def step() -> None:
        with torch.autocast(**amp):
            out = net(x, objects)
        (out["kdf"].float().mean() + out["mask"].float().mean()).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(repeats):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return repeats * config.batch_size / (time.perf_counter() - t0)


class Snapshots(threading.Thread):
    """Turns each new checkpoint of the run into compact weights (and copies the log) in ``out``."""

    def __init__(self, run_dir: Path, out: Path, trained: dict, every_s: float = 30.0):
        super().__init__(daemon=True)
        self.run_dir, self.out, self.trained, self.every_s = run_dir, out, trained, every_s
        self.done, self.seen, self.written = threading.Event(), 0.0, 0

    def run(self) -> None:
        while not self.done.wait(self.every_s):
            self.snapshot()

    def snapshot(self) -> None:
        from kdfvote._io import atomic_write
        from kdfvote.model import load_model
        from kdfvote.weights import save_weights

        ckpt = self.run_dir / "checkpoint.pt"
        if not ckpt.exists() or ckpt.stat().st_mtime <= self.seen:
            return
        self.seen = ckpt.stat().st_mtime
        model = load_model(ckpt)  # checkpoints are written whole, then renamed
        meta = dict(model.checkpoint_meta, trained=self.trained)  # what ship_lmo cannot see here
        save_weights(self.out / "lmo-gpu.pt", model, meta, int8=False)
        for name in ("metrics.jsonl", "config.json"):
            if (self.run_dir / name).exists():
                atomic_write(self.out / name, (self.run_dir / name).read_bytes())
        self.written = int(model.checkpoint_meta.get("step") or 0)
        print(f"snapshot at step {self.written}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stage", type=Path, help="copy the meshes and photographs here, then stop")
    p.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data")
    p.add_argument("--data", type=Path, help="a staged folder (models/, backgrounds/)")
    p.add_argument("--out", type=Path, default=Path(os.environ.get("OUT", "runs/gpu")))
    p.add_argument("--minutes", type=float, default=8.0, help="the training's wall-clock budget")
    p.add_argument("--start", type=Path, default=ROOT / "python/kdfvote/pretrained/lmo.pt")
    p.add_argument("--device", default="cuda")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2) - 2))
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--n", type=int, default=400_000, help="scenes per epoch")
    p.add_argument("--seed", type=int, default=6, help="scenes no CPU run has seen")
    p.add_argument(
        "--amodal", action="store_true", help="train the amodal head too (kdfvote train --amodal)"
    )
    p.add_argument("--run-dir", type=Path, default=Path("/tmp/kdfvote-gpu-run"))
    a = p.parse_args(argv)
    if a.stage:
        stage(a.shared, a.stage)
        return 0
    if a.data is None or not (a.data / "models").is_dir() or not (a.data / "backgrounds").is_dir():
        p.error("--data: expected a folder staged by --stage (models/ and backgrounds/)")
    if not (a.minutes > 0 and math.isfinite(a.minutes)):
        p.error(f"--minutes: expected a positive number, got {a.minutes}")
    import torch

    if a.device.startswith("cuda") and not torch.cuda.is_available():
        p.error(f"--device {a.device}: torch {torch.__version__} sees no CUDA device")
    from kdfvote.cli.train import add_arguments, config_from_args
    from kdfvote.training import train

    t_start = time.perf_counter()
    if a.run_dir.exists():
        shutil.rmtree(a.run_dir)  # a fresh run each call; its results are under --out
    a.out.mkdir(parents=True, exist_ok=True)
    lr = CPU_LR * math.sqrt(a.batch_size / CPU_BATCH)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = config_from_args(parser.parse_args(train_args(a.data, a.run_dir, a, lr)))
    config = dataclasses.replace(config, max_steps=1).validate()
    data_rate = loader_rate(config, seconds=15.0)
    net_rate = network_rate(config)
    rate = min(data_rate, net_rate)
    left_s = a.minutes * 60 - (time.perf_counter() - t_start) - 30  # start-up and the last save
    steps = max(1, int(0.9 * left_s * rate / a.batch_size))
    print(
        f"loader {data_rate:.0f} images/s ({a.workers} workers), network {net_rate:.0f} images/s "
        f"on {a.device}: {steps} steps of {a.batch_size} (peak lr {lr:.2g})",
        flush=True,
    )
    config = dataclasses.replace(
        config, max_steps=steps, checkpoint_every=max(10, steps // 10)
    ).validate()
    from kdfvote.data.backgrounds import PhotoBackgrounds

    trained = {"photographs": len(PhotoBackgrounds(a.data / "backgrounds")), "device": a.device}
    snaps = Snapshots(a.run_dir, a.out, trained)
    snaps.start()
    summary = train(config)
    snaps.done.set()
    snaps.join()
    snaps.snapshot()  # the final checkpoint
    facts = {
        "device": torch.cuda.get_device_name() if a.device.startswith("cuda") else a.device,
        "loader_images_per_s": data_rate,
        "network_images_per_s": net_rate,
        "batch_size": a.batch_size,
        "peak_lr": lr,
        "summary": summary.to_dict(),
        "wall_s": time.perf_counter() - t_start,
    }
    from kdfvote._io import atomic_write

    atomic_write(a.out / "summary.json", json.dumps(facts, indent=1).encode())
    print(json.dumps(facts, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
