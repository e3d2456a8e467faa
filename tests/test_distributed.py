"""DistributedDataParallel training under torchrun: 2 gloo processes on the CPU, tiny sizes.

The 2-rank run's first-step gradients must equal a single-process step on the concatenated batch
(the ranks' slices of one global batch, BatchNorm statistics synchronised), rank 0 alone must log
and checkpoint, and a single process must resume the run and continue it as the uninterrupted
single-process run would have.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import REPO, require

torch = require("torch")
require("torchvision")
require("tqdm")

import kdfvote.training as T  # noqa: E402
import kdfvote.training.loop as L  # noqa: E402
from kdfvote.training.dataset import EpochBatches  # noqa: E402

SOURCE = '''
import numpy as np


class Tiny:
    """8 items: a 40x48 image with a bright ellipse (the object) and 3 keypoints on it."""

    name = "tiny"
    keypoints_3d = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])

    def __len__(self):
        return 8

    def __getitem__(self, i):
        if not 0 <= i < 8:
            raise IndexError(i)
        rng = np.random.default_rng(100 + i)
        cx, cy = rng.uniform(18, 30), rng.uniform(15, 25)
        ys, xs = np.mgrid[:40, :48]
        mask = ((xs - cx) / 9) ** 2 + ((ys - cy) / 6) ** 2 <= 1
        image = rng.integers(0, 60, size=(40, 48, 3), dtype=np.uint8)
        image[mask] = (200, 120, 40)
        kp = np.array([[cx, cy], [cx + 6, cy + 2], [cx - 4, cy - 3]])
        return {"image": image, "mask": mask, "keypoints_2d": kp}
'''

SCRIPT = (
    SOURCE
    + """
import json, os, sys
import torch
import kdfvote.training as T
import kdfvote.training.loop as L

cfg = T.TrainConfig(**json.loads(sys.argv[1]))
saves = []
_save = L.save_checkpoint
def counting_save(*a, **k):
    saves.append(k.get("step"))
    return _save(*a, **k)
L.save_checkpoint = counting_save

def hook(step, model):
    if step == 0 and torch.distributed.get_rank() == 0:
        torch.save({k: p.grad.detach().clone() for k, p in model.named_parameters()},
                   sys.argv[2])

summary = T.train(cfg, source=Tiny(), on_backward=hook)
rank = int(os.environ["RANK"])
with open(os.path.join(sys.argv[3], f"rank{rank}.json"), "w") as f:
    json.dump({"saves": saves, "world_size": summary.world_size, "steps": summary.steps}, f)
"""
)


def _tiny():
    ns: dict = {}
    exec(SOURCE, ns)  # the same source the torchrun script trains on
    return ns["Tiny"]()


def _config(out_dir, **kw) -> dict:
    # a constant learning rate: the schedule does not depend on max_steps, so a 2-step run
    # resumed to 4 steps is the 4-step run; max_distance 8 px: the ranks' slices count different
    # numbers of pixels, so the distance-limited loss must be normalised over the whole batch
    base = dict(
        out_dir=str(out_dir),
        input_size=32,
        batch_size=4,
        max_steps=2,
        lr=1e-3,
        warmup_steps=0,
        min_lr_ratio=1.0,
        num_workers=0,
        log_every=1,
        checkpoint_every=0,
        progress=False,
        seed=5,
        device="cpu",
        amp=False,
        max_distance=8.0,
        num_threads=1,
    )
    base.update(kw)
    return base


def _rows(path) -> list[dict]:
    return [json.loads(line) for line in open(path) if line.strip()]


def test_two_rank_gloo_run_equals_one_process_and_resumes_in_one(tmp_path):
    # reference: one process, 4 steps, global batch 4; its first step's gradients
    ref_grads = {}

    def keep(step, model):
        if step == 0:
            ref_grads.update({k: p.grad.detach().clone() for k, p in model.named_parameters()})

    ref = T.train(
        T.TrainConfig(**_config(tmp_path / "ref", max_steps=4)), source=_tiny(), on_backward=keep
    )
    assert ref.world_size == 1 and len(ref.history) == 4

    # 2 ranks under torchrun (gloo on the CPU), 2 steps, checkpoint once at the end
    script = tmp_path / "ddp.py"
    script.write_text(textwrap.dedent(SCRIPT))
    run_dir = tmp_path / "ddp"
    grads_file = tmp_path / "grads.pt"
    env = {**os.environ, "PYTHONPATH": str(REPO / "python"), "OMP_NUM_THREADS": "1"}
    env.pop("WORLD_SIZE", None)
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        str(script),
        json.dumps(_config(run_dir)),
        str(grads_file),
        str(tmp_path),
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    ddp_grads = torch.load(grads_file, weights_only=True)
    assert ddp_grads.keys() == ref_grads.keys()
    # float32 round-off through a ResNet: 1e-5 of the whole gradient's norm, 2e-3 of each
    # tensor's largest value (a per-rank normalisation or per-rank BatchNorm is off by percents)
    diff = torch.cat([(ddp_grads[k] - g).flatten() for k, g in ref_grads.items()])
    ref_all = torch.cat([g.flatten() for g in ref_grads.values()])
    rel = float(diff.norm() / ref_all.norm())
    assert rel < 1e-5, f"relative L2 difference of the gradients {rel:.3g}"
    for name, g in ref_grads.items():
        scale = float(g.abs().max()) + 1e-12
        err = float((ddp_grads[name] - g).abs().max())
        assert err <= 2e-3 * scale, f"{name}: max |diff| {err:.3g} vs max |g| {scale:.3g}"

    r0 = json.loads((tmp_path / "rank0.json").read_text())
    r1 = json.loads((tmp_path / "rank1.json").read_text())
    assert r0 == {"saves": [2], "world_size": 2, "steps": 2}  # rank 0 checkpoints once
    assert r1["saves"] == [] and r1["world_size"] == 2
    rows = _rows(run_dir / "metrics.jsonl")
    assert [r["step"] for r in rows] == [1, 2]  # rank 0 alone logs: no duplicated rows
    assert all(r["world_size"] == 2 and r["images_per_s"] > 0 for r in rows)
    assert sorted(p.name for p in run_dir.iterdir()) == [
        "checkpoint.pt",
        "config.json",
        "metrics.jsonl",
    ]

    # resume in one process (world size 1) up to step 4: the uninterrupted run's losses
    cfg = _config(run_dir, max_steps=4, resume=str(run_dir / "checkpoint.pt"))
    res = T.train(T.TrainConfig(**cfg), source=_tiny())
    assert res.steps == 4 and res.world_size == 1
    rows = _rows(run_dir / "metrics.jsonl")
    assert [r["world_size"] for r in rows] == [2, 2, 1, 1]
    got = np.array([r["loss"] for r in rows])
    want = np.array([r["loss"] for r in ref.history])
    np.testing.assert_allclose(got, want, rtol=1e-3)


def test_batch_must_split_evenly_over_ranks(monkeypatch, tmp_path):
    # a world of 3 cannot split a global batch of 4: a clear error before any process group
    monkeypatch.setenv("WORLD_SIZE", "3")
    monkeypatch.setattr(L, "setup_distributed", lambda device: (0, 3, device, False))
    with pytest.raises(ValueError, match="batch_size: 4 must be a multiple of the world size 3"):
        T.train(T.TrainConfig(**_config(tmp_path / "x")), source=_tiny())


def test_rank_slices_concatenate_to_the_global_batch():
    one = list(EpochBatches(10, 4, seed=1, epoch=2))
    parts = [list(EpochBatches(10, 4, seed=1, epoch=2, rank=r, world_size=2)) for r in (0, 1)]
    assert len(one) == 2
    for b, batch in enumerate(one):
        assert parts[0][b] + parts[1][b] == batch
