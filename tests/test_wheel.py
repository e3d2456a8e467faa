"""The release files: the abi3 manylinux_2_17 wheel ``make wheel`` builds installs into a fresh venv
and works there with no Rust toolchain; the sdist holds what a source build needs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import venv
import zipfile
from pathlib import Path

import pytest

from conftest import REPO, require_data

pytestmark = pytest.mark.slow

BUILD = [sys.executable, str(REPO / "tools" / "build_dist.py")]  # what `make wheel/sdist` run


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheels")
    res = subprocess.run(
        [*BUILD, "wheel", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=1200,  # a fresh release build (fat LTO): ~2 min of CPU, longer on a busy machine
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "auditwheel show: consistent with manylinux_2_17_" in res.stdout, res.stdout
    (whl,) = out.glob("kdfvote-*.whl")
    return whl


@pytest.fixture(scope="module")
def sdist(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sdist")
    subprocess.run([*BUILD, "sdist", "--out", str(out)], cwd=REPO, check=True, timeout=300)
    (sd,) = out.glob("kdfvote-*.tar.gz")
    return sd


class TestWheel:
    def test_is_abi3_manylinux_2_17_and_complete(self, wheel):
        assert wheel.name.startswith("kdfvote-") and "-cp310-abi3-" in wheel.name, wheel.name
        names = zipfile.ZipFile(wheel).namelist()
        (info,) = [n for n in names if n.endswith(".dist-info/WHEEL")]
        tags = [
            line.split(":", 1)[1].strip()
            for line in zipfile.ZipFile(wheel).read(info).decode().splitlines()
            if line.startswith("Tag:")
        ]
        # glibc >= 2.17 (manylinux2014): CentOS 7, Ubuntu 14.04 and later, whatever built it
        assert "cp310-abi3-manylinux_2_17_x86_64" in tags or (
            "cp310-abi3-manylinux_2_17_aarch64" in tags
        ), tags
        assert all("manylinux_2_17" in t or "manylinux2014" in t for t in tags), tags
        (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        metadata = zipfile.ZipFile(wheel).read(meta).decode()
        assert "License-Expression: MIT" in metadata
        assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
        for f in (
            "kdfvote/__init__.py",
            "kdfvote/_core.pyi",
            "kdfvote/py.typed",
            "kdfvote/voting/reference.py",
            "kdfvote/voting/__init__.py",
            "kdfvote/geometry/__init__.py",
        ):
            assert f in names, f
        from kdfvote.weights import PRETRAINED

        for name in PRETRAINED:  # each shipped model in both forms, each within its budget
            for f in (f"{name}.pt", f"{name}.onnx"):
                info = zipfile.ZipFile(wheel).getinfo(f"kdfvote/pretrained/{f}")
                assert info.compress_size < 25e6, f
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
            "import numpy as np, kdfvote, kdfvote.voting.reference as ref\n"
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


def _disk_mib(folder: Path) -> float:
    """What ``du -sh`` shows: the blocks of every file under ``folder``, in MiB."""
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            st = os.lstat(os.path.join(root, name))
            total += st.st_blocks * 512
    return total / 2**20


@pytest.fixture(scope="module")
def onnx_venv(wheel, tmp_path_factory):
    """A fresh venv with the wheel and its [onnx] extra from PyPI: no torch."""
    env_dir = tmp_path_factory.mktemp("onnx-venv") / "venv"
    venv.create(env_dir, with_pip=True)
    env = {**os.environ, "PATH": f"{env_dir / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.pop("PYTHONPATH", None)
    res = subprocess.run(
        [str(env_dir / "bin" / "python"), "-m", "pip", "install", "-q", f"{wheel}[onnx]"],
        env=env,
        timeout=1800,  # onnxruntime and OpenCV from PyPI (the pip cache makes it quick)
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return env_dir, env


def _run_in(onnx_venv, *argv, cwd):
    env_dir, env = onnx_venv
    return subprocess.run(
        [str(env_dir / "bin" / argv[0]), *argv[1:]],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


class TestInferenceWithoutTorch:
    """Issue 20: ``pip install 'kdfvote[onnx]'`` (NumPy, onnxruntime, OpenCV; no torch) runs
    ``kdfvote demo`` and ``kdfvote predict`` with the shipped model's ONNX file, in a venv of at
    most 400 MiB (``du -sh``). The same wheel as :class:`TestWheel` (one build)."""

    def test_no_torch_and_small(self, onnx_venv, tmp_path):
        code = (
            "import importlib.util as u\n"
            "assert u.find_spec('torch') is None and u.find_spec('onnxruntime')\n"
            "import kdfvote.pipeline, kdfvote.export, kdfvote.weights, kdfvote.checkpoint\n"
            "import sys; assert 'torch' not in sys.modules\n"
            "print('ok')\n"
        )
        r = _run_in(onnx_venv, "python", "-c", code, cwd=tmp_path)
        assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
        size = _disk_mib(onnx_venv[0])
        print(f"the [onnx] venv: {size:.0f} MiB")
        assert size <= 400, f"the [onnx] venv takes {size:.0f} MiB (du -sh)"

    def test_demo_and_predict(self, onnx_venv, tmp_path):
        r = _run_in(onnx_venv, "kdfvote", "demo", "--n", "1", "--out", "d", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert " mean " in r.stdout and (tmp_path / "d" / "scene_0.png").exists()
        assert "Traceback" not in r.stderr
        code = (
            "import cv2\n"
            "from kdfvote.data.toy import SwabDataset\n"
            "it = SwabDataset(1, seed=4321)[0]\n"
            "cv2.imwrite('swab.png', cv2.cvtColor(it['image'], cv2.COLOR_RGB2BGR))\n"
            "K = it['K']; print(f'{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}')\n"
        )
        r = _run_in(onnx_venv, "python", "-c", code, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        argv = ("kdfvote", "predict", "swab", "swab.png", "--K", r.stdout.strip(), "--out", "p")
        r = _run_in(onnx_venv, *argv, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        (entry,) = json.loads((tmp_path / "p" / "poses.json").read_text()).values()
        assert entry["solver"] == "axis" and 0.3 < entry["confidence"] <= 1, entry
        assert (tmp_path / "p" / "swab_pose.png").exists()

    def test_eval_pretrained_lmo(self, onnx_venv, tmp_path):
        """``kdfvote eval --pretrained lmo`` on real LM-O frames without torch or SciPy: the
        eight-object ONNX model, the BOP reader, ADD-S in NumPy, the BOP CSV."""
        lmo = require_data("lmo")
        argv = ("kdfvote", "eval", "--bop", str(lmo), "--pretrained", "lmo", "--boxes", "gt")
        argv += ("--targets", str(lmo / "test_targets_bop19.json"), "--limit", "1")
        r = _run_in(onnx_venv, *argv, "--csv", "lmo.csv", "--out", "r", "--no-progress",
                    cwd=tmp_path)  # fmt: skip
        assert r.returncode == 0, r.stderr
        rows = (tmp_path / "lmo.csv").read_text().splitlines()
        assert rows[0] == "scene_id,im_id,obj_id,score,R,t,time"
        objects = {1, 5, 6, 8, 9, 10, 11, 12}
        # a row per pose found (an instance without a pose has none); a report row per object
        assert {int(row.split(",")[2]) for row in rows[1:]} <= objects and len(rows) > 1
        report = json.loads((tmp_path / "r.json").read_text())
        assert {row["obj_id"] for row in report["rows"]} == objects


class TestSdist:
    def test_holds_the_sources_a_build_needs(self, sdist):
        with tarfile.open(sdist) as tar:
            names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
            pkg_info = tar.extractfile(f"{sdist.name[: -len('.tar.gz')]}/PKG-INFO").read().decode()
        for f in (
            "pyproject.toml",
            "Cargo.toml",
            "Cargo.lock",
            "LICENSE",
            "README.md",
            "rust/kdfvote-core/Cargo.toml",
            "rust/kdfvote-py/Cargo.toml",
            "python/kdfvote/__init__.py",
            "python/kdfvote/_core.pyi",
            "python/kdfvote/py.typed",
            "python/kdfvote/pretrained/swab.pt",
        ):
            assert f in names, f
        tracked = subprocess.run(
            ["git", "ls-files", "rust/*.rs"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.split()
        assert tracked and set(tracked) <= names, sorted(set(tracked) - names)
        assert not any(n.endswith((".so", ".pyd")) for n in names), "a built binary in the sdist"
        assert "License-Expression: MIT" in pkg_info

    def test_its_cargo_workspace_resolves_from_its_lock_file(self, sdist, tmp_path):
        if shutil.which("cargo") is None:
            pytest.skip("cargo is not installed")
        with tarfile.open(sdist) as tar:
            tar.extractall(tmp_path, filter="data")
        (root,) = tmp_path.iterdir()
        res = subprocess.run(
            ["cargo", "metadata", "--locked", "--format-version", "1"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 0, res.stderr
        members = {p["name"] for p in json.loads(res.stdout)["packages"] if p["source"] is None}
        assert members == {"kdfvote-core", "kdfvote-py"}
