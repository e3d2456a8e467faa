"""The amodal head: ``KDFNet(amodal=True)`` predicts each object's whole silhouette, hidden parts
included; training renders it (``ObjectCrops`` items' ``amodal``, ``kdfvote train --amodal``),
the ONNX export carries it, and the estimator's silhouette fit lets what it adds to the mask hide
the object."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import require

torch = require("torch")

from kdfvote.checkpoint import save_checkpoint  # noqa: E402
from kdfvote.model import KDFNet, load_model  # noqa: E402
from kdfvote.prediction import Prediction  # noqa: E402

LITE = {"backbone": "efficientnet-lite0", "decoder": {"width": 32}}


def _net(amodal: bool, objects: int = 2, seed: int = 0) -> KDFNet:
    torch.manual_seed(seed)
    ids = [3, 7][:objects] if objects > 1 else None
    return KDFNet(4, num_objects=objects, obj_ids=ids, amodal=amodal, **LITE).eval()


def _images(n: int = 2, size: int = 64) -> np.ndarray:
    return np.random.default_rng(5).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def _save(net: KDFNet, path) -> str:
    kp = np.random.default_rng(1).normal(0, 30, (net.num_objects, 4, 3))
    return save_checkpoint(
        path, net, input_size=(64, 64), keypoints_3d=kp if net.num_objects > 1 else kp[0]
    )


def test_the_head_gives_each_object_its_channel():
    net = _net(True)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        whole = net(x)["amodal"]
        chosen = net(x, torch.tensor([1, 0]))["amodal"]
    assert whole.shape == (2, 2, 64, 64) and chosen.shape == (2, 1, 64, 64)
    torch.testing.assert_close(chosen[0, 0], whole[0, 1])
    torch.testing.assert_close(chosen[1, 0], whole[1, 0])
    assert net.model_args["amodal"] is True
    assert "amodal" not in _net(False).model_args
    p = net.predict_fields(_images(), obj_id=7, bf16=False)
    assert p.amodal.shape == (2, 64, 64) and 0 <= p.amodal.min() <= p.amodal.max() <= 1
    assert _net(False).predict_fields(_images(), obj_id=7, bf16=False).amodal is None
    with pytest.raises(TypeError, match="amodal: expected a bool"):
        KDFNet(4, amodal="yes", **LITE)


@pytest.mark.parametrize("objects", [1, 2])
def test_from_weights_without_it_the_head_starts_as_the_segmentation(tmp_path, objects):
    """Loaded from a network without the head, the amodal logit of object o is the
    segmentation's logit of o less the background's (a single object: its mask logit), so that
    training starts from the seen silhouette."""
    path = _save(_net(False, objects), tmp_path / "plain.pt")
    net = KDFNet(4, num_objects=objects, obj_ids=[3, 7][:objects] if objects > 1 else None,
                 amodal=True, pretrained=path, **LITE).eval()  # fmt: skip
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        out = net(x)
    z = out["mask"]
    want = z[:, 1:] - z[:, :1] if objects > 1 else z
    torch.testing.assert_close(out["amodal"], want, atol=1e-4, rtol=1e-4)
    fresh = _net(True, objects, seed=3)
    with torch.no_grad():
        assert not torch.allclose(fresh(x)["amodal"], fresh(x)["mask"][:, -objects:])


def test_a_checkpoint_and_its_onnx_export_keep_it(tmp_path):
    require("onnxruntime")
    from kdfvote.export import OnnxKDFNet, export_onnx

    net = _net(True)
    path = _save(net, tmp_path / "amodal.pt")
    back = load_model(path)
    assert back.amodal is True
    images = _images()
    a = net.predict_fields(images, obj_id=3, bf16=False)
    b = back.predict_fields(images, obj_id=3, bf16=False)
    np.testing.assert_array_equal(a.amodal, b.amodal)
    onnx = OnnxKDFNet(export_onnx(path, tmp_path / "amodal.onnx"), num_threads=1)
    for o in (3, 7):
        c = onnx.predict_fields(images, obj_id=o)
        np.testing.assert_allclose(
            c.amodal, net.predict_fields(images, obj_id=o, bf16=False).amodal, atol=1e-4
        )
    plain = OnnxKDFNet(export_onnx(_save(_net(False), tmp_path / "p.pt"), tmp_path / "p.onnx"))
    assert plain.predict_fields(images, obj_id=3).amodal is None


def test_training_crops_hold_the_whole_silhouette():
    """Each crop's ``amodal`` is the object rendered alone: all of its seen pixels and, where
    something is in front, more."""
    require("cv2")
    from test_object_crops import box_mesh

    from kdfvote.data.object_crops import ObjectCrops
    from kdfvote.data.render import render

    meshes = {3: box_mesh(60, 40, 30), 7: box_mesh(30, 30, 90, (0.2, 0.6, 0.9))}
    kps = {i: m.vertices[:4] for i, m in meshes.items()}
    ds = ObjectCrops(meshes, kps, 12, size=64, distance=(400, 600), occluders=(1, 2), seed=4)
    hidden = 0
    for i in range(len(ds)):
        it = ds[i]
        assert it["amodal"].dtype == bool and it["amodal"].shape == it["mask"].shape
        assert not (it["mask"] & ~it["amodal"]).any(), "every seen pixel is in the silhouette"
        alone = render(meshes[it["obj_id"]], (it["R"], it["t"]), it["K"], 64, 64).mask(0)
        assert (alone != it["amodal"]).mean() < 0.002
        hidden += int((it["amodal"] & ~it["mask"]).sum() > 20)
    assert hidden >= 3, "some crops have their object partly hidden"


def test_amodal_training_needs_rendered_meshes():
    from kdfvote.training import TrainConfig

    with pytest.raises(ValueError, match="amodal: needs dataset 'mesh'"):
        TrainConfig(dataset="toy", amodal=True).validate()
    with pytest.raises(ValueError, match="amodal: expected true or false"):
        TrainConfig(dataset="toy", amodal="yes").validate()


def test_what_the_amodal_head_adds_to_the_mask_may_be_hidden():
    """A network whose mask has lost a third of the object to something it has no class for,
    and whose amodal head sees all of it: the estimator fits the pose to the mask with that
    third as pixels that may hide the object (fit_pose's pose so), not counted against it."""
    from test_estimator import _fake_network

    from kdfvote.data.toy import SwabDataset, swab_mesh
    from kdfvote.pipeline import PoseEstimator
    from kdfvote.silhouette import fit_pose

    item = SwabDataset(1, seed=8080)[0]
    net = _fake_network(item)
    whole = item["mask"].astype(np.float32)
    seen = whole.copy()
    ys, xs = np.nonzero(whole)
    seen[:, : int(np.percentile(xs, 33))] = 0.0  # the left third hidden
    plain = net.predict_fields

    def predict_fields(images, r=None, *, bf16=None):
        p = plain(images, r, bf16=bf16)
        return Prediction(p.distances, seen[None], p.t, None, None, whole[None])

    net.predict_fields = predict_fields
    est = PoseEstimator(net, mesh=swab_mesh(), keypoint_scale=1.08, silhouette_fit="pose")
    pose = est.estimate(item["image"], item["K"])
    start = est.with_mesh(None).estimate(item["image"], item["K"])
    hidden = (whole > 0.5) & ~(seen > 0.5)
    want = fit_pose(swab_mesh(), start.R, start.t, item["K"], seen > 0.5, hidden)
    np.testing.assert_allclose(pose.t, want.t, rtol=1e-12)
    np.testing.assert_allclose(pose.R, want.R, atol=1e-12)
    assert pose.silhouette_iou == want.iou
    blind = fit_pose(swab_mesh(), start.R, start.t, item["K"], seen > 0.5)
    assert not np.allclose(blind.t, want.t), "without the head the hidden third counts"


def test_weights_with_the_head_into_a_network_without_it_warn(tmp_path):
    path = _save(_net(True), tmp_path / "amodal.pt")
    with pytest.warns(UserWarning, match="has an amodal head"):
        KDFNet(4, num_objects=2, obj_ids=[3, 7], pretrained=path, **LITE)
