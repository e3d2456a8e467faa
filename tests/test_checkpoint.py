"""kdfvote.checkpoint: checkpoints carry a SHA-256 of their weights and checked metadata; a
tampered, NaN, cut or missing file is an error that says so."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import require


class TestCheckpointFiles:
    def test_checkpoint_digest_and_metadata(self, tmp_path):
        torch = require("torch")
        require("torchvision")
        from kdfvote.checkpoint import load_checkpoint, save_checkpoint
        from kdfvote.model import KDFNet

        model = KDFNet(4, "resnet18")
        path = save_checkpoint(tmp_path / "c.pt", model)
        ck = load_checkpoint(path)
        assert len(ck["weights_sha256"]) == 64

        def tampered(name, change):
            c = torch.load(path, weights_only=True)
            change(c)
            torch.save(c, tmp_path / name)
            return tmp_path / name

        def flip(c):
            w = c["model"]["head.weight"]
            w.view(-1)[:50] += 1.0

        with pytest.raises(ValueError, match="SHA-256"):
            load_checkpoint(tampered("flip.pt", flip))
        with pytest.raises(ValueError, match="SHA-256"):
            KDFNet.from_checkpoint(tmp_path / "flip.pt")

        def nan(c):
            c.pop("weights_sha256")
            c["model"]["head.weight"].fill_(float("nan"))

        with pytest.raises(ValueError, match="NaN"):
            load_checkpoint(tampered("nan.pt", nan))
        with pytest.raises(ValueError, match="r must be"):
            load_checkpoint(tampered("r.pt", lambda c: c.update(r=-1.0)))
        with pytest.raises(ValueError, match="num_keypoints"):
            load_checkpoint(tampered("k.pt", lambda c: c["model_args"].update(num_keypoints=0)))
        raw = bytearray(Path(path).read_bytes())
        (tmp_path / "cut.pt").write_bytes(bytes(raw[: len(raw) // 2]))
        with pytest.raises(ValueError, match="not a readable kdfvote checkpoint"):
            load_checkpoint(tmp_path / "cut.pt")
        with pytest.raises(FileNotFoundError, match="nowhere.pt"):
            load_checkpoint(tmp_path / "nowhere.pt")
