"""kdfvote.training: a failed run never destroys a good one (issue 11): every setting is checked
before a file is touched, a folder holding a run is refused without ``overwrite``, ``resume``
continues, stale temporaries go."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import require


class TestTrainingNeverDestroysARun:
    @pytest.fixture(autouse=True)
    def _train(self):
        require("torch")
        require("torchvision")
        require("tqdm")
        import kdfvote.training as T

        self.T = T

    def _config(self, out, **kw):
        from test_train import TinySource  # noqa: F401 - the same tiny data as test_train

        base = dict(
            out_dir=str(out),
            input_size=64,
            batch_size=2,
            max_steps=1,
            warmup_steps=0,
            num_workers=0,
            log_every=1,
            checkpoint_every=0,
            progress=False,
            device="cpu",
            amp=False,
        )
        base.update(kw)
        return self.T.TrainConfig(**base)

    def _good_run(self, folder: Path) -> dict[str, bytes]:
        folder.mkdir(parents=True)
        files = {
            "metrics.jsonl": b'{"step": 1, "loss": 0.5}\n',
            "config.json": b'{"a": 1}',
            "checkpoint.pt": b"weights",
        }
        for name, data in files.items():
            (folder / name).write_bytes(data)
        return files

    @pytest.mark.parametrize(
        "bad",
        [
            {"log_every": 0},
            {"max_distance": -5.0},
            {"r": 0.0},
            {"num_workers": -1},
            {"max_steps": 0},
            {"max_steps": -3},
            {"batch_size": 0},
            {"epochs": 0},
            {"lr": float("nan")},
            {"checkpoint_every": -1},
            {"backbone": "resnet7"},
            {"device": "gpu"},
            {"seed": -1},
            {"augment": "no"},
            {"input_size": 0},
            {"min_lr_ratio": 2.0},
            {"fps_keypoints": 0},
            {"photometric": {"blur": 1.0}},
            {"photometric": {"noise_std": [5, 1]}},
            {"photometric": {"blur_prob": True}},
        ],
    )
    def test_a_bad_setting_fails_before_any_file_is_touched(self, tmp_path, bad):
        files = self._good_run(tmp_path / "run")
        config = self._config(tmp_path / "run", overwrite=True, **bad)
        (name,) = bad
        with pytest.raises((ValueError, TypeError), match=name):
            self.T.train(config)
        for f, data in files.items():
            assert (tmp_path / "run" / f).read_bytes() == data
        with pytest.raises((ValueError, TypeError), match=name):
            self.T.train(self._config(tmp_path / "new", **bad))
        assert not (tmp_path / "new").exists()

    def test_a_folder_holding_a_run_is_refused(self, tmp_path):
        files = self._good_run(tmp_path / "run")
        with pytest.raises(FileExistsError, match="--overwrite"):
            self.T.train(self._config(tmp_path / "run"))
        for f, data in files.items():
            assert (tmp_path / "run" / f).read_bytes() == data

    def test_overwrite_replaces_resume_continues_and_stale_temporaries_go(self, tmp_path):
        from test_train import TinySource

        run = tmp_path / "run"
        self._good_run(run)
        (run / ".tmp-abc123.pt").write_bytes(b"half a checkpoint")
        s = self.T.train(self._config(run, overwrite=True), source=TinySource(4))
        assert s.steps == 1 and not (run / ".tmp-abc123.pt").exists()
        log = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        assert [r["step"] for r in log] == [1]
        (run / ".tmp-def456.pt").write_bytes(b"another")
        s = self.T.train(
            self._config(run, max_steps=2, resume=str(run / "checkpoint.pt")), source=TinySource(4)
        )
        assert s.steps == 2 and not (run / ".tmp-def456.pt").exists()

    def test_out_under_a_file(self, tmp_path):
        (tmp_path / "file").write_text("x")
        with pytest.raises(NotADirectoryError, match="out_dir"):
            self.T.train(self._config(tmp_path / "file" / "run"))
