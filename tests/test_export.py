"""kdfvote export: ONNX (dynamic batch and size) run by onnxruntime equals torch; compact float16
weights load wherever a checkpoint does."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import require, require_data

torch = require("torch")
require("torchvision")
require("onnx")
require("onnxruntime")
require("cv2")

from kdfvote.checkpoint import save_checkpoint  # noqa: E402
from kdfvote.cli import main  # noqa: E402
from kdfvote.export import OnnxKDFNet, export_onnx, export_weights  # noqa: E402
from kdfvote.model import KDFNet  # noqa: E402
from kdfvote.pipeline import PoseEstimator  # noqa: E402

KP3D = np.array(
    [
        [-30.0, -20, 10],
        [25, -18, -5],
        [20, 30, 15],
        [-22, 28, -12],
        [0, 0, 40],
        [5, -35, -30],
        [35, 5, -20],
        [-35, 3, 25],
        [0.0, 0, 0],
    ]
)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(0)
    model = KDFNet(len(KP3D), r=8.0)
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    opt = torch.optim.AdamW(model.parameters())
    for prm in model.parameters():  # one step, so the checkpoint holds AdamW's moments
        prm.grad = torch.zeros_like(prm)
    opt.step()
    save_checkpoint(
        path,
        model,
        input_size=(64, 64),
        object_name="obj_000001",
        keypoints_3d=KP3D,
        config={"max_distance": 64.0},
        optimizer=opt,
        step=7,
    )
    return path


@pytest.fixture(scope="module")
def onnx_path(ckpt, tmp_path_factory):
    return export_onnx(ckpt, tmp_path_factory.mktemp("onnx") / "model.onnx")


class TestOnnx:
    def test_metadata_and_dynamic_shapes(self, ckpt, onnx_path):
        net = OnnxKDFNet(onnx_path, num_threads=1)
        assert net.num_keypoints == 9 and net.r == 8.0 and net.field == "distance"
        assert net.output_names == ["kdf", "mask"]
        meta = net.checkpoint_meta
        np.testing.assert_allclose(meta["object"]["keypoints_3d"], KP3D)
        assert meta["input_size"] == [64, 64] and meta["step"] == 7
        torch_net = KDFNet.from_checkpoint(ckpt)
        rng = np.random.default_rng(0)
        for shape in [(1, 64, 64), (2, 50, 70), (3, 33, 97)]:  # batch and size are dynamic
            images = rng.integers(0, 255, size=(*shape, 3), dtype=np.uint8)
            a = torch_net.predict_fields(images, bf16=False)
            b = net.predict_fields(images)
            assert b.t.shape == (shape[0], 9, *shape[1:]) and b.mask.shape == shape
            np.testing.assert_allclose(b.t, a.t, atol=1e-4)
            np.testing.assert_allclose(b.distances, a.distances, rtol=1e-4)
            np.testing.assert_allclose(b.mask, a.mask, atol=1e-5)

    def test_pose_equals_torch_within_1e_3_in_t(self, ckpt, onnx_path, monkeypatch):
        monkeypatch.setenv("KDFVOTE_BF16", "0")  # torch in float32, as onnxruntime
        from kdfvote.data.bop import read_image

        root = require_data("lmo")
        img = read_image(root / "test" / "000002" / "rgb" / "000003.png")
        K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
        # an untrained network: every pixel votes, so both backends give a pose to compare
        a = PoseEstimator.from_checkpoint(ckpt, mask_threshold=0.0)
        b = PoseEstimator.from_onnx(onnx_path, mask_threshold=0.0, num_threads=1)
        np.testing.assert_allclose(b.keypoints_3d, a.keypoints_3d)
        for roi in [(200, 100, 80, 90), (400, 250, 60, 40)]:
            pa, pb = a.estimate(img, K, roi=roi), b.estimate(img, K, roi=roi)
            assert np.abs(pa.t - pb.t).max() < 1e-3
            assert np.abs(pa.R - pb.R).max() < 1e-5
        many = b.estimate_many([img, img], [K, K], [(200, 100, 80, 90), (400, 250, 60, 40)])
        assert all(
            np.abs(m.t - a.estimate(img, K, roi=r).t).max() < 1e-3
            for m, r in zip(many, [(200, 100, 80, 90), (400, 250, 60, 40)], strict=True)
        )

    def test_direction_model_exports_its_field(self, tmp_path):
        torch.manual_seed(1)
        model = KDFNet(2, field="direction")
        save_checkpoint(tmp_path / "d.pt", model, input_size=(32, 32), keypoints_3d=KP3D[:2])
        net = OnnxKDFNet(export_onnx(tmp_path / "d.pt", tmp_path / "d.onnx"))
        assert net.field == "direction" and net.output_names == ["direction", "mask"]
        images = np.random.default_rng(1).integers(0, 255, size=(2, 40, 36, 3), dtype=np.uint8)
        a = KDFNet.from_checkpoint(tmp_path / "d.pt").predict_fields(images, bf16=False)
        b = net.predict_fields(images)
        assert b.distances is None and b.directions.shape == (2, 2, 2, 40, 36)
        np.testing.assert_allclose(b.directions, a.directions, atol=1e-4)

    def test_weights_are_stored_losslessly_compact(self, ckpt, onnx_path, tmp_path):
        """A weights file's int8 and float16 numbers stay int8 and float16 in the ONNX file
        (restored by Cast / Mul nodes onnxruntime folds at load): a third of the float32
        export's size, the same fields as torch's."""
        import onnx
        from onnx import TensorProto

        from kdfvote.export import compact_initializers
        from kdfvote.model import load_model

        w8 = export_weights(ckpt, tmp_path / "w8.pt", int8=True)
        out = export_onnx(w8, tmp_path / "w8.onnx")
        kinds = {t.data_type for t in onnx.load(out).graph.initializer}
        assert {TensorProto.INT8, TensorProto.FLOAT16} <= kinds
        assert out.stat().st_size < 0.4 * onnx_path.stat().st_size  # a float32 checkpoint's
        images = np.random.default_rng(3).integers(0, 255, size=(1, 64, 64, 3), dtype=np.uint8)
        a = load_model(w8).predict_fields(images, bf16=False)
        b = OnnxKDFNet(out).predict_fields(images)
        np.testing.assert_allclose(b.t, a.t, atol=1e-4)
        np.testing.assert_allclose(b.mask, a.mask, atol=1e-5)
        # float32 numbers that are neither stay float32: nothing is rounded
        proto = onnx.load(onnx_path)
        before = {t.name: t.data_type for t in proto.graph.initializer}
        counts = compact_initializers(proto)
        assert counts["int8"] == 0 and counts["float32"] > 0
        assert {t.name: t.data_type for t in proto.graph.initializer} == before

    def test_not_an_export(self, tmp_path):
        import onnx
        from onnx import TensorProto, helper

        g = helper.make_graph(
            [helper.make_node("Identity", ["image"], ["kdf"])],
            "g",
            [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1])],
            [helper.make_tensor_value_info("kdf", TensorProto.FLOAT, [1])],
        )
        # a released opset: onnx's default can be one that onnxruntime does not load yet
        model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
        onnx.save(model, tmp_path / "plain.onnx")
        with pytest.raises(ValueError, match="no kdfvote metadata"):
            OnnxKDFNet(tmp_path / "plain.onnx")


class TestWeightsOnly:
    def test_compact_float16_weights(self, ckpt, tmp_path):
        from kdfvote.model import load_model
        from kdfvote.weights import FORMAT

        out = export_weights(ckpt, tmp_path / "w16.pt")
        blob = torch.load(out, weights_only=True)
        assert blob["format"] == FORMAT and "optimizer" not in blob
        floats = [
            v
            for v in blob["tensors"].values()
            if not isinstance(v, tuple) and v.is_floating_point()
        ]
        assert floats and all(v.dtype == torch.float16 for v in floats)
        assert not any(isinstance(v, tuple) for v in blob["tensors"].values())  # no int8
        assert blob["tensors"]["stem.1.num_batches_tracked"].dtype == torch.int64
        assert out.stat().st_size < 0.3 * ckpt.stat().st_size  # no AdamW moments, half width
        meta = blob["meta"]
        np.testing.assert_allclose(meta["object"]["keypoints_3d"], KP3D)
        assert meta["r"] == 8.0 and meta["input_size"] == [64, 64]
        assert meta["config"] == {"max_distance": 64.0}
        # it loads as a float32 network whose outputs are the original's to fp16 precision
        a, b = KDFNet.from_checkpoint(ckpt), load_model(out)
        assert next(b.parameters()).dtype == torch.float32
        x = torch.rand(1, 3, 32, 32)
        with torch.no_grad():
            ta, tb = a(x)["kdf"], b(x)["kdf"]
        assert float((ta - tb).abs().max()) < 1e-2 * float(ta.abs().max())
        est = PoseEstimator.from_checkpoint(out)
        np.testing.assert_allclose(est.keypoints_3d, KP3D)
        small8 = export_weights(ckpt, tmp_path / "w8.pt", int8=True)
        assert small8.stat().st_size <= out.stat().st_size


class TestSlimWeights:
    """A shipped model's numbers once: the .pt keeps its metadata and reads the tensors its ONNX
    export holds from the .onnx beside it (the swab model's .pt: 19 MB -> 29 kB)."""

    def test_the_same_weights_from_a_fraction_of_the_file(self, ckpt, tmp_path):
        from kdfvote.model import load_model
        from kdfvote.weights import slim_weights

        pt = export_weights(ckpt, tmp_path / "m.pt", int8=True)
        full = load_model(pt).state_dict()
        size = pt.stat().st_size
        slim_weights(pt, export_onnx(pt, tmp_path / "m.onnx"))
        assert pt.stat().st_size < 0.02 * size
        slim = load_model(pt).state_dict()
        assert slim.keys() == full.keys()
        assert all(torch.equal(slim[k], full[k]) for k in full)
        slim_weights(pt, tmp_path / "m.onnx")  # again: nothing changes
        assert all(torch.equal(load_model(pt).state_dict()[k], full[k]) for k in full)

    def test_its_onnx_file_must_be_there_and_unchanged(self, ckpt, tmp_path):
        import onnx
        from onnx import numpy_helper

        from kdfvote.model import load_model
        from kdfvote.weights import slim_weights

        pt = export_weights(ckpt, tmp_path / "m.pt", int8=True)
        onnx_path = export_onnx(pt, tmp_path / "m.onnx")
        slim_weights(pt, onnx_path)
        proto = onnx.load(onnx_path)
        init = next(t for t in proto.graph.initializer if t.name.endswith("__int8"))
        a = numpy_helper.to_array(init).copy()
        a.flat[0] = -a.flat[0] if a.flat[0] else 1  # one weight changed
        init.CopyFrom(numpy_helper.from_array(a, init.name))
        onnx.save(proto, onnx_path)
        with pytest.raises(ValueError, match="corrupted"):
            load_model(pt)
        onnx_path.unlink()
        with pytest.raises(ValueError, match="m.onnx beside it"):
            load_model(pt)


class TestCli:
    def test_export_both(self, ckpt, tmp_path, capsys):
        argv = [
            "export",
            str(ckpt),
            "--onnx",
            str(tmp_path / "m.onnx"),
            "--weights-only",
            str(tmp_path / "m.pt"),
        ]
        assert main(argv) == 0
        assert (tmp_path / "m.onnx").stat().st_size > 0 and (tmp_path / "m.pt").exists()
        assert "wrote" in capsys.readouterr().out
        assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx", "m.pt"]  # no temp files

    def test_predict_and_eval_run_the_onnx_model(self, ckpt, onnx_path, tmp_path, monkeypatch):
        monkeypatch.setenv("KDFVOTE_BF16", "0")
        root = require_data("lmo")
        img = sorted((root / "test" / "000002" / "rgb").glob("*.png"))[0]
        k = "572.4114,573.57043,325.2611,242.04899"
        outs = {}
        for name, model in (("torch", ckpt), ("onnx", onnx_path)):
            out = tmp_path / name
            argv = [
                "predict",
                str(model),
                str(img),
                "--K",
                k,
                "--out",
                str(out),
                "--roi",
                "200,100,80,90",
            ]
            assert main(argv) == 0
            (outs[name],) = json.loads((out / "poses.json").read_text()).values()
        assert ("error" in outs["torch"]) == ("error" in outs["onnx"])
        if "error" not in outs["torch"]:
            assert np.abs(np.subtract(outs["torch"]["t"], outs["onnx"]["t"])).max() < 1e-3
        stem = tmp_path / "ev"
        assert (
            main(
                [
                    "eval",
                    str(onnx_path),
                    "--bop",
                    str(root),
                    "--limit",
                    "1",
                    "--out",
                    str(stem),
                    "--no-progress",
                ]
            )
            == 0
        )
        recs = json.loads((tmp_path / "ev.records.json").read_text())
        assert len(recs) == 1 and recs[0]["obj_id"] == 1  # the object from the ONNX metadata

    def test_export_needs_an_output(self, ckpt, capsys):
        assert main(["export", str(ckpt)]) != 0
        assert "--onnx" in capsys.readouterr().err
