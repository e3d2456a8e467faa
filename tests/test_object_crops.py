"""Training crops from meshes over photographs: kdfvote.data.object_crops, kdfvote.data.backgrounds,
and ``kdfvote train --mesh`` end to end at a tiny size."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from conftest import DATA, require, require_data

cv2 = require("cv2")

from kdfvote.data.backgrounds import (  # noqa: E402
    OverBackgrounds,
    PhotoBackgrounds,
    random_background,
)
from kdfvote.data.mesh import Mesh  # noqa: E402
from kdfvote.data.object_crops import ObjectCrops, canonical_rotation, cluster_vertices  # noqa: E402
from kdfvote.geometry import project, random_rotation  # noqa: E402


def box_mesh(sx: float, sy: float, sz: float, color=(0.8, 0.2, 0.2)) -> Mesh:
    """A closed box (12 triangles) centred on the origin, in mm."""
    v = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)]) / 2
    f = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    return Mesh(v, f, np.tile(np.array(color, np.float32), (8, 1)))


@pytest.fixture(scope="module")
def two_boxes():
    meshes = {3: box_mesh(60, 40, 30), 7: box_mesh(30, 30, 90, (0.2, 0.6, 0.9))}
    corners = {i: m.vertices[:4] for i, m in meshes.items()}  # 4 keypoints each
    return meshes, corners


class TestObjectCrops:
    def test_items(self, two_boxes):
        meshes, kps = two_boxes
        ds = ObjectCrops(meshes, kps, 6, size=64, distance=(400, 600), seed=3)
        for i in range(6):
            it = ds[i]
            assert it["image"].shape == (64, 64, 3) and it["image"].dtype == np.uint8
            assert it["obj_id"] == [3, 7][i % 2] and it["obj_index"] == i % 2
            assert it["mask"].shape == it["seg"].shape == (64, 64)
            assert it["mask"].any(), "the object is visible"
            # the mask is exactly the object's class in the segmentation
            assert np.array_equal(it["mask"], it["seg"] == it["obj_index"] + 1)
            # keypoints project through the crop's camera
            want = project(kps[it["obj_id"]], it["K"], it["R"], it["t"])
            np.testing.assert_allclose(it["keypoints_2d"], want)
            A = np.vstack([it["crop"], [0, 0, 1]])
            np.testing.assert_allclose(it["K"], A @ ds.K)

    def test_reproducible_and_distinct(self, two_boxes):
        meshes, kps = two_boxes
        a = ObjectCrops(meshes, kps, 4, size=48, distance=(400, 600), seed=1)
        b = ObjectCrops(meshes, kps, 4, size=48, distance=(400, 600), seed=1)
        c = ObjectCrops(meshes, kps, 4, size=48, distance=(400, 600), seed=2)
        assert np.array_equal(a[2]["image"], b[2]["image"])
        assert not np.array_equal(a[2]["image"], c[2]["image"])

    def test_every_epoch_draws_new_scenes(self, two_boxes):
        """Epoch 0 is the indexed item; a later epoch renders another scene in its place, the same
        one each time it is asked for."""
        meshes, kps = two_boxes
        ds = ObjectCrops(meshes, kps, 4, size=48, distance=(400, 900), seed=1)
        assert np.array_equal(ds.draw(2)["image"], ds[2]["image"])
        later = [ds.draw(2, e) for e in (1, 2)]
        assert np.array_equal(later[0]["image"], ds.draw(2, 1)["image"])
        poses = [ds[2]["t"], later[0]["t"], later[1]["t"]]
        assert len({tuple(np.round(t, 6)) for t in poses}) == 3
        assert all(x["obj_id"] == ds[2]["obj_id"] for x in later)  # the objects stay interleaved
        with pytest.raises(ValueError, match="epoch"):
            ds.draw(2, -1)
        with pytest.raises(IndexError):
            ds.draw(4, 1)

    def test_crop_is_cut_around_the_visible_part(self, two_boxes):
        """box="visible": a partly hidden object's visible pixels fill the crop as a whole one's
        do (side = size / scale, centred), as a detector's box of what it sees is cut at test
        time; box="object" cuts around the whole model, which a hidden part leaves off-centre."""
        meshes, kps = two_boxes
        fit = {}
        for box in ("visible", "object"):
            ds = ObjectCrops(meshes, kps, 60, size=64, distance=(400, 600), crop_jitter=0.0,
                             occluders=(1, 2), box=box, seed=4)  # fmt: skip
            hidden = [it for it in (ds[i] for i in range(60)) if it["visib_fract"] < 0.9]
            assert len(hidden) >= 5
            x, y, w, h = np.array([it["bbox"] for it in hidden]).T
            side, centre = np.maximum(w, h) + 1, np.stack([x + w / 2, y + h / 2], 1)
            off = np.abs(centre - 31.5).max(axis=1)
            fit[box] = np.mean((side >= 64 / 1.5 - 2) & (side <= 64 / 1.1 + 2) & (off <= 1.5))
        # (a painted shape, an occluder of no class, cuts a few after the crop is chosen)
        assert fit["visible"] >= 0.85 and fit["object"] <= 0.6, fit

    def test_poses_come_from_the_stated_ranges(self, two_boxes):
        meshes, kps = two_boxes
        ds = ObjectCrops(meshes, kps, 40, size=32, distance=(700, 900), min_elevation_deg=30)
        for i in range(40):
            it = ds[i]
            assert 700 <= it["t"][2] <= 900
            # the optical axis (the camera's +z in the model frame) looks down at >= 30 deg
            elev = np.degrees(np.arcsin(-it["R"][2, 2]))
            assert elev >= 30 - 1e-6

    def test_inplane_range(self, two_boxes):
        """The model's +z stays within ``inplane_deg`` of the image's up: its projected direction
        (x right, y down) turns at most that far from (0, -1)."""
        meshes, kps = two_boxes
        turns = []
        for limit in (20.0, 180.0):
            ds = ObjectCrops(meshes, kps, 40, size=32, inplane_deg=limit, min_elevation_deg=10)
            up = np.array([ds[i]["R"][:2, 2] for i in range(40)])
            turns.append(np.degrees(np.abs(np.arctan2(up[:, 0], -up[:, 1]))))
        assert turns[0].max() <= 20 + 1e-6
        assert turns[1].max() > 90  # the default turns the camera all the way round

    def test_specular_highlights(self, two_boxes):
        """A highlight range renders the same scenes (poses, masks, keypoints, backgrounds) with
        brighter objects; the default (0, 0) is Lambert alone."""
        meshes, kps = two_boxes
        plain = ObjectCrops(meshes, kps, 6, size=48, distance=(400, 600), seed=4)
        off = ObjectCrops(meshes, kps, 6, size=48, distance=(400, 600), seed=4, specular=(0, 0))
        shiny = ObjectCrops(meshes, kps, 6, size=48, distance=(400, 600), seed=4, specular=(1, 1))
        brighter = 0
        for i in range(6):
            assert np.array_equal(plain[i]["image"], off[i]["image"])
            a, b = plain[i], shiny[i]
            for key in ("R", "t", "keypoints_2d", "mask", "seg"):
                np.testing.assert_array_equal(a[key], b[key])
            m, bg = a["mask"], a["seg"] == 0
            np.testing.assert_array_equal(a["image"][bg], b["image"][bg])
            assert (b["image"][m].astype(int) >= a["image"][m].astype(int) - 1).all()
            brighter += int(b["image"][m].astype(int).sum() > a["image"][m].astype(int).sum())
        assert brighter >= 5

    def test_bad_arguments(self, two_boxes):
        meshes, kps = two_boxes
        with pytest.raises(ValueError, match="meshes"):
            ObjectCrops({}, {}, 3)
        with pytest.raises(ValueError, match="keypoints_3d: expected one"):
            ObjectCrops(meshes, {3: kps[3]}, 3)
        with pytest.raises(ValueError, match="distance"):
            ObjectCrops(meshes, kps, 3, distance=(900, 100))
        with pytest.raises(TypeError, match="n: expected an integer"):
            ObjectCrops(meshes, kps, 3.0)
        with pytest.raises(ValueError, match="backgrounds"):
            ObjectCrops(meshes, kps, 3, backgrounds="/nonexistent/folder")
        for bad in ((0.5, 0.2), (0.0, 1.5), (-0.1, 0.3)):
            with pytest.raises(ValueError, match="specular: expected"):
                ObjectCrops(meshes, kps, 3, specular=bad)
        with pytest.raises(ValueError, match="box: expected 'visible' or 'object'"):
            ObjectCrops(meshes, kps, 3, box="amodal")
        ds = ObjectCrops(meshes, kps, 3)
        with pytest.raises(IndexError):
            ds[3]


def test_canonical_rotation_is_one_per_appearance():
    """Two poses that look the same under a 180 deg symmetry map to one rotation."""
    S = np.diag([-1.0, -1.0, 1.0])  # 180 deg about z
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = random_rotation(rng)
        a, b = canonical_rotation(R, [S]), canonical_rotation(R @ S, [S])
        np.testing.assert_allclose(a, b, atol=1e-12)
        assert np.trace(a) >= np.trace(R) - 1e-12


def test_cluster_vertices_keeps_the_shape():
    rng = np.random.default_rng(0)
    # a finely tessellated sphere
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=50.0)
    m = Mesh(np.asarray(sphere.vertices), np.asarray(sphere.faces), None)
    c = cluster_vertices(m, cells=24)
    assert len(c.faces) < len(m.faces) / 4
    r = np.linalg.norm(c.vertices, axis=1)
    assert np.all(np.abs(r - 50) < 50 / 24 * 2)
    assert c.faces.max() < len(c.vertices)
    del rng


class TestBackgrounds:
    def test_photos(self, tmp_path):
        rng = np.random.default_rng(0)
        for k in range(3):
            img = rng.integers(0, 255, (40 + 10 * k, 60, 3), dtype=np.uint8)
            cv2.imwrite(str(tmp_path / f"p{k}.jpg"), img)
        (tmp_path / "notes.txt").write_text("not an image")
        photos = PhotoBackgrounds(tmp_path)
        assert len(photos) == 3
        out = photos.sample(rng, 32, 24)
        assert out.shape == (24, 32, 3) and out.dtype == np.uint8
        assert out.std() > 5  # a photograph's window, not a flat fill

    def test_empty_or_missing_folder(self, tmp_path):
        with pytest.raises(ValueError, match="holds no image"):
            PhotoBackgrounds(tmp_path)
        with pytest.raises(ValueError, match="is not a folder"):
            PhotoBackgrounds(tmp_path / "nope")

    def test_fallback_is_procedural(self):
        rng = np.random.default_rng(1)
        out = [random_background(rng, 16, 16, None) for _ in range(8)]
        assert all(o.shape == (16, 16, 3) for o in out)

    def test_shared_photographs_load(self):
        folder = require_data("backgrounds")
        photos = PhotoBackgrounds(folder)
        assert len(photos) >= 100
        rng = np.random.default_rng(0)
        for _ in range(5):
            assert photos.sample(rng, 64, 48).shape == (48, 64, 3)


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("photos")
    rng = np.random.default_rng(3)
    for k in range(2):
        cv2.imwrite(str(folder / f"p{k}.png"), rng.integers(0, 255, (50, 70, 3), np.uint8))
    return PhotoBackgrounds(folder)


class TestOverBackgrounds:
    """The toy's swab scenes over varied backgrounds (``--dataset toy --backgrounds``)."""

    def test_object_kept_background_replaced(self, photos):
        from kdfvote.data.toy import SwabDataset

        swabs = SwabDataset(12, seed=4, size=64)
        over = OverBackgrounds(swabs, photos, seed=9)
        assert len(over) == 12 and over.K is swabs.K  # the wrapped set's attributes
        replaced = 0
        for a, b in zip(swabs.items(range(12)), over.items(range(12)), strict=True):
            m = a["mask"]
            assert np.array_equal(b["image"][m], a["image"][m])
            assert np.array_equal(b["keypoints_2d"], a["keypoints_2d"])
            replaced += int(b["image"][~m].any())
        assert replaced >= 9  # black is one background among many

    def test_reproducible_per_item(self, photos):
        from kdfvote.data.toy import SwabDataset

        over = OverBackgrounds(SwabDataset(6, seed=1, size=48), photos, seed=2)
        first = [it["image"] for it in over.items([5, 0, 3])]
        assert np.array_equal(over[0]["image"], first[1])
        assert np.array_equal(over[3]["image"], first[2])
        other = OverBackgrounds(SwabDataset(6, seed=1, size=48), photos, seed=3)
        assert not np.array_equal(other[0]["image"], over[0]["image"])

    def test_pickles_for_loader_workers(self, photos):
        import pickle

        from kdfvote.data.toy import SwabDataset

        over = OverBackgrounds(SwabDataset(4, size=32), photos)
        back = pickle.loads(pickle.dumps(over))
        assert np.array_equal(back[1]["image"], over[1]["image"])

    def test_bad_probabilities(self):
        from kdfvote.data.toy import SwabDataset

        with pytest.raises(ValueError, match="plain, procedural"):
            OverBackgrounds(SwabDataset(2, size=32), plain=0.9, procedural=0.2)

    def test_make_source(self, tmp_path):
        from kdfvote.training import TrainConfig
        from kdfvote.training.dataset import make_source

        cv2.imwrite(str(tmp_path / "p.png"), np.full((40, 40, 3), 200, np.uint8))
        config = TrainConfig(dataset="toy", dataset_size=4, input_size=32)
        assert not isinstance(make_source(config), OverBackgrounds)
        config = TrainConfig(
            dataset="toy", dataset_size=4, input_size=32, backgrounds=str(tmp_path)
        )
        assert isinstance(make_source(config), OverBackgrounds)


def test_lmo_meshes_in_crops():
    """The eight LM-O meshes over the shared photographs: the same crops the shipped model was
    trained on (at a small size here)."""
    require("torch")
    from kdfvote.training import TrainConfig
    from kdfvote.training.mesh_source import mesh_source

    models = require_data("lmo", "models")
    meshes = sorted(str(p) for p in models.glob("obj_*.ply"))[:2]
    cfg = TrainConfig(
        dataset="mesh",
        meshes=meshes,
        dataset_size=4,
        input_size=48,
        backgrounds=str(DATA / "backgrounds"),
        distance=[500.0, 1300.0],
    ).validate()
    ds = mesh_source(cfg)
    assert ds.obj_ids == [1, 5]
    assert (ds.occluders, ds.distractors, ds.min_visib) == ((0, 2), (0, 3), 0.3)
    busy = dataclasses.replace(cfg, occluders=[2, 2], distractors=[1, 5], min_visib=0.1)
    bds = mesh_source(busy)
    assert (bds.occluders, bds.distractors, bds.min_visib) == ((2, 2), (1, 5), 0.1)
    it = ds[1]
    assert it["obj_id"] == 5 and it["mask"].any()
    info = json.loads((models / "models_info.json").read_text())
    assert ds.meshes[5].diameter == pytest.approx(info["5"]["diameter"], rel=0.02)


def test_training_set_renders_new_scenes_each_epoch(two_boxes):
    """The training set reads ObjectCrops through ``draw``: epoch 1's sample 0 is another scene
    than epoch 0's, and a sample is the same whichever time it is loaded."""
    torch = require("torch")
    from kdfvote.training.dataset import KDFTrainingSet

    meshes, kps = two_boxes
    ds = KDFTrainingSet(ObjectCrops(meshes, kps, 2, size=48, seed=5), input_size=48, augment=False)
    first, again, later = ds[(0, 0)], ds[(0, 0)], ds[(1, 0)]
    assert torch.equal(first["kdf"], again["kdf"]) and torch.equal(first["image"], again["image"])
    assert not torch.equal(first["keypoints"], later["keypoints"])


def test_training_set_at_sensor_resolution(two_boxes):
    """``sensor_resolution``: a far object's crop (few sensor pixels, enlarged) comes softer, with
    the same fields and mask; a near one, shrunk from a finer view, comes as rendered."""
    torch = require("torch")
    from kdfvote.data.augment import crop_scale
    from kdfvote.training.dataset import KDFTrainingSet

    meshes, kps = two_boxes
    for distance, enlarged in (((2200, 2400), True), ((250, 260), False)):
        ds = ObjectCrops(meshes, kps, 2, size=64, distance=distance, seed=3)
        assert (crop_scale(ds[0]["crop"]) > 1.5) is enlarged
        plain = KDFTrainingSet(ds, input_size=64, augment=False)[0]
        camera = KDFTrainingSet(ds, input_size=64, augment=False, sensor_resolution=True)[0]
        for key in ("kdf", "mask"):
            assert torch.equal(plain[key], camera[key]), key
        detail = [np.abs(np.diff(x["image"].numpy(), axis=2)).mean() for x in (plain, camera)]
        if enlarged:
            assert detail[1] < 0.8 * detail[0]
        else:
            assert torch.equal(plain["image"], camera["image"])


def test_train_mesh_end_to_end(tmp_path):
    """`kdfvote train --mesh a.ply --mesh b.obj ...` trains one network for both, which then
    predicts each object's fields."""
    require("torch")
    import trimesh

    from kdfvote.cli import main
    from kdfvote.model import load_model

    a = trimesh.creation.box(extents=(0.06, 0.04, 0.03))  # metres: read as such
    b = trimesh.creation.cylinder(radius=0.02, height=0.09)
    a.export(tmp_path / "obj_000003.ply")
    b.export(tmp_path / "obj_000007.obj")
    bg = tmp_path / "bg"
    bg.mkdir()
    cv2.imwrite(str(bg / "room.png"), np.full((40, 50, 3), 90, np.uint8))
    out = tmp_path / "run"
    code = main(
        [
            "train", "--mesh", str(tmp_path / "obj_000003.ply"),
            "--mesh", str(tmp_path / "obj_000007.obj"),
            "--K", "572,573,160,120", "--size", "320x240", "--distance", "300,500",
            "--backgrounds", str(bg), "--inplane", "45",
            "--n", "8", "--input-size", "32", "--batch-size", "4",
            "--steps", "2", "--workers", "0", "--out", str(out), "--no-progress",
            "--sensor-resolution", "--occluders", "1,1", "--distractors", "0,4",
            "--min-visib", "0.1", "--specular", "0,0.5",
        ]
    )  # fmt: skip
    assert code == 0
    net = load_model(out / "checkpoint.pt")
    assert net.checkpoint_meta["config"]["sensor_resolution"] is True
    assert net.checkpoint_meta["config"]["occluders"] == [1, 1]
    assert net.checkpoint_meta["config"]["distractors"] == [0, 4]
    assert net.checkpoint_meta["config"]["min_visib"] == 0.1
    assert net.checkpoint_meta["config"]["specular"] == [0.0, 0.5]
    assert net.backbone_name == "efficientnet-lite0" and net.obj_ids == [3, 7]
    assert net.checkpoint_meta["config"]["pretrained"] == "imagenet"
    assert net.checkpoint_meta["config"]["inplane_deg"] == 45.0
    kp = np.asarray(net.checkpoint_meta["object"]["keypoints_3d"])
    assert kp.shape == (2, 9, 3)
    assert np.abs(kp[0]).max() == pytest.approx(np.linalg.norm([30, 20, 15]), rel=0.3)  # in mm
    p = net.predict_fields(np.zeros((32, 32, 3), np.uint8), obj_id=7, bf16=False)
    assert p.distances.shape == (1, 9, 32, 32)


def test_train_mesh_rejects_bad_input(tmp_path, capsys):
    require("torch")
    from kdfvote.cli import main

    (tmp_path / "x.stl").write_text("solid x")
    (tmp_path / "a.ply").write_text("ply")
    for argv, msg in [
        (["--mesh", str(tmp_path / "missing.ply")], "meshes: no such file"),
        (["--mesh", str(tmp_path / "x.stl")], "expected .ply or .obj"),
        (["--mesh", str(tmp_path / "a.ply"), "--distance", "9,1"], "distance: expected min <= max"),
        (["--mesh", str(tmp_path / "a.ply"), "--backgrounds", str(tmp_path / "no")], "backgrounds"),
        (["--mesh", str(tmp_path / "a.ply"), "--inplane", "200"], "inplane_deg: expected"),
        (["--mesh", str(tmp_path / "a.ply"), "--min-elevation", "-95"], "min_elevation_deg"),
        (["--mesh", str(tmp_path / "a.ply"), "--occluders", "3,1"], "occluders: expected"),
        (["--mesh", str(tmp_path / "a.ply"), "--distractors", "-1,2"], "distractors: expected"),
        (["--mesh", str(tmp_path / "a.ply"), "--min-visib", "1.5"], "min_visib: expected"),
        (["--mesh", str(tmp_path / "a.ply"), "--specular", "0.5,2"], "specular: expected"),
    ]:
        code = main(["train", *argv, "--out", str(tmp_path / "run")])
        assert code != 0
        assert msg in capsys.readouterr().err
    assert main(["train", "--mesh", str(tmp_path / "a.ply"), "--K", "1,2,3"]) != 0
    assert "expected 4 floats" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # nothing written on a bad setting


def test_painted_occluders_are_flat_or_textured(tmp_path):
    """The painted occluder of no class: a flat colour, or with photographs half of the time a
    window of one (a textured thing in front, as LM-O's benchvise)."""
    from kdfvote.data.object_crops import _paint_shape

    rng = np.random.default_rng(0)
    for k in range(2):
        cv2.imwrite(str(tmp_path / f"p{k}.png"), rng.integers(0, 256, (60, 80, 3), dtype=np.uint8))
    photos = PhotoBackgrounds(tmp_path)
    image = np.zeros((64, 64, 3), np.uint8)
    kinds = []
    for seed in range(12):
        out, covered = _paint_shape(np.random.default_rng(seed), image, photos)
        assert covered.any() and not out[~covered].any(), "only the shape is painted"
        kinds.append(len(np.unique(out[covered], axis=0)) > 1)
        flat, _ = _paint_shape(np.random.default_rng(seed), image)
        assert len(np.unique(flat[flat.any(axis=2)], axis=0)) == 1
    assert any(kinds) and not all(kinds), kinds
