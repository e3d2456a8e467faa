"""Issue 11 regressions: nothing lost, nothing crashes, every bad input gets a clear error.

One class per item of the issue: (1) a failed run never destroys a good one, (2) out of memory is
an exception, (3) no unbounded work, (4) no silently wrong results, (6) every error names the
argument or file, (7) the CLI speaks in one line. Item 8, the fuzzing suite, is
``tests/test_robustness.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import kdfvote
from kdfvote import _core
from kdfvote.voting import VoteResult, reference
from kdfvote.voting.direction import direction_vote

from conftest import require

REPO = Path(__file__).resolve().parents[1]


def _run_python(code: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "python"), RAYON_NUM_THREADS="2")
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def _scene(k: int = 3, size: int = 32, seed: int = 0):
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[:size, :size].astype(np.float64)
    kps = rng.uniform(4, size - 4, (k, 2))
    kdf = np.hypot(xs[None] - kps[:, 0, None, None], ys[None] - kps[:, 1, None, None])
    mask = np.hypot(xs - size / 2, ys - size / 2) < size / 3
    return kdf.astype(np.float32), mask, kps


# ----------------------------------------------------------------------------- 1. training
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

    @pytest.mark.parametrize(
        "argv, flag",
        [
            (["--steps", "0"], "max_steps"),
            (["--steps", "-2"], "max_steps"),
            (["--batch-size", "0"], "batch_size"),
            (["--log-every", "0"], "log_every"),
        ],
    )
    def test_cli_usage_errors(self, tmp_path, capsys, argv, flag):
        from kdfvote.cli import main

        assert main(["train", "--out", str(tmp_path / "r"), "--no-progress", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("kdfvote: error:") and flag in err[0]
        assert not (tmp_path / "r").exists()

    def test_eval_limit_must_be_positive(self, capsys):
        from kdfvote.cli import main

        assert main(["eval", "x.pt", "--bop", "nowhere", "--limit", "-1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--limit" in err[0]
        from kdfvote.evaluation.run import evaluate

        with pytest.raises(ValueError, match="limit"):
            evaluate({}, [], limit=0, progress=False)


# ---------------------------------------------------------------------- 2. out of memory
class TestOutOfMemory:
    def test_render_16384_squared_under_an_address_space_limit_raises(self):
        # the outputs alone take 11 B/px = 2.8 GiB: more than the limit leaves
        r = _run_python("""
            import resource
            import numpy as np
            from kdfvote.data.render import render
            cube = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
            K = np.array([[100.0, 0, 8], [0, 100, 8], [0, 0, 1]])
            pose = (np.eye(3), np.array([0, 0, 100.0]))
            render(cube, pose, K, 16, 16)  # starts the thread pool before the limit
            used = int(open("/proc/self/statm").read().split()[0]) * resource.getpagesize()
            limit = used + (1 << 30)
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            try:
                render(cube, pose, K, 16384, 16384)
            except MemoryError as e:
                assert "width" in str(e), e
                print("MemoryError")
        """)
        assert r.returncode == 0, r.stderr[-2000:]
        assert "MemoryError" in r.stdout

    def test_render_size_bounds(self):
        from kdfvote.data.render import render

        tri = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
        K = np.array([[100.0, 0, 8], [0, 100, 8], [0, 0, 1]])
        with pytest.raises(ValueError, match="width"):
            render(tri, (np.eye(3), [0, 0, 100.0]), K, 16385, 16)


# ---------------------------------------------------------------------- 3. unbounded work
class TestBoundedWork:
    INFO = {"diameter": 10.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}

    @pytest.mark.parametrize("step", [1e-9, float("inf"), float("nan"), 0.0, -1.0, True, "0.1"])
    def test_max_sym_disc_step_is_validated(self, step):
        from kdfvote.evaluation.metrics import get_symmetry_transformations

        with pytest.raises(ValueError, match="max_sym_disc_step"):
            get_symmetry_transformations(self.INFO, step)

    def test_large_steps_give_one_rotation(self):
        from kdfvote.evaluation.metrics import MAX_SYM_STEPS, get_symmetry_transformations

        assert len(get_symmetry_transformations(self.INFO, 10.0)) == 1
        assert len(get_symmetry_transformations(self.INFO, 0.01)) == 315  # bop_toolkit's count
        assert len(get_symmetry_transformations(self.INFO, np.pi / MAX_SYM_STEPS)) == MAX_SYM_STEPS

    @pytest.mark.parametrize(
        "info, where",
        [
            ({"symmetries_discrete": [[1, 2, 3]]}, "symmetries_discrete"),
            ({"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]}, "continuous"),
            ({"symmetries_continuous": [{"offset": [0, 0, 0]}]}, "continuous"),
            ({"symmetries_continuous": 5}, "symmetries_continuous"),
        ],
    )
    def test_malformed_symmetries(self, info, where):
        from kdfvote.evaluation.metrics import get_symmetry_transformations

        with pytest.raises(ValueError, match=where):
            get_symmetry_transformations(info, 0.01)


# ----------------------------------------------------------------- 4. silent wrong results
class TestNoSilentWrongResults:
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])

    def _correspondences(self):
        from kdfvote.geometry import project

        rng = np.random.default_rng(1)
        obj = rng.uniform(-50, 50, (8, 3))
        R, t = np.eye(3), np.array([10.0, -5.0, 600.0])
        return obj, project(obj, self.K, R, t), R, t

    def test_one_K_check_for_pnp_and_renderer(self):
        require("cv2")
        from kdfvote.data.render import render
        from kdfvote.geometry import solve_pnp

        obj, img, _, _ = self._correspondences()
        tri = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
        for bad in (2 * self.K, self.K + np.array([[0, 0, 0], [0, 0, 0], [0, 1e-3, 0]])):
            with pytest.raises(ValueError, match=r"K must be an intrinsic matrix \[\[fx"):
                solve_pnp(obj, img, bad)
            with pytest.raises(ValueError, match=r"K must be an intrinsic matrix \[\[fx"):
                render(tri, (np.eye(3), [0, 0, 100.0]), bad, 16, 16)

    def test_torch_backend_compares_max_distance_in_float64(self):
        require("torch")
        kdf = np.full((1, 16, 16), 10.0, np.float32)
        kdf[0, :8] = 3.0
        mask = np.ones((16, 16), bool)
        md = 10.000000001  # float32(md) == 10.0: a float32 comparison drops the 10.0 pixels
        native = kdfvote.vote(kdf, mask, max_distance=md)
        for backend in ("torch", "reference"):
            other = kdfvote.vote(kdf, mask, max_distance=md, backend=backend)
            assert other.n_voters.tolist() == native.n_voters.tolist() == [256]

    def test_bool_fields_and_nan_mask_pixels_are_refused(self):
        kdf, mask, _ = _scene()
        with pytest.raises(TypeError, match="kdf"):
            kdfvote.vote(kdf > 5, mask)
        m = mask.astype(np.float32)
        m[0, 0] = np.nan
        for backend in ("native", "reference"):
            with pytest.raises(ValueError, match="mask.*NaN"):
                kdfvote.vote(kdf, m, backend=backend)
        d = np.ones((1, 2, 8, 8), np.float32)
        with pytest.raises(ValueError, match="mask.*NaN"):
            direction_vote(d, np.full((8, 8), np.nan))

    def test_reference_score_checks_the_shape_of_hyps(self):
        pts, r = np.zeros((3, 2)), np.ones(3)
        for twin in (reference.score, _core.score):
            with pytest.raises(ValueError, match="hyps"):
                twin(np.zeros((4, 3)), pts, r, 0.4)

    def _fake_vote(self, monkeypatch, res):
        import kdfvote.pipeline as P

        monkeypatch.setattr(P, "vote", lambda *a, **k: res)
        return P

    def test_pose_used_is_what_pnp_used(self, monkeypatch):
        require("cv2")
        obj, img, R, t = self._correspondences()
        cov = np.tile(np.eye(2), (8, 1, 1))
        cov[2] = np.inf  # the weighted PnP leaves this keypoint out
        res = VoteResult(img, np.full(8, 100), np.full(8, 200), np.full(8, 0.5), cov)
        P = self._fake_vote(monkeypatch, res)
        pose = P.pose_from_fields(np.zeros((8, 4, 4)), np.ones((4, 4)), self.K, obj)
        assert pose.used.tolist() == [True, True, False] + [True] * 5
        np.testing.assert_allclose(pose.t, t, atol=1e-6)

    def test_unsupported_keypoints_are_left_out(self, monkeypatch):
        require("cv2")
        obj, img, R, t = self._correspondences()
        kp = img.copy()
        kp[5] += 85.0  # 4 voters, no inlier, 85 px off: must not reach PnP
        scores, counts = np.full(8, 100), np.full(8, 200)
        scores[5], counts[5] = 0, 4
        res = VoteResult(kp, scores, counts, scores / counts, None)
        P = self._fake_vote(monkeypatch, res)
        pose = P.pose_from_fields(np.zeros((8, 4, 4)), np.ones((4, 4)), self.K, obj, weighted=False)
        assert not pose.used[5] and pose.used.sum() == 7
        np.testing.assert_allclose(pose.t, t, atol=1e-6)
        assert P.supported_keypoints(res, min_voters=0, min_inliers=0).all()
        assert P.supported_keypoints(res, min_voters=300).sum() == 0
        with pytest.raises(ValueError, match="min_inliers"):
            P.supported_keypoints(res, min_inliers=-1)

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


def _ply(path: Path, nan: bool = False, cut: int = 0) -> None:
    v = [[x, y, z] for x in (-20, 20) for y in (-20, 20) for z in (-20, 20)]
    if nan:
        v[3][1] = "nan"
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
    lines = [
        "ply",
        "format ascii 1.0",
        "element vertex 8",
        "property float x",
        "property float y",
        "property float z",
        "element face 6",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [f"{x} {y} {z}" for x, y, z in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines[: len(lines) - cut]) + "\n")


@pytest.fixture
def bop(tmp_path):
    """A one-frame BOP folder: a 640x480 image, a cube, its camera."""
    cv2 = require("cv2")
    require("trimesh")
    (tmp_path / "models").mkdir()
    _ply(tmp_path / "models" / "obj_000001.ply")
    (tmp_path / "models" / "models_info.json").write_text(json.dumps({"1": {"diameter": 69.3}}))
    d = tmp_path / "test" / "000001"
    (d / "rgb").mkdir(parents=True)
    cv2.imwrite(str(d / "rgb" / "000000.png"), np.full((480, 640, 3), 50, np.uint8))
    gt = {"0": [{"cam_R_m2c": np.eye(3).ravel().tolist(), "cam_t_m2c": [0, 0, 400], "obj_id": 1}]}
    (d / "scene_gt.json").write_text(json.dumps(gt))
    cam = {"0": {"cam_K": [500, 0, 319.5, 0, 500, 239.5, 0, 0, 1]}}
    (d / "scene_camera.json").write_text(json.dumps(cam))
    return tmp_path


class TestReaders:
    def test_a_mask_of_another_size_is_refused(self, bop):
        cv2 = require("cv2")
        from kdfvote.data.bop import BOPDataset

        d = bop / "test" / "000001"
        for sub in ("mask", "mask_visib"):
            (d / sub).mkdir()
            cv2.imwrite(str(d / sub / "000000_000000.png"), np.full((10, 10), 255, np.uint8))
        with pytest.raises(ValueError, match=r"000000_000000.png: mask is \(10, 10\)"):
            BOPDataset(bop)[0]

    @pytest.mark.parametrize(
        "name, content, match",
        [
            ("scene_gt.json", [1, 2], "scene_gt.json: expected a JSON object"),
            ("scene_gt.json", {"abc": []}, "key 'abc' is not an integer"),
            ("scene_gt.json", {"0": {"obj_id": 1}}, "expected a list of instances"),
            ("scene_gt.json", {"0": [5]}, "instance 0: expected an object"),
            ("scene_camera.json", {"0": {"depth_scale": 1}}, "no 'cam_K'"),
            ("scene_camera.json", {"0": "x"}, "no 'cam_K'"),
        ],
    )
    def test_malformed_json_structure_names_the_file(self, bop, name, content, match):
        from kdfvote.data.bop import BOPDataset

        (bop / "test" / "000001" / name).write_text(json.dumps(content))
        with pytest.raises(ValueError, match=match):
            BOPDataset(bop)

    @pytest.mark.parametrize(
        "cam_K, match",
        [
            ([500, 0, 319.5, 0, 500, 239.5, 0, 0, 2], "intrinsic matrix"),
            ([0, 0, 319.5, 0, 500, 239.5, 0, 0, 1], "focal"),
            ([500, 0, 319.5], "9"),
        ],
    )
    def test_bad_camera_values(self, bop, cam_K, match):
        from kdfvote.data.bop import BOPDataset

        (bop / "test" / "000001" / "scene_camera.json").write_text(
            json.dumps({"0": {"cam_K": cam_K}})
        )
        with pytest.raises(ValueError, match=match):
            BOPDataset(bop)[0]

    def test_bad_pose_values_and_models_info(self, bop):
        from kdfvote.data.bop import BOPDataset

        d = bop / "test" / "000001"
        gt = {"0": [{"cam_R_m2c": [1, 0, 0], "cam_t_m2c": [0, 0, 400], "obj_id": 1}]}
        (d / "scene_gt.json").write_text(json.dumps(gt))
        with pytest.raises(ValueError, match="cam_R_m2c"):
            BOPDataset(bop)[0]
        (bop / "models" / "models_info.json").write_text(json.dumps([1]))
        with pytest.raises(ValueError, match="models_info.json"):
            BOPDataset(bop).diameter(1)

    def test_meshes_cut_short_or_nan(self, tmp_path):
        require("trimesh")
        from kdfvote.data.mesh import Mesh, load_mesh

        _ply(tmp_path / "cut.ply", cut=2)
        with pytest.raises(ValueError, match="declares 6 faces"):
            load_mesh(tmp_path / "cut.ply")
        _ply(tmp_path / "nan.ply", nan=True)
        with pytest.raises(ValueError, match="finite"):
            load_mesh(tmp_path / "nan.ply")
        with pytest.raises(ValueError, match="vertices"):
            Mesh(np.array([[0, 0, np.inf]]), np.zeros((0, 3), int))

    def _tod(self, folder: Path, fx: float = 500.0, n_right: int = 2) -> Path:
        cv2 = require("cv2")
        folder.mkdir(parents=True, exist_ok=True)

        def record(n):
            kps = "".join(
                f"keypoints {{ u: {10 + i} v: 12 z: 0.5 visible: 1 }}\n" for i in range(n)
            )
            el = " ".join(f"element: {v}" for v in np.eye(4).ravel())
            return (
                f"kp_target {{ transform {{ {el} }}\n"
                f"camera {{ fx: {fx} fy: 500 cx: 32 cy: 24 baseline: 0.12 }}\n{kps}}}\n"
            )

        (folder / "000000_L.pbtxt").write_text(record(2))
        (folder / "000000_R.pbtxt").write_text(record(n_right))
        for side in ("L", "R"):
            cv2.imwrite(str(folder / f"000000_{side}.png"), np.zeros((48, 64, 3), np.uint8))
        return folder

    def test_tod_consistency(self, tmp_path):
        from kdfvote.data.tod import TODDataset

        assert TODDataset(self._tod(tmp_path / "ok"))[0]["keypoints_2d"].shape == (2, 2)
        with pytest.raises(ValueError, match="fx must be"):
            TODDataset(self._tod(tmp_path / "fx", fx=0.0))[0]
        with pytest.raises(ValueError, match="000000_R.pbtxt: 3 keypoints"):
            TODDataset(self._tod(tmp_path / "lr", n_right=3))[0]
        cv2 = require("cv2")
        cv2.imwrite(str(tmp_path / "ok" / "000000_mask.png"), np.zeros((10, 10), np.uint8))
        with pytest.raises(ValueError, match="mask is"):
            TODDataset(tmp_path / "ok")[0]


# ----------------------------------------------------------------- 6. errors name the arg
class TestErrorsNameTheArgument:
    @pytest.mark.parametrize(
        "args, name",
        [
            ((np.zeros((3, 2, 1)), np.ones(3), np.zeros((1, 3), int)), "points"),
            ((np.zeros((3, 2)), np.ones((3, 1)), np.zeros((1, 3), int)), "radii"),
            ((np.zeros((3, 2)), np.ones(3), np.zeros(3, int)), "triplets"),
            ((np.zeros((3, 2)), np.ones(3), [["a", "b", "c"]]), "triplets"),
        ],
    )
    def test_core_hypotheses(self, args, name):
        with pytest.raises((ValueError, TypeError), match=f"^{name}: expected"):
            _core.hypotheses(*args)

    @pytest.mark.parametrize(
        "args, name",
        [
            ((np.zeros(2), np.zeros((3, 2)), np.ones(3), 0.4), "hyps"),
            ((np.zeros((1, 2)), np.zeros((2, 3, 2)), np.ones(3), 0.4), "points"),
            ((np.zeros((1, 2)), np.zeros((3, 2)), np.ones((3, 3)), 0.4), "radii"),
            ((np.zeros((1, 2)), "abc", np.ones(3), 0.4), "points"),
        ],
    )
    def test_core_score(self, args, name):
        with pytest.raises((ValueError, TypeError), match=f"^{name}: expected"):
            _core.score(*args)

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"threshold": None}, "threshold"),
            ({"threshold": "a"}, "threshold"),
            ({"num_threads": -1}, "num_threads"),
            ({"num_threads": 2**64}, "num_threads"),
        ],
    )
    def test_core_score_scalars(self, kw, name):
        args = {"threshold": 0.4, **kw}
        threshold = args.pop("threshold")
        with pytest.raises((ValueError, TypeError), match=f"^{name}: expected"):
            _core.score(np.zeros((1, 2)), np.zeros((3, 2)), np.ones(3), threshold, **args)
        if name == "threshold":
            with pytest.raises(TypeError, match="^threshold"):
                reference.score(np.zeros((1, 2)), np.zeros((3, 2)), np.ones(3), threshold)

    def test_reference_twins_name_unconvertible_arguments(self):
        with pytest.raises(TypeError, match="^points"):
            reference.hypotheses([["a", "b"]], [1.0], [[0, 0, 0]])
        with pytest.raises(TypeError, match="^triplets"):
            reference.hypotheses(np.zeros((3, 2)), np.ones(3), [[2**70, 0, 1]])

    def test_other_scalars_name_themselves(self):
        from kdfvote.evaluation.metrics import accuracy_curve

        with pytest.raises(TypeError, match="cos_threshold"):
            direction_vote(np.ones((1, 2, 4, 4), np.float32), np.ones((4, 4)), cos_threshold="a")
        with pytest.raises(ValueError, match="thresholds"):
            accuracy_curve([1.0, 2.0], "x")

    def test_direction_vote_mask_ndim(self):
        d = np.ones((2, 2, 8, 8), np.float32)
        with pytest.raises(ValueError, match="^mask: expected shape"):
            direction_vote(d, np.ones((1, 8, 8)))
        with pytest.raises(ValueError, match="^mask: expected shape"):
            direction_vote(d[None], np.ones((8, 8)))

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"n_voters": 2**64}, "n_voters"),
            ({"seed": 2**64}, "seed"),
            ({"num_threads": -1}, "num_threads"),
            ({"n_triplets": 2**70}, "n_triplets"),
        ],
    )
    def test_overflowing_integers(self, kw, name):
        kdf, mask, _ = _scene()
        with pytest.raises(ValueError, match=f"^{name}"):
            kdfvote.vote(kdf, mask, **kw)
        if name != "n_triplets":
            with pytest.raises(ValueError, match=f"^{name}"):
                direction_vote(np.ones((1, 2, 8, 8), np.float32), np.ones((8, 8)), **kw)

    def test_half_precision_torch_fields_are_converted(self):
        torch = require("torch")
        kdf, mask, _ = _scene()
        want = kdfvote.vote(kdf.astype(np.float16).astype(np.float32), mask)
        got = kdfvote.vote(torch.from_numpy(kdf).half(), torch.from_numpy(mask))
        np.testing.assert_array_equal(got.keypoints, want.keypoints)
        bf = torch.from_numpy(kdf).bfloat16()
        got = kdfvote.vote(bf, mask)
        np.testing.assert_array_equal(
            got.keypoints, kdfvote.vote(bf.float().numpy(), mask).keypoints
        )

    def test_deep_pbtxt(self):
        from kdfvote.data.tod import PbtxtError, parse_pbtxt

        assert parse_pbtxt("a { " * 60 + "}" * 60)["a"]
        with pytest.raises(PbtxtError, match="nested deeper"):
            parse_pbtxt("a { " * 100_000 + "}" * 100_000, source="deep.pbtxt")

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"ransac_confidence": 2.0}, "ransac_confidence"),
            ({"ransac_confidence": 0.0}, "ransac_confidence"),
            ({"ransac_threshold": -1.0}, "ransac_threshold"),
            ({"ransac_iterations": 0}, "ransac_iterations"),
            ({"ransac_iterations": 2**31}, "ransac_iterations"),
        ],
    )
    def test_ransac_settings(self, kw, name):
        require("cv2")
        from kdfvote.geometry import solve_pnp

        obj, img, _, _ = TestNoSilentWrongResults()._correspondences()
        with pytest.raises(ValueError, match=name):
            solve_pnp(obj, img, TestNoSilentWrongResults.K, ransac=True, **kw)

    def test_singular_rotations_in_re(self):
        from kdfvote.evaluation.metrics import re

        with pytest.raises(ValueError, match="R_gt must be a rotation matrix"):
            re(np.eye(3), np.zeros((3, 3)))
        with pytest.raises(ValueError, match=r"R_gt\[1\] must be a rotation matrix"):
            re(np.stack([np.eye(3)] * 2), np.stack([np.eye(3), np.zeros((3, 3))]))

    @pytest.mark.parametrize("scale", [1e-200, 1e155])
    def test_extreme_covariance_scales(self, scale):
        require("cv2")
        from kdfvote.geometry import solve_pnp

        obj, img, R, t = TestNoSilentWrongResults()._correspondences()
        rng = np.random.default_rng(0)
        img = img + rng.normal(0, 0.5, img.shape)
        a = rng.uniform(0.5, 2.0, (8, 1, 1)) * np.array([[1.0, 0.3], [0.3, 1.0]])
        K = TestNoSilentWrongResults.K
        R1, t1 = solve_pnp(obj, img, K, weights=a)
        R2, t2 = solve_pnp(obj, img, K, weights=a * scale)
        np.testing.assert_allclose(t2, t1, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(R2, R1, atol=1e-8)
        bad = a.copy()
        bad[3] = [[1.0, 1.0], [1.0, 1.0]]
        with pytest.raises(ValueError, match=r"weights\[3\]"):
            solve_pnp(obj, img, K, weights=bad * scale)

    @pytest.mark.parametrize("value", ["no", 1, None, np.array([True, False])])
    def test_render_cull_backfaces_must_be_a_bool(self, value):
        from kdfvote.data.render import render

        tri = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
        K = np.array([[100.0, 0, 8], [0, 100, 8], [0, 0, 1]])
        with pytest.raises(TypeError, match="cull_backfaces"):
            render(tri, (np.eye(3), [0, 0, 100.0]), K, 16, 16, cull_backfaces=value)
        with pytest.raises(ValueError, match="num_threads"):
            render(tri, (np.eye(3), [0, 0, 100.0]), K, 16, 16, num_threads=-1)


# ------------------------------------------------------------------------- 7. the CLI
class FakeEstimator:
    keypoints_3d = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])

    def estimate(self, image, K, roi=None):
        from kdfvote.pipeline import Pose

        return Pose(
            np.eye(3), np.array([0, 0, 500.0]), np.zeros((4, 2)), np.ones(4), None, np.ones(4, bool)
        )


class TestCLI:
    def _err(self, capsys) -> list[str]:
        return capsys.readouterr().err.strip().splitlines()

    def test_missing_checkpoint_is_one_line(self, tmp_path, capsys):
        require("cv2")
        from kdfvote.cli import main

        rc = main(
            [
                "predict",
                str(tmp_path / "none.pt"),
                "x.png",
                "--K",
                "500,500,320,240",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        err = self._err(capsys)
        assert rc == 1 and len(err) == 1 and err[0].startswith("kdfvote: error:")
        assert "none.pt" in err[0] and "Traceback" not in err[0]

    def test_corrupt_checkpoint(self, tmp_path, capsys):
        require("cv2")
        require("torch")
        from kdfvote.cli import main

        (tmp_path / "bad.pt").write_bytes(b"\x00" * 100)
        rc = main(
            [
                "predict",
                str(tmp_path / "bad.pt"),
                "x.png",
                "--K",
                "500,500,320,240",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        err = self._err(capsys)
        assert rc == 1 and "bad.pt" in err[0] and "readable" in err[0]

    @pytest.mark.parametrize("k", ["{not json", "1,2,3", '{"cam_K": [1, 2]}', "0,500,320,240"])
    def test_bad_K_is_a_usage_error(self, tmp_path, capsys, k):
        require("cv2")
        from kdfvote.cli import main

        if k.startswith("{"):
            (tmp_path / "k.json").write_text(k)
            k = str(tmp_path / "k.json")
        assert main(["predict", "x.pt", "x.png", "--K", k, "--out", str(tmp_path / "o")]) == 2
        err = self._err(capsys)
        assert len(err) == 1 and err[0].startswith("kdfvote: error: --K")

    def test_debug_shows_the_traceback(self, tmp_path, capsys):
        require("cv2")
        from kdfvote.cli import main

        rc = main(
            [
                "predict",
                str(tmp_path / "none.pt"),
                "x.png",
                "--K",
                "500,500,320,240",
                "--out",
                str(tmp_path / "o"),
                "--debug",
            ]
        )
        assert rc == 1 and "Traceback" in capsys.readouterr().err

    def test_usage_errors_exit_2(self, capsys):
        from kdfvote.cli import main

        assert main(["nope"]) == 2
        assert main(["demo", "--sigma", "abc"]) == 2
        err = self._err(capsys)
        assert len(err) == 2 and all(e.startswith("kdfvote: error:") for e in err)

    def test_train_out_under_a_file(self, tmp_path, capsys):
        require("torch")
        require("torchvision")
        from kdfvote.cli import main

        (tmp_path / "f").write_text("x")
        rc = main(["train", "--out", str(tmp_path / "f" / "run"), "--no-progress"])
        err = self._err(capsys)
        assert rc in (1, 2) and err[0].startswith("kdfvote: error:") and "out" in err[0]

    def test_predict_keeps_what_succeeded(self, tmp_path, capsys, monkeypatch):
        cv2 = require("cv2")
        import kdfvote.pipeline as P

        monkeypatch.setattr(
            P.PoseEstimator, "from_checkpoint", classmethod(lambda cls, *a, **k: FakeEstimator())
        )
        from kdfvote.cli import main

        good = tmp_path / "good.png"
        cv2.imwrite(str(good), np.zeros((48, 64, 3), np.uint8))
        (tmp_path / "bad.png").write_bytes(b"not a png")
        out = tmp_path / "o"
        rc = main(
            [
                "predict",
                "ck.pt",
                str(good),
                str(tmp_path / "bad.png"),
                str(tmp_path / "missing.png"),
                "--K",
                "500,500,32,24",
                "--out",
                str(out),
            ]
        )
        assert rc == 1
        poses = json.loads((out / "poses.json").read_text())
        assert poses[str(good)]["t"] == [0, 0, 500.0]
        assert "error" in poses[str(tmp_path / "bad.png")]
        assert "error" in poses[str(tmp_path / "missing.png")]
        assert (out / "good_pose.png").exists()
