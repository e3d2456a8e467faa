"""kdfvote.training: the training set, the schedule, the loop, checkpoints and exact resume, the CLI
hooks, and the Rust vote inside forked DataLoader workers."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import require, require_data

torch = require("torch")
require("torchvision")
require("cv2")
require("tqdm")

import kdfvote.cli.train as C  # noqa: E402
import kdfvote.training as T  # noqa: E402
import kdfvote.training.loop as L  # noqa: E402
from kdfvote import kdf  # noqa: E402
from kdfvote.model import KDFNet  # noqa: E402


class TinySource:
    """n items of an 80x96 image with a bright ellipse (the object) and 3 keypoints on it."""

    name = "tiny"
    keypoints_3d = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])

    def __init__(self, n: int = 8, h: int = 80, w: int = 96) -> None:
        self.n, self.h, self.w = n, h, w

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.n:
            raise IndexError(i)
        rng = np.random.default_rng(100 + i)
        cx, cy = rng.uniform(35, 60), rng.uniform(30, 50)
        ys, xs = np.mgrid[: self.h, : self.w]
        mask = ((xs - cx) / 18) ** 2 + ((ys - cy) / 12) ** 2 <= 1
        image = rng.integers(0, 60, size=(self.h, self.w, 3), dtype=np.uint8)
        image[mask] = (200, 120, 40)
        kp = np.array([[cx, cy], [cx + 12, cy + 3], [cx - 8, cy - 6]])
        K = np.array([[100.0, 0, self.w / 2], [0, 100.0, self.h / 2], [0, 0, 1]])
        return {"image": image, "mask": mask, "keypoints_2d": kp, "K": K}


def _config(tmp_path, name: str, **kw) -> T.TrainConfig:
    base = dict(
        out_dir=str(tmp_path / name),
        input_size=64,
        batch_size=2,
        max_steps=6,
        lr=1e-3,
        warmup_steps=2,
        num_workers=0,
        log_every=1,
        checkpoint_every=0,
        progress=False,
        seed=3,
        device="cpu",
    )
    base.update(kw)
    return T.TrainConfig(**base)


class TestTrainingSet:
    def test_tensors(self):
        ds = T.KDFTrainingSet(TinySource(), input_size=64, seed=1)
        item = ds[0]
        assert item["image"].shape == (3, 64, 64) and item["image"].dtype == torch.float32
        assert 0.0 <= float(item["image"].min()) and float(item["image"].max()) <= 1.0
        assert item["kdf"].shape == (3, 64, 64) and item["mask"].shape == (64, 64)
        assert ds.r == 8.0 and item["index"] == 0
        # the target is the encoded field of the cropped keypoints
        expect = kdf.encode(kdf.field(item["keypoints"].double().numpy(), 64, 64), ds.r)
        np.testing.assert_allclose(item["kdf"].numpy(), expect, atol=1e-5)
        assert float(item["mask"].sum()) > 50

    def test_seeded_per_epoch_and_index(self):
        ds = T.KDFTrainingSet(TinySource(), input_size=64, seed=1)
        a, b, c = ds[(2, 5)], ds[(2, 5)], ds[(3, 5)]
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["kdf"], b["kdf"])
        assert not torch.equal(a["image"], c["image"])
        ds.set_epoch(2)
        assert torch.equal(ds[5]["image"], a["image"])

    def test_photometric_settings(self):
        """The jitter's settings reach every sample: the same crops (the crop draws come first),
        other colours; none of it at zero jitter; a bad setting is refused by name up front."""
        plain = {"brightness": 0, "contrast": 0, "saturation": 0, "hue": 0, "blur_prob": 0}
        still = T.KDFTrainingSet(
            TinySource(), input_size=64, seed=1, photometric={**plain, "noise_std": [0, 0]}
        )
        noisy = T.KDFTrainingSet(
            TinySource(), input_size=64, seed=1, photometric={**plain, "noise_std": [20, 20]}
        )
        a, b = still[3], noisy[3]
        assert torch.equal(a["kdf"], b["kdf"]) and torch.equal(a["mask"], b["mask"])
        step = (b["image"] - a["image"]) * 255
        assert 12 < float(step.std()) < 25  # clipped at 0 and 255, so a little under 20
        with pytest.raises(ValueError, match=r"photometric: unknown setting\(s\) \['blur'\]"):
            T.KDFTrainingSet(TinySource(), input_size=64, photometric={"blur": 1})

    def test_no_augment_keeps_matching_sizes(self):
        src = TinySource(h=64, w=64)
        ds = T.KDFTrainingSet(src, input_size=64, augment=False)
        item = ds[1]
        np.testing.assert_allclose(item["keypoints"].numpy(), src[1]["keypoints_2d"], atol=1e-5)
        assert torch.equal(item["image"], torch.from_numpy(src[1]["image"]).permute(2, 0, 1) / 255)


class TestSchedule:
    def test_warmup_then_cosine(self):
        f = [T.lr_factor(s, 110, 10, 0.01) for s in range(110)]
        assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
        assert f[10] == pytest.approx(1.0)
        assert f[60] == pytest.approx(0.01 + 0.99 * 0.5)
        assert all(a >= b for a, b in zip(f[10:], f[11:], strict=False))
        assert T.lr_factor(500, 110, 10, 0.01) == pytest.approx(0.01)


@pytest.fixture(scope="module")
def run4(tmp_path_factory):
    """A 4-step run with a symmetry, shared by the tests that only read its outputs."""
    cfg = _config(
        tmp_path_factory.mktemp("train"), "run", max_steps=4, lr=7e-4, symmetry_perms=[[0, 2, 1]]
    )
    return T.train(cfg, source=TinySource())


class TestTrain:
    def test_run_log_and_checkpoint(self, run4):
        summary = run4
        assert summary.steps == 4 and math.isfinite(summary.loss)
        lines = [json.loads(s) for s in open(summary.log)]
        assert [d["step"] for d in lines] == [1, 2, 3, 4]
        assert {"step", "epoch", "loss", "loss_kdf", "loss_mask", "lr", "images_per_s"} <= set(
            lines[0]
        )
        assert lines[0]["lr"] == pytest.approx(0.5 * 7e-4)  # warm-up step 1 of 2
        net = KDFNet.from_checkpoint(summary.checkpoint)
        meta = net.checkpoint_meta
        assert meta["object"]["name"] == "tiny" and meta["input_size"] == [64, 64]
        assert meta["object"]["keypoints_3d"] == TinySource.keypoints_3d.tolist()
        assert meta["object"]["symmetry_perms"] == [[0, 1, 2], [0, 2, 1]]
        assert meta["config"]["batch_size"] == 2 and meta["step"] == 4
        assert net.num_keypoints == 3 and net.r == 8.0
        pred = net.predict_fields(np.zeros((64, 64, 3), np.uint8))
        assert pred.distances.shape == (1, 3, 64, 64)

    def test_resume_continues_the_same_run(self, tmp_path, monkeypatch):
        # the uninterrupted run loads with 2 forked workers, the interrupted one in-process:
        # the same losses also show that sample augmentation does not depend on the worker
        full = T.train(_config(tmp_path, "full", num_workers=2), source=TinySource())

        class Interrupted(Exception):
            pass

        real_save = L.save_checkpoint  # what the loop calls

        def save_then_crash(*args, **kw):
            real_save(*args, **kw)
            if kw["step"] == 3:
                raise Interrupted

        monkeypatch.setattr(L, "save_checkpoint", save_then_crash)
        cfg = _config(tmp_path, "split", checkpoint_every=3)
        with pytest.raises(Interrupted):
            T.train(cfg, source=TinySource())
        monkeypatch.setattr(L, "save_checkpoint", real_save)
        cfg.resume = str(tmp_path / "split" / T.CHECKPOINT_NAME)
        resumed = T.train(cfg, source=TinySource())

        assert resumed.steps == 6 and [h["step"] for h in resumed.history] == [4, 5, 6]
        log = [json.loads(s) for s in open(resumed.log)]
        assert [d["step"] for d in log] == [1, 2, 3, 4, 5, 6]
        for a, b in zip(full.history, log, strict=True):
            for key in ("loss", "loss_kdf", "loss_mask", "lr"):
                assert a[key] == b[key], (a["step"], key, a[key], b[key])
        sd_a = KDFNet.from_checkpoint(full.checkpoint).state_dict()
        sd_b = KDFNet.from_checkpoint(resumed.checkpoint).state_dict()
        assert all(torch.equal(sd_a[k], sd_b[k]) for k in sd_a)

    def test_resume_rejects_another_model(self, tmp_path, run4):
        with pytest.raises(ValueError, match="input_size"):
            T.train(
                _config(tmp_path, "b", input_size=32, resume=run4.checkpoint), source=TinySource()
            )


def test_bop_synthetic_source(tmp_path):
    """dataset "bop": SynthDataset renders of an LM-O object with PVNet keypoints (K = 9)."""
    root = require_data("lmo")
    require("trimesh")
    cfg = _config(
        tmp_path, "bop", dataset="bop", data_root=str(root), obj_id=5, dataset_size=2, max_steps=1
    )
    s = T.train(cfg)
    meta = KDFNet.from_checkpoint(s.checkpoint).checkpoint_meta
    assert s.steps == 1 and math.isfinite(s.loss)
    assert meta["object"]["name"] == "obj_000005" and len(meta["object"]["keypoints_3d"]) == 9


class TestCli:
    def test_arguments_to_config(self):
        p = argparse.ArgumentParser()
        C.add_arguments(p)
        args = p.parse_args(
            [
                "--dataset",
                "toy",
                "--steps",
                "5",
                "--max-distance",
                "none",
                "--symmetry",
                "[[1,0]]",
                "--no-augment",
                "--lr",
                "3e-4",
            ]
        )
        cfg = C.config_from_args(args)
        assert cfg.max_steps == 5 and cfg.max_distance is None and cfg.augment is False
        assert cfg.symmetry_perms == [[1, 0]] and cfg.lr == 3e-4
        assert cfg.batch_size == T.TrainConfig().batch_size

    def test_photometric_option(self, run4):
        p = argparse.ArgumentParser()
        C.add_arguments(p)
        jitter = '{"blur_prob": 0.7, "noise_std": [0, 12]}'
        cfg = C.config_from_args(p.parse_args(["--dataset", "toy", "--photometric", jitter]))
        assert cfg.photometric == {"blur_prob": 0.7, "noise_std": [0, 12]}
        assert C.config_from_args(p.parse_args([])).photometric is None
        # a resumed run may change it (the data's look, not the model)
        resumed = p.parse_args(["--resume", run4.checkpoint, "--photometric", jitter])
        assert C.config_from_args(resumed).photometric["blur_prob"] == 0.7
        with pytest.raises(SystemExit):
            p.parse_args(["--photometric", "[0.7]"])

    def test_sensor_resolution_turns_on_and_off(self, run4, tmp_path):
        p = argparse.ArgumentParser()
        C.add_arguments(p)
        assert C.config_from_args(p.parse_args(["--sensor-resolution"])).sensor_resolution is True
        assert C.config_from_args(p.parse_args([])).sensor_resolution is False
        # a run that had it on can be resumed without it, and the other way round
        ck = torch.load(run4.checkpoint, map_location="cpu", weights_only=False)
        ck["config"]["sensor_resolution"] = True
        on = tmp_path / "on.pt"
        torch.save(ck, on)
        assert C.config_from_args(p.parse_args(["--resume", str(on)])).sensor_resolution is True
        off = p.parse_args(["--resume", str(on), "--no-sensor-resolution"])
        assert C.config_from_args(off).sensor_resolution is False
        back_on = p.parse_args(["--resume", run4.checkpoint, "--sensor-resolution"])
        assert C.config_from_args(back_on).sensor_resolution is True

    def test_resume_takes_the_checkpoint_config(self, run4):
        s = run4
        p = argparse.ArgumentParser()
        C.add_arguments(p)
        cfg = C.config_from_args(p.parse_args(["--resume", s.checkpoint, "--steps", "9"]))
        assert cfg.lr == 7e-4 and cfg.input_size == 64 and cfg.max_steps == 9
        assert cfg.progress is True and cfg.device == "auto"  # machine settings not inherited
        assert cfg.resume == s.checkpoint


_FORK_SCRIPT = textwrap.dedent(
    """
    import numpy as np, torch
    from torch.utils.data import DataLoader, Dataset
    import kdfvote

    def field(seed):
        rng = np.random.default_rng(seed)
        kp = rng.uniform(10, 50, size=(3, 2))
        ys, xs = np.mgrid[:64, :64]
        d = np.hypot(xs[None] - kp[:, 0, None, None], ys[None] - kp[:, 1, None, None])
        mask = np.zeros((64, 64), bool)
        mask[16:48, 16:48] = True
        return d.astype(np.float32), mask, kp

    class Voting(Dataset):
        def __len__(self):
            return 8
        def __getitem__(self, i):
            d, m, kp = field(i)
            res = kdfvote.vote(d, m, seed=i)
            return float(np.abs(res.keypoints - kp).max())

    d, m, kp = field(0)
    assert np.abs(kdfvote.vote(d, m).keypoints - kp).max() < 1e-3   # pools built in the parent
    loader = DataLoader(Voting(), batch_size=2, num_workers=2, multiprocessing_context="fork")
    errs = torch.cat(list(loader))
    assert errs.shape == (8,) and float(errs.max()) < 1e-3, errs
    print("ok")
    """
)


def test_vote_in_forked_dataloader_workers(tmp_path):
    """The Rust thread pool used in the parent must not deadlock forked DataLoader workers."""
    script = tmp_path / "fork_vote.py"
    script.write_text(_FORK_SCRIPT)
    try:
        proc = subprocess.run(
            [sys.executable, str(script)], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        pytest.fail("kdfvote.vote in forked DataLoader workers hung (rayon pool after fork?)")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("ok")
