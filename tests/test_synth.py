"""kdfvote.data.synth: rendered training items for BOP objects over procedural backgrounds."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.data.mesh import Mesh
from kdfvote.data.render import project_points

from conftest import require, require_data

require("cv2")

from kdfvote.data.synth import SynthDataset, procedural_background, sample_pose  # noqa: E402

K = np.array([[300.0, 0.0, 79.5], [0.0, 300.0, 59.5], [0.0, 0.0, 1.0]])


def box(a, b, c, color=None) -> Mesh:
    v = np.array([[x, y, z] for x in (-a, a) for y in (-b, b) for z in (-c, c)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [t for p, q, r, s in quads for t in ((p, q, r), (p, r, s))]
    col = None if color is None else np.tile(np.float32(color), (8, 1))
    return Mesh(v, np.array(f), col)


MESHES = {1: box(30, 15, 10, (0.9, 0.2, 0.2)), 2: box(10, 10, 10), 3: box(20, 5, 5)}
KP = np.array([[30.0, 15, 10], [-30, -15, -10], [0, 0, 10], [30, -15, 0]])


def make(**kw):
    args = dict(keypoints_3d=KP, width=160, height=120, K=K, distance=(400.0, 600.0))
    args.update(kw)
    return SynthDataset(MESHES, 1, 12, **args)


def test_items_look_like_bop_items():
    ds = make()
    it = ds[0]
    assert it["image"].shape == (120, 160, 3) and it["image"].dtype == np.uint8
    for k in ("mask", "mask_visib"):
        assert it[k].shape == (120, 160) and it[k].dtype == np.bool_
    for k in ("K", "R", "t", "obj_id", "scene_id", "im_id", "bbox", "keypoints_2d"):
        assert k in it
    assert it["obj_id"] == 1 and it["K"].shape == (3, 3) and it["keypoints_2d"].shape == (4, 2)
    np.testing.assert_allclose(it["R"] @ it["R"].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(it["R"]) == pytest.approx(1)


def test_keypoints_pose_masks_consistent():
    ds = make(occluders=(1, 3))
    for it in ds.items(range(12)):
        np.testing.assert_allclose(
            it["keypoints_2d"], project_points(KP, it["K"], it["R"], it["t"]), atol=1e-9
        )
        assert 400 <= it["t"][2] <= 600
        m, v = it["mask"], it["mask_visib"]
        assert not np.any(v & ~m)
        assert it["visib_fract"] == pytest.approx(v.sum() / m.sum())
        assert it["visib_fract"] >= ds.min_visib
        ys, xs = np.nonzero(m)
        np.testing.assert_array_equal(
            it["bbox"], [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
        )
        # the object is shaded red where visible; the background is not black
        assert it["image"][v][:, 0].mean() > it["image"][v][:, 1].mean()
        assert it["image"][~m].mean() > 5


def test_deterministic_per_seed_and_index():
    a, b = make(seed=4), make(seed=4)
    x = a.items([3, 7])
    y = [b[7], b[3]][::-1]
    for p, q in zip(x, y, strict=True):
        np.testing.assert_array_equal(p["image"], q["image"])
        np.testing.assert_array_equal(p["mask_visib"], q["mask_visib"])
        np.testing.assert_array_equal(p["R"], q["R"])
    assert not np.array_equal(make(seed=5)[3]["image"], x[0]["image"])


def test_views_from_the_upper_hemisphere_and_centred():
    ds = make(jitter=0.0, occluders=(0, 0))
    for it in ds.items(range(12)):
        c = -it["R"].T @ it["t"]  # camera centre in the model frame
        assert c[2] >= -1e-9
        p = project_points(np.zeros((1, 3)), it["K"], it["R"], it["t"])[0]
        np.testing.assert_allclose(p, [79.5, 59.5], atol=1e-9)
    ds = make(jitter=0.1)
    for it in ds.items(range(12)):
        p = project_points(np.zeros((1, 3)), it["K"], it["R"], it["t"])[0]
        assert abs(p[0] - 79.5) <= 16 + 1e-9 and abs(p[1] - 59.5) <= 12 + 1e-9


def test_inplane_rotations_vary():
    rng = np.random.default_rng(0)
    ang = []
    for _ in range(200):
        R, t = sample_pose(rng, K, (160, 120), (500.0, 500.0))
        zx, zy = R[0, 2], R[1, 2]  # the model's z axis in the image
        ang.append(np.arctan2(zy, zx))
    assert np.ptp(ang) > 5.0  # close to the full circle
    R, t = sample_pose(rng, K, (160, 120), (500.0, 500.0), inplane_deg=0.0, jitter=0.0)
    assert R[1, 2] <= 1e-12  # model +z points up in the image (or toward the camera)


def test_background():
    rng = np.random.default_rng(1)
    bgs = [procedural_background(rng, 64, 48) for _ in range(6)]
    for bg in bgs:
        assert bg.shape == (48, 64, 3) and bg.dtype == np.uint8
        assert bg.std() > 3
    np.testing.assert_array_equal(
        procedural_background(np.random.default_rng(2), 64, 48),
        procedural_background(np.random.default_rng(2), 64, 48),
    )


def test_errors():
    with pytest.raises(ValueError, match="distance"):
        SynthDataset(MESHES, 1, 3)
    with pytest.raises(ValueError, match="obj_id"):
        SynthDataset(MESHES, 9, 3, distance=(100, 200))
    with pytest.raises(ValueError, match="keypoints_3d"):
        SynthDataset(MESHES, 1, 3, distance=(100, 200), keypoints_3d=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="occluder_ids"):
        SynthDataset({1: MESHES[1]}, 1, 3, distance=(100, 200))
    with pytest.raises(ValueError, match="distance"):
        SynthDataset(MESHES, 1, 3, distance=(200, 100))
    with pytest.raises(IndexError):
        make()[12]


def test_lmo_models_and_distance_range():
    require("trimesh")
    from kdfvote.data.bop import BOPDataset

    bop = BOPDataset(require_data("lmo"), obj_ids=[9])
    z = [bop[i]["t"][2] for i in range(0, len(bop), 10)]
    ds = SynthDataset(bop, 9, 4, keypoints_3d=bop.model_points(9)[:8], width=320, height=240)
    lo, hi = ds.distance
    assert lo <= min(z) and hi >= max(z)
    assert 5 in ds.occluder_ids and 9 not in ds.occluder_ids
    np.testing.assert_allclose(ds.K, bop.camera(*bop.frames[0]))
    it = ds[0]
    assert it["mask"].any() and it["keypoints_2d"].shape == (8, 2)


def test_path_source_and_size():
    require("trimesh")
    ds = SynthDataset(require_data("lmo"), obj_id=9, n=2, size=128, occluders=(0, 1))
    assert (ds.width, ds.height) == (128, 128)
    np.testing.assert_allclose(ds.K[:2, 2], [63.5, 63.5])
    it = ds[1]
    assert it["image"].shape == (128, 128, 3) and it["mask"].any()
