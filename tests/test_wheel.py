"""The release wheel: abi3, installs into a fresh venv and works there with no Rust toolchain."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

from conftest import REPO

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    maturin = shutil.which("maturin") or str(Path(sys.executable).with_name("maturin"))
    out = tmp_path_factory.mktemp("wheels")
    subprocess.run(
        [
            maturin,
            "build",
            "--release",
            "--out",
            str(out),
            "--manifest-path",
            str(REPO / "rust/kdfvote-py/Cargo.toml"),
        ],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=900,
    )
    (whl,) = out.glob("kdfvote-*.whl")
    return whl


class TestWheel:
    def test_is_abi3_and_complete(self, wheel):
        assert "abi3" in wheel.name, wheel.name
        names = zipfile.ZipFile(wheel).namelist()
        for f in (
            "kdfvote/__init__.py",
            "kdfvote/_core.pyi",
            "kdfvote/py.typed",
            "kdfvote/reference.py",
            "kdfvote/voting/__init__.py",
            "kdfvote/geometry/__init__.py",
            "kdfvote/pretrained/swab.pt",
        ):
            assert f in names, f
        info = zipfile.ZipFile(wheel).getinfo("kdfvote/pretrained/swab.pt")
        assert info.compress_size < 25e6  # the shipped model's budget in the wheel
        assert any(n.startswith("kdfvote/_core") and n.endswith(".so") for n in names)

    def test_installs_and_votes_without_rust(self, wheel, tmp_path):
        env_dir = tmp_path / "venv"
        venv.create(env_dir, with_pip=True)
        py = env_dir / "bin" / "python"
        # No cargo/rustc reachable: the wheel must not need them.
        path = os.pathsep.join(
            p
            for p in os.environ.get("PATH", "").split(os.pathsep)
            if not (Path(p) / "cargo").exists() and not (Path(p) / "rustc").exists()
        )
        env = {**os.environ, "PATH": f"{env_dir / 'bin'}{os.pathsep}{path}"}
        env.pop("PYTHONPATH", None)
        subprocess.run(
            [str(py), "-m", "pip", "install", "-q", str(wheel)],
            check=True,
            env=env,
            timeout=600,
            capture_output=True,
        )
        assert shutil.which("cargo", path=env["PATH"]) is None
        code = (
            "import numpy as np, kdfvote, kdfvote.reference as ref\n"
            "ys, xs = np.mgrid[0:40, 0:50]\n"
            "kdf = np.hypot(xs - 17.5, ys - 22.25)[None].astype(np.float32)\n"
            "r = kdfvote.vote(kdf, np.ones((40, 50), bool))\n"
            "assert np.abs(r.keypoints - [17.5, 22.25]).max() < 0.01, r.keypoints\n"
            "assert 'site-packages' in kdfvote.__file__, kdfvote.__file__\n"
            "print('ok', kdfvote.__version__)\n"
        )
        out = subprocess.run(
            [str(py), "-c", code],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith("ok")
