"""kdfvote.data.toy: the swab-stick set of KDFNet Sec. IV."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.data.render import project_points
from kdfvote.data.toy import SWAB_KEYPOINTS, SwabDataset, random_rotation, swab_mesh

from conftest import require


@pytest.fixture(scope="module")
def ds():
    return SwabDataset(64, seed=3)


def test_mesh_proportions():
    m = swab_mesh()
    lo, hi = m.vertices.min(0), m.vertices.max(0)
    assert hi[2] - lo[2] == pytest.approx(150.0)
    r = np.hypot(m.vertices[:, 0], m.vertices[:, 1])
    shaft = (m.vertices[:, 2] > -70) & (m.vertices[:, 2] < 50)
    tip = (m.vertices[:, 2] > 60) & (m.vertices[:, 2] < 68)
    assert np.median(r[shaft]) == pytest.approx(1.25, abs=0.01)  # 2.5 mm shaft
    assert np.median(r[tip]) == pytest.approx(2.5, rel=0.1)  # 5 mm tip
    assert m.colors is not None
    assert np.abs(m.colors[tip].mean(0) - m.colors[shaft].mean(0)).max() > 0.05
    assert SWAB_KEYPOINTS.shape == (4, 3)


def test_item_contents(ds):
    it = ds[0]
    assert it["image"].shape == (256, 256, 3) and it["image"].dtype == np.uint8
    for k in ("mask", "mask_occluded"):
        assert it[k].shape == (256, 256) and it[k].dtype == np.bool_
    assert it["keypoints_2d"].shape == (4, 2) and it["keypoints_2d"].dtype == np.float64
    assert it["K"].shape == (3, 3) and it["R"].shape == (3, 3)
    np.testing.assert_array_equal(it["t"], [0, 0, 300.0])
    np.testing.assert_allclose(it["R"] @ it["R"].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(it["R"]) == pytest.approx(1.0)
    np.testing.assert_allclose(
        it["keypoints_2d"], project_points(ds.keypoints_3d, it["K"], it["R"], it["t"]), atol=1e-12
    )
    # black background, object pixels lit
    assert np.all(it["image"][~it["mask"]] == 0)
    assert it["image"][it["mask"]].mean() > 80
    assert ds.mesh is ds.mesh


def test_deterministic_and_order_independent():
    a = SwabDataset(10, seed=5)
    b = SwabDataset(10, seed=5)
    fwd = [a[i] for i in range(10)]
    back = [b[i] for i in reversed(range(10))][::-1]
    batch = a.items(range(10))
    for x, y, z in zip(fwd, back, batch, strict=True):
        for k in ("image", "mask", "mask_occluded", "keypoints_2d", "R"):
            np.testing.assert_array_equal(x[k], y[k])
            np.testing.assert_array_equal(x[k], z[k])
    assert not np.array_equal(a[0]["R"], SwabDataset(10, seed=6)[0]["R"])
    np.testing.assert_array_equal(a[-1]["image"], a[9]["image"])


def test_splits_use_distinct_seeds():
    tr, va = SwabDataset.split("train", 5), SwabDataset.split("val", 5)
    assert len(SwabDataset.split("train")) == 30_000 and len(SwabDataset.split("val")) == 3_000
    assert tr.seed != va.seed
    for i in range(5):
        assert not np.allclose(tr.rotation(i), va.rotation(i))
    with pytest.raises(ValueError, match="name"):
        SwabDataset.split("test")


def test_masks_and_occlusions(ds):
    r = ds.occlusion_radius
    yy, xx = np.mgrid[0:256, 0:256]
    for it in ds.items(range(16)):
        m, mo = it["mask"], it["mask_occluded"]
        assert not np.any(mo & ~m)
        near = np.zeros_like(m)
        for x, y in it["keypoints_2d"]:
            near |= (xx - x) ** 2 + (yy - y) ** 2 <= r**2
        np.testing.assert_array_equal(mo, m & ~near)
        assert (m & near).sum() > 0  # the keypoints lie on the stick: something was removed


def test_swab_fills_the_image_and_stays_inside(ds):
    spans = []
    for it in ds:
        m = it["mask"]
        assert not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
        spans.append(max(it["bbox"][2:]))
    spans = np.array(spans)
    assert spans.max() > 0.75 * 256 and np.median(spans) > 0.5 * 256


def test_rotations_uniform():
    rng = np.random.default_rng(0)
    Rs = np.array([random_rotation(rng) for _ in range(4000)])
    np.testing.assert_allclose(Rs.mean(0), 0, atol=0.05)  # E[R] = 0 under the Haar measure
    # the swab axis R e_z is uniform on the sphere: its z is uniform in [-1, 1]
    hist, _ = np.histogram(Rs[:, 2, 2], bins=10, range=(-1, 1))
    assert hist.min() > 0.8 * 400 and hist.max() < 1.2 * 400
    # the angle has density (1 - cos a) / pi
    ang = np.arccos(np.clip((np.trace(Rs, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.mean(ang) == pytest.approx(np.pi / 2 + 2 / np.pi, abs=0.03)


def test_errors():
    with pytest.raises(ValueError, match="n"):
        SwabDataset(-1)
    with pytest.raises(ValueError, match="size"):
        SwabDataset(3, size=4)
    with pytest.raises(IndexError):
        SwabDataset(3)[3]
    with pytest.raises(TypeError):
        SwabDataset(3)[1.5]


def test_cli_writes_samples(tmp_path, capsys):
    require("cv2")
    from kdfvote.cli import main

    assert main(["toy", "--n", "2", "--size", "64", "--out", str(tmp_path), "--no-progress"]) == 0
    assert "wrote 2 samples" in capsys.readouterr().out
    names = sorted(f.name for f in tmp_path.iterdir())
    assert names == ["000000.json", "000000.png", "000001.json", "000001.png"]
