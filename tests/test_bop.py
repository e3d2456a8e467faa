"""kdfvote.data.bop: the BOP reader, on the real LM-O sample and on a tiny synthetic dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import require, require_data

cv2 = require("cv2")
require("trimesh")

from kdfvote.data.bop import BOPDataset  # noqa: E402

LMO_OBJECTS = [1, 5, 6, 8, 9, 10, 11, 12]


@pytest.fixture(scope="module")
def lmo():
    return BOPDataset(require_data("lmo"), split="test")


@pytest.fixture(scope="module")
def lmo_rendered(lmo):
    """Every frame's rendered masks and boxes next to scene_gt_info (rendered once)."""
    rows = []
    for s, im in lmo.frames:
        fr = lmo._rendered(s, im)
        for g, gi in enumerate(lmo._info[s][im]):
            rows.append(
                {
                    "bbox": fr["bbox"][g],
                    "bbox_gt": np.asarray(gi["bbox_obj"], float),
                    "px_all": int(fr["px_count_all"][g]),
                    "px_all_gt": gi["px_count_all"],
                    "visib": fr["mask_visib"][g].sum() / max(int(fr["px_count_all"][g]), 1),
                    "visib_gt": gi["visib_fract"],
                }
            )
    return rows


class TestLMO:
    def test_index(self, lmo):
        assert len(lmo) == 756  # 100 frames, 7-8 annotated objects each
        assert lmo.obj_ids == LMO_OBJECTS
        assert lmo.scene_ids == [2]
        assert len(lmo.frames) == 100

    def test_item(self, lmo):
        it = lmo[0]
        assert it["image"].shape == (480, 640, 3) and it["image"].dtype == np.uint8
        raw = cv2.imread(str(require_data("lmo", "test", "000002", "rgb", "000003.png")))
        np.testing.assert_array_equal(it["image"], raw[..., ::-1])
        assert (it["scene_id"], it["im_id"], it["gt_id"], it["obj_id"]) == (2, 3, 0, 1)
        np.testing.assert_allclose(it["t"], [161.68945982, -113.74032768, 1112.83112737])
        np.testing.assert_allclose(it["R"] @ it["R"].T, np.eye(3), atol=1e-3)  # as annotated
        np.testing.assert_allclose(it["K"][0], [572.4114, 0.0, 325.2611])
        np.testing.assert_array_equal(it["bbox"], [388, 164, 34, 45])
        assert it["visib_fract"] == pytest.approx(0.19964507542147295)
        for k in ("mask", "mask_visib"):
            assert it[k].shape == (480, 640) and it[k].dtype == np.bool_
        assert not np.any(it["mask_visib"] & ~it["mask"])
        assert it["mask_visib"].sum() < 0.5 * it["mask"].sum()  # the ape is mostly hidden here

    def test_bbox_obj_within_3px(self, lmo_rendered):
        err = np.array([np.abs(r["bbox"] - r["bbox_gt"]).max() for r in lmo_rendered])
        print(f"\nbbox_obj |diff| px: mean {err.mean():.2f} max {err.max():.0f} (n={len(err)})")
        assert err.max() <= 3

    def test_silhouette_area(self, lmo_rendered):
        rel = np.array([abs(r["px_all"] - r["px_all_gt"]) / r["px_all_gt"] for r in lmo_rendered])
        print(f"\npx_count_all rel diff: mean {rel.mean():.4f} max {rel.max():.4f}")
        assert rel.mean() < 0.01 and rel.max() < 0.05

    def test_visib_fract_close(self, lmo_rendered):
        d = np.array([r["visib"] - r["visib_gt"] for r in lmo_rendered])
        a = np.abs(d)
        print(
            f"\nvisib_fract |diff|: mean {a.mean():.3f} median {np.median(a):.3f} "
            f"max {a.max():.3f}; signed mean {d.mean():+.3f} (unannotated occluders)"
        )
        # only annotated objects occlude in the render: ours may be higher, rarely lower
        assert np.median(a) < 0.08 and a.mean() < 0.15
        assert np.mean(d < -0.05) < 0.05

    def test_models(self, lmo):
        pts = lmo.model_points(1)
        assert pts.shape == (2825, 3)  # models_eval, not the 5841-vertex rendering model
        assert lmo.mesh(1).vertices.shape == (5841, 3)
        assert lmo.mesh(1) is lmo.mesh(1) and lmo.model_points(1) is pts
        assert lmo.diameter(1) == pytest.approx(102.099)
        assert len(lmo.symmetries(10)) >= 1 and lmo.symmetries(1) == []
        assert lmo.symmetries(10)[0].shape == (4, 4)

    def test_bop19_targets(self, lmo):
        ds = BOPDataset(require_data("lmo"), targets="test_targets_bop19.json")
        assert len(ds) == 717
        targets = json.loads(require_data("lmo", "test_targets_bop19.json").read_text())
        want = {(t["scene_id"], t["im_id"], t["obj_id"]): t["inst_count"] for t in targets}
        got: dict = {}
        for i in range(len(ds)):
            s, im, g = ds.key(i)
            k = (s, im, ds._gt[s][im][g]["obj_id"])
            got[k] = got.get(k, 0) + 1
        assert got == want

    def test_without_masks(self):
        ds = BOPDataset(require_data("lmo"), masks=False)
        it = ds[0]
        assert "mask" not in it and "mask_visib" not in it
        np.testing.assert_array_equal(it["bbox"], [388, 164, 34, 45])  # from scene_gt_info
        assert not ds._frames[(2, 3)].get("mask")

    def test_filters(self):
        ds = BOPDataset(require_data("lmo"), obj_ids=[5, 9])
        assert {ds.key(i)[0] for i in range(len(ds))} == {2}
        assert ds.obj_ids == [5, 9] and len(ds) > 100
        assert len(BOPDataset(require_data("lmo"), scene_ids=[2])) == 756


def _write_ply(path, a=20.0):
    v = [[x, y, z] for x in (-a, a) for y in (-a, a) for z in (-a, a)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [t for p, q, r, s in quads for t in ((p, q, r), (p, r, s))]
    lines = [
        "ply",
        "format ascii 1.0",
        "element vertex 8",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "element face 12",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [f"{x} {y} {z} 200 100 50" for x, y, z in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def tiny(tmp_path):
    """A BOP folder with one scene, one frame, two cubes (one in front of the other)."""
    (tmp_path / "models").mkdir()
    _write_ply(tmp_path / "models" / "obj_000001.ply")
    _write_ply(tmp_path / "models" / "obj_000002.ply", 10.0)
    (tmp_path / "models" / "models_info.json").write_text(
        json.dumps({"1": {"diameter": 69.28}, "2": {"diameter": 34.64}})
    )
    d = tmp_path / "test" / "000001"
    (d / "rgb").mkdir(parents=True)
    cv2.imwrite(str(d / "rgb" / "000007.png"), np.full((120, 160, 3), 50, np.uint8))
    eye = np.eye(3).reshape(-1).tolist()
    gt = {
        "7": [
            {"cam_R_m2c": eye, "cam_t_m2c": [0, 0, 400], "obj_id": 1},
            {"cam_R_m2c": eye, "cam_t_m2c": [5, 0, 300], "obj_id": 2},
        ]
    }
    (d / "scene_gt.json").write_text(json.dumps(gt))
    cam = {"7": {"cam_K": [200, 0, 79.5, 0, 200, 59.5, 0, 0, 1], "depth_scale": 1.0}}
    (d / "scene_camera.json").write_text(json.dumps(cam))
    return tmp_path


class TestTiny:
    def test_rendered_masks(self, tiny):
        ds = BOPDataset(tiny)
        assert len(ds) == 2
        big, small = ds[0], ds[1]
        assert not np.any(big["mask_visib"] & small["mask_visib"])
        assert np.all(small["mask_visib"] == small["mask"])  # in front: fully visible
        np.testing.assert_array_equal(big["mask_visib"], big["mask"] & ~small["mask"])
        # front face of the 40 mm cube at 380 mm: half-width 20 * 200 / 380 = 10.5 px
        x, y, w, h = big["bbox"]
        assert w == pytest.approx(2 * 20 * 200 / 380, abs=1.5) and h == pytest.approx(w, abs=1)
        assert "visib_fract" not in big
        np.testing.assert_array_equal(big["image"], 50)

    def test_mask_files_win(self, tiny):
        d = tiny / "test" / "000001"
        for sub in ("mask", "mask_visib"):
            (d / sub).mkdir()
            for g in range(2):
                m = np.zeros((120, 160), np.uint8)
                m[g : g + 3, 10:20] = 255
                cv2.imwrite(str(d / sub / f"000007_{g:06d}.png"), m)
        it = BOPDataset(tiny)[1]
        assert it["mask"].sum() == 30 and it["mask"][1:4, 10:20].all()

    def test_missing_and_corrupt_files_name_the_file(self, tiny):
        d = tiny / "test" / "000001"
        (d / "scene_gt.json").write_text("{not json")
        with pytest.raises(ValueError, match="scene_gt.json"):
            BOPDataset(tiny)
        (d / "scene_gt.json").write_text(json.dumps({"7": [{"obj_id": 1}]}))
        with pytest.raises(ValueError, match="cam_R_m2c"):
            BOPDataset(tiny)
        (d / "scene_camera.json").unlink()
        with pytest.raises(FileNotFoundError, match="scene_camera.json"):
            BOPDataset(tiny)
        with pytest.raises(FileNotFoundError, match="nowhere"):
            BOPDataset(tiny / "nowhere")

    def test_missing_image_and_model(self, tiny):
        ds = BOPDataset(tiny)
        (tiny / "test" / "000001" / "rgb" / "000007.png").write_bytes(b"not a png")
        with pytest.raises(ValueError, match="000007.png"):
            ds[0]
        (tiny / "test" / "000001" / "rgb" / "000007.png").unlink()
        with pytest.raises(FileNotFoundError, match="000007.png"):
            BOPDataset(tiny)[0]
        (tiny / "models" / "obj_000002.ply").unlink()
        with pytest.raises(FileNotFoundError, match="obj_000002.ply"):
            BOPDataset(tiny).mesh(2)
        with pytest.raises(IndexError):
            ds[5]


# --------------------------------------------- malformed BOP folders (from test_hardening.py)
@pytest.fixture
def bop(tmp_path):
    """A one-frame BOP folder: a 640x480 image, a cube, its camera."""
    from test_mesh import write_ply

    cv2 = require("cv2")
    require("trimesh")
    (tmp_path / "models").mkdir()
    write_ply(tmp_path / "models" / "obj_000001.ply")
    (tmp_path / "models" / "models_info.json").write_text(json.dumps({"1": {"diameter": 69.3}}))
    d = tmp_path / "test" / "000001"
    (d / "rgb").mkdir(parents=True)
    cv2.imwrite(str(d / "rgb" / "000000.png"), np.full((480, 640, 3), 50, np.uint8))
    gt = {"0": [{"cam_R_m2c": np.eye(3).ravel().tolist(), "cam_t_m2c": [0, 0, 400], "obj_id": 1}]}
    (d / "scene_gt.json").write_text(json.dumps(gt))
    cam = {"0": {"cam_K": [500, 0, 319.5, 0, 500, 239.5, 0, 0, 1]}}
    (d / "scene_camera.json").write_text(json.dumps(cam))
    return tmp_path


class TestMalformedFolders:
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


class TestImageAgreesWithCameraAndAnnotation:
    """An image whose size disagrees with camera.json, its cam_K or its annotation is an error
    naming the file, not frames read with the wrong camera."""

    def _write_image(self, bop, shape):
        cv2.imwrite(str(bop / "test" / "000001" / "rgb" / "000000.png"), np.zeros(shape, np.uint8))

    def test_camera_json_size(self, bop):
        (bop / "camera.json").write_text(json.dumps({"width": 640, "height": 480}))
        assert BOPDataset(bop)[0]["image"].shape == (480, 640, 3)
        self._write_image(bop, (240, 320, 3))  # the image resized by half
        with pytest.raises(ValueError, match=r"000000.png: image is 320x240, .*camera.json says"):
            BOPDataset(bop)[0]
        (bop / "camera.json").write_text(json.dumps({"width": 640.5, "height": 480}))
        with pytest.raises(ValueError, match="camera.json: width and height must be integers"):
            BOPDataset(bop)

    def test_principal_point_outside_the_image(self, bop):
        self._write_image(bop, (200, 300, 3))  # no camera.json: cam_K (cx 319.5, cy 239.5) tells
        with pytest.raises(ValueError, match=r"000000.png: image is 300x200, but its camera"):
            BOPDataset(bop)[0]

    def test_visible_box_outside_the_image(self, bop):
        d = bop / "test" / "000001"
        info = {"0": [{"bbox_obj": [0, 0, 10, 10], "bbox_visib": [600, 400, 30, 30]}]}
        (d / "scene_gt_info.json").write_text(json.dumps(info))
        assert BOPDataset(bop, masks=False)[0]["bbox_visib"].tolist() == [600, 400, 30, 30]
        info["0"][0]["bbox_visib"] = [600, 400, 100, 30]
        (d / "scene_gt_info.json").write_text(json.dumps(info))
        with pytest.raises(ValueError, match=r"scene_gt_info.json: image 0 instance 0 bbox_visib"):
            BOPDataset(bop, masks=False)[0]
        info["0"][0]["bbox_visib"] = [-1, -1, -1, -1]  # an invisible instance: not checked
        (d / "scene_gt_info.json").write_text(json.dumps(info))
        assert BOPDataset(bop, masks=False)[0]["bbox_visib"].tolist() == [-1, -1, -1, -1]


class TestIntegerArguments:
    @pytest.mark.parametrize("bad", [1.0, 1.5, 1 + 0j, None, True, np.array([1], object)])
    def test_ids_must_be_integers(self, bop, bad):
        ds = BOPDataset(bop, masks=False)
        for call in (
            lambda: ds.model_points(bad),  # 1.5 read object 1's model
            lambda: ds.mesh(bad),
            lambda: ds.diameter(bad),
            lambda: ds.camera(bad, 0),
            lambda: ds.camera(1, bad),
            lambda: ds.image_path(1, bad),
            lambda: ds.annotation(1, 0, bad),
            lambda: ds.key(bad),
            lambda: ds[bad],
        ):
            with pytest.raises(TypeError):
                call()
        with pytest.raises(TypeError, match="frame_cache"):
            BOPDataset(bop, frame_cache=bad)
        with pytest.raises(TypeError, match="obj_ids"):
            BOPDataset(bop, obj_ids=[bad])

    def test_annotation_is_public(self, bop):
        a = BOPDataset(bop).annotation(1, 0, 0)
        assert a["obj_id"] == 1 and a["t"].tolist() == [0, 0, 400]
        np.testing.assert_array_equal(a["R"], np.eye(3))

    def test_render_masks_size(self, bop):
        ds = BOPDataset(bop)
        with pytest.raises(TypeError, match="width"):
            ds.render_masks(1, 0, (640.0, 480))
        with pytest.raises(ValueError, match="size"):
            ds.render_masks(1, 0, 640)
        assert ds.render_masks(1, 0, (64, 48))["mask"].shape == (1, 48, 64)
