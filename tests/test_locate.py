"""Finding objects in a whole frame (kdfvote.locate, PoseEstimator.find / find_all): the
windows, the rules on a stand-in network whose segmentation is known, and the shipped LM-O model
on rendered frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kdfvote.locate import Found, find_objects, window_sides, windows

from conftest import require, require_data

RED = np.array([220, 30, 30], np.uint8)
BLUE = np.array([30, 30, 220], np.uint8)


class ColourNet:
    """A stand-in: object 7 is the red pixels, object 9 the blue ones (probability 0.95)."""

    obj_ids = [7, 9]

    def __init__(self):
        self.calls = 0
        self.crops = 0

    def predict_classes(self, images, *, bf16=None):
        x = np.asarray(images).astype(np.float32)
        self.calls += 1
        self.crops += len(x)
        red = (x[..., 0] > 150) & (x[..., 2] < 100)
        blue = (x[..., 2] > 150) & (x[..., 0] < 100)
        p = np.full((len(x), 3) + x.shape[1:3], 0.025, np.float32)
        p[:, 0] = 0.95
        for c, m in ((1, red), (2, blue)):
            p[:, c][m] = 0.95
            p[:, 0][m] = 0.025
        return p


def _frame(w=640, h=480, seed=0):
    """Grey noise, nothing red or blue."""
    rng = np.random.default_rng(seed)
    return rng.integers(90, 140, (h, w, 3)).astype(np.uint8)


def _box_iou(a, b):
    ax0, ay0, aw, ah = a
    bx0, by0, bw, bh = b
    ix = max(0.0, min(ax0 + aw, bx0 + bw) - max(ax0, bx0))
    iy = max(0.0, min(ay0 + ah, by0 + bh) - max(ay0, by0))
    return ix * iy / (aw * ah + bw * bh - ix * iy)


class TestWindows:
    def test_sides_from_sizes_and_distances(self):
        # the largest object near, half the smallest far, times the crop's margin 1.3
        sides = window_sides((640, 480), 500.0, [100.0, 200.0], (500.0, 1000.0), min_side=10)
        assert sides[0] == pytest.approx(1.3 * 500 * 200 / 500)
        assert sides[-1] >= 1.3 * 500 * 0.5 * 100 / 1000
        assert sides[-1] / 1.5 < 1.3 * 500 * 0.5 * 100 / 1000
        assert np.allclose(np.array(sides[:-1]) / np.array(sides[1:]), 1.5)

    def test_sides_clipped_to_the_frame(self):
        sides = window_sides((640, 480), 5000.0, [300.0], (100.0, 5000.0))
        assert sides[0] == 640 and sides[-1] >= 80  # a sixth of the shorter side
        assert window_sides((640, 480), 500.0)[0] == 640  # no sizes: from the longer side

    @pytest.mark.parametrize(
        "kw, match",
        [
            ({"image_size": (0, 480)}, "image_size"),
            ({"focal": float("nan")}, "focal"),
            ({"focal": -1.0}, "focal"),
            ({"min_side": 0}, "min_side"),
            ({"object_sizes": [1.0], "distances": (5.0, 1.0)}, "distances"),
        ],
    )
    def test_sides_bad_input(self, kw, match):
        args = {"image_size": (640, 480), "focal": 500.0, **kw}
        with pytest.raises(ValueError, match=match):
            window_sides(**args)

    @pytest.mark.parametrize("size", [(640, 480), (333, 517), (100, 100)])
    def test_every_pixel_is_in_a_window_of_every_side(self, size):
        w, h = size
        sides = [300.0, 120.0, 45.5]
        wins = windows(size, sides, overlap=0.4)
        for s in sides:
            cover = np.zeros((h, w), bool)
            for x0, y0, side in wins:
                if side != s:
                    continue
                xa, ya = max(0, math.floor(x0)), max(0, math.floor(y0))
                cover[ya : math.ceil(y0 + side), xa : math.ceil(x0 + side)] = True
            assert cover.all()

    def test_a_window_larger_than_the_frame_is_centred(self):
        ((x0, y0, s),) = windows((200, 100), [300.0])
        assert (x0, y0, s) == (-50.0, -100.0, 300.0)

    def test_windows_bad_input(self):
        with pytest.raises(ValueError, match="overlap"):
            windows((64, 64), [32.0], overlap=1.0)
        with pytest.raises(ValueError, match="sides"):
            windows((64, 64), [0.0])


class TestFindObjects:
    @pytest.mark.parametrize(
        "box", [(300, 200, 80, 60), (10, 12, 150, 150), (500, 380, 120, 90), (200, 100, 45, 70)]
    )
    def test_boxes_a_patch(self, box):
        img = _frame()
        x, y, w, h = box
        img[y : y + h, x : x + w] = RED
        net = ColourNet()
        sides = window_sides((640, 480), 500.0, min_side=60)
        found = find_objects(net, img, sides, (128, 128))
        assert set(found) == {7}
        f = found[7]
        assert isinstance(f, Found) and f.obj_id == 7 and 0.9 <= f.score <= 1.0
        # the patch's pixels span x .. x + w - 1: the box to within a pixel of the window's scale
        assert np.allclose(f.box, (x, y, w - 1, h - 1), atol=2.5)

    def test_each_object_its_own_box(self):
        img = _frame()
        img[50:150, 60:140] = RED
        img[300:420, 400:560] = BLUE
        found = find_objects(ColourNet(), img, [320.0, 213.3, 142.2, 94.8], (128, 128))
        assert set(found) == {7, 9}
        assert _box_iou(found[7].box, (60, 50, 79, 99)) > 0.9
        assert _box_iou(found[9].box, (400, 300, 159, 119)) > 0.9
        only = find_objects(ColourNet(), img, [320.0, 213.3], (128, 128), obj_ids=[9])
        assert set(only) == {9}

    def test_nothing_there(self):
        assert find_objects(ColourNet(), _frame(), [320.0, 160.0], (128, 128)) == {}

    def test_too_small_for_any_window_is_not_found(self):
        img = _frame()
        img[200:204, 300:304] = RED  # 16 px: under min_area of the smallest window
        assert find_objects(ColourNet(), img, [320.0, 160.0], (128, 128)) == {}

    def test_no_refine_keeps_the_scan_window(self):
        img = _frame()
        img[200:260, 300:380] = RED
        net = ColourNet()
        f = find_objects(net, img, [160.0], (128, 128), refine=False)[7]
        x0, y0, s = f.window
        assert s == 160.0 and x0 <= 300 and x0 + s >= 380 and y0 <= 200 and y0 + s >= 260
        n_windows = len(windows((640, 480), [160.0]))
        assert net.crops == n_windows  # no second look
        find_objects(net, img, [160.0], (128, 128))
        assert net.crops == 2 * n_windows + 1

    @pytest.mark.parametrize(
        "kw, match",
        [
            ({"image": np.zeros((10, 10), np.uint8)}, "image"),
            ({"image": np.zeros((10, 10, 3), np.float32)}, "image"),
            ({"input_size": (128, 96)}, "input_size"),
            ({"min_score": 0.2}, "min_score"),
            ({"min_area": 0.0}, "min_area"),
            ({"obj_ids": [8]}, "obj_ids"),
        ],
    )
    def test_bad_input(self, kw, match):
        args = {"image": _frame(64, 64), "sides": [32.0], "input_size": (128, 128), **kw}
        with pytest.raises(ValueError, match=match):
            find_objects(ColourNet(), **args)


# ------------------------------------------------------------------- the shipped LM-O model
LMO_K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


@pytest.fixture(scope="module")
def lmo():
    from kdfvote import PoseEstimator

    return PoseEstimator.pretrained("lmo", obj_id=5, num_threads=2)


@pytest.fixture(scope="module")
def rendered_frame():
    """A 640 x 480 frame of the can (obj 5) and the duck (obj 9), rendered from their meshes
    (generated here, not LM-O frames) over procedural clutter, with their visible boxes."""
    from kdfvote.data.backgrounds import random_background
    from kdfvote.data.mesh import load_mesh
    from kdfvote.data.render import render

    models = require_data("lmo", "models")
    meshes = [load_mesh(models / f"obj_{i:06d}.ply") for i in (5, 9)]
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # seen from above
    poses = [(Rx @ Rz, np.array([-120.0, 30.0, 800.0])), (Rx, np.array([150.0, -60.0, 700.0]))]
    res = render(meshes, poses, LMO_K, 640, 480, ambient=0.4)
    bg = random_background(np.random.default_rng(3), 640, 480, procedural=1.0)
    img = np.where(res.instance[..., None] > 0, res.rgb, bg).astype(np.uint8)
    boxes = {}
    for k, obj in enumerate((5, 9)):
        ys, xs = np.nonzero(res.instance == k + 1)
        boxes[obj] = (xs.min(), ys.min(), np.ptp(xs), np.ptp(ys))
    return img, boxes, poses


class TestShippedModel:
    def test_finds_both_objects(self, lmo, rendered_frame):
        img, boxes, _ = rendered_frame
        found = lmo.find_all(img, LMO_K)
        for obj, box in boxes.items():
            assert _box_iou(found[obj].box, box) > 0.6, (obj, found.get(obj), box)
        assert lmo.find(img, LMO_K) is found[5]
        assert lmo.for_object(9).find(img, LMO_K) is found[9]  # the same scan, shared

    def test_estimate_without_a_box_uses_the_found_one(self, lmo, rendered_frame):
        img, _, _ = rendered_frame
        box = lmo.find(img, LMO_K).box
        a = lmo.estimate(img, LMO_K)
        b = lmo.estimate(img, LMO_K, roi=box)
        assert np.allclose(a.keypoints_2d, b.keypoints_2d) and np.allclose(a.t, b.t)

    def test_nothing_to_find(self, lmo):
        black = np.zeros((480, 640, 3), np.uint8)
        assert lmo.find(black, LMO_K) is None
        with pytest.raises(ValueError, match="roi="):
            lmo.estimate(black, LMO_K)
        (entry,) = lmo.estimate_many([black], [LMO_K])
        assert isinstance(entry, ValueError) and "roi=" in str(entry)

    def test_bad_input(self, lmo):
        with pytest.raises(ValueError, match="image"):
            lmo.find_all(np.zeros((48, 64, 3), np.float32), LMO_K)
        with pytest.raises(ValueError, match="K"):
            lmo.find_all(np.zeros((48, 64, 3), np.uint8), np.eye(2))
        with pytest.raises(ValueError, match="uint8"):  # bad input raises, even in a batch
            lmo.estimate_many([np.zeros((48, 64, 3), np.float32)], [LMO_K])

    def test_a_window_network_does_not_scan(self):
        from kdfvote import PoseEstimator

        swab = PoseEstimator.pretrained("swab")
        with pytest.raises(ValueError, match="crop='window'"):
            swab.find_all(np.zeros((64, 64, 3), np.uint8), np.eye(3))


def test_class_probabilities_torch_and_onnx_agree(lmo, rendered_frame):
    require("onnxruntime")
    from kdfvote.export import OnnxKDFNet
    from kdfvote.weights import pretrained_path

    img, boxes, _ = rendered_frame
    crop = np.ascontiguousarray(img[:128, :128])
    p_torch = lmo.model.predict_classes(crop, bf16=False)
    p_onnx = OnnxKDFNet(pretrained_path("lmo", "onnx")).predict_classes(crop)
    assert p_torch.shape == p_onnx.shape == (1, 9, 128, 128)
    assert np.allclose(p_torch.sum(axis=1), 1.0, atol=1e-5)
    assert np.abs(p_torch - p_onnx).max() < 1e-3


def test_predictions_say_where_other_objects_are(lmo, rendered_frame):
    """``Prediction.others`` of a network of several objects: the probability of any other of
    its classes, the same from torch and ONNX; None for a network of one."""
    require("onnxruntime")
    from kdfvote.export import OnnxKDFNet
    from kdfvote.weights import pretrained_path

    img, _, _ = rendered_frame
    crop = np.ascontiguousarray(img[:128, :128])
    probs = lmo.model.predict_classes(crop, bf16=False)[0]
    o = lmo.model.obj_ids.index(5)
    pred = lmo.model.predict_fields(crop, bf16=False, obj_id=5)
    want = 1.0 - probs[0] - probs[1 + o]
    np.testing.assert_allclose(pred.others[0], np.clip(want, 0, 1), atol=1e-5)
    np.testing.assert_allclose(pred.mask[0], probs[1 + o], atol=1e-5)
    onnx = OnnxKDFNet(pretrained_path("lmo", "onnx")).predict_fields(crop, obj_id=5)
    assert np.abs(onnx.others - pred.others).max() < 1e-3
    from kdfvote import PoseEstimator

    swab = PoseEstimator.pretrained("swab", runtime="torch")
    assert swab.model.predict_fields(np.zeros((64, 64, 3), np.uint8)).others is None
