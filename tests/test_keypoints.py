"""kdfvote.keypoints: farthest point sampling, bounding-box centre, axis keypoints."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.keypoints import axis_keypoints, bbox_center, farthest_point_sampling, pvnet_keypoints

from conftest import require, require_data


def _lmo_vertices(obj_id: int) -> np.ndarray:
    trimesh = require("trimesh")
    path = require_data("lmo", "models", f"obj_{obj_id:06d}.ply")
    return np.asarray(trimesh.load(path, process=False).vertices, dtype=np.float64)


def _min_pairwise(p: np.ndarray) -> float:
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    return float(d[np.triu_indices(len(p), 1)].min())


class TestBboxCenter:
    def test_smoke(self):
        c = bbox_center(np.array([[0.0, 0, 0], [2, 4, -6], [1, 1, 1]]))
        assert c.dtype == np.float64 and c.shape == (3,)
        np.testing.assert_array_equal(c, [1.0, 2.0, -2.5])

    def test_exception(self):
        with pytest.raises(ValueError, match="points"):
            bbox_center(np.zeros((4, 2)))
        with pytest.raises(ValueError, match="points"):
            bbox_center(np.zeros((0, 3)))
        with pytest.raises(ValueError, match="finite"):
            bbox_center(np.array([[0.0, np.nan, 0]]))

    def test_real_model_matches_models_info(self):
        import json

        info = json.loads(require_data("lmo", "models", "models_info.json").read_text())["1"]
        c = bbox_center(_lmo_vertices(1))
        expected = [info[f"min_{a}"] + info[f"size_{a}"] / 2 for a in "xyz"]
        np.testing.assert_allclose(c, expected, atol=1e-3)


class TestFarthestPointSampling:
    def test_hand_computed(self):
        # centre of the box is x = 5; 0 and 10 tie at distance 5, the lower index (0) wins;
        # then 10 (farthest from 0), then 3 (3 from 0, 7 from 10).
        pts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [10, 0, 0]])
        out = farthest_point_sampling(pts, 3)
        np.testing.assert_array_equal(out[:, 0], [0.0, 10.0, 3.0])
        np.testing.assert_array_equal(farthest_point_sampling(pts, 2, init="first")[:, 0], [0, 10])
        np.testing.assert_array_equal(farthest_point_sampling(pts, 2, init=2)[:, 0], [2, 10])

    def test_cardinality(self):
        pts = np.random.default_rng(0).normal(size=(50, 3))
        for k in (1, 8, 50):
            out = farthest_point_sampling(pts, k)
            assert out.shape == (k, 3) and out.dtype == np.float64
        assert len(np.unique(farthest_point_sampling(pts, 50), axis=0)) == 50

    def test_exception(self):
        pts = np.zeros((5, 3))
        for k in (0, 6, 2.5, True):
            with pytest.raises(ValueError, match="k must"):
                farthest_point_sampling(pts, k)
        with pytest.raises(ValueError, match="init"):
            farthest_point_sampling(pts, 2, init="random")
        with pytest.raises(ValueError, match="init"):
            farthest_point_sampling(pts, 2, init=5)
        with pytest.raises(ValueError, match="points"):
            farthest_point_sampling(np.zeros((5, 4)), 2)

    def test_real_model(self):
        verts = _lmo_vertices(1)
        a = farthest_point_sampling(verts, 8)
        b = farthest_point_sampling(verts.astype(np.float32), 8)
        np.testing.assert_array_equal(a, farthest_point_sampling(verts, 8))  # deterministic
        # every keypoint is a model vertex
        d = np.linalg.norm(verts[None] - a[:, None], axis=-1).min(axis=1)
        assert d.max() == 0.0
        assert b.shape == (8, 3)
        # better spread than random subsets of the same size
        rng = np.random.default_rng(0)
        rand = [_min_pairwise(verts[rng.choice(len(verts), 8, replace=False)]) for _ in range(200)]
        fps_min = _min_pairwise(a)
        assert fps_min > max(rand), (fps_min, max(rand))


class TestPvnetKeypoints:
    def test_smoke(self):
        verts = _lmo_vertices(5)
        kp = pvnet_keypoints(verts)
        assert kp.shape == (9, 3) and kp.dtype == np.float64
        np.testing.assert_array_equal(kp[:8], farthest_point_sampling(verts, 8))
        np.testing.assert_array_equal(kp[8], bbox_center(verts))

    def test_cardinality(self):
        pts = np.random.default_rng(1).normal(size=(30, 3))
        assert pvnet_keypoints(pts, n_fps=4).shape == (5, 3)

    def test_exception(self):
        with pytest.raises(ValueError, match="k must"):
            pvnet_keypoints(np.zeros((3, 3)), n_fps=8)


class TestAxisKeypoints:
    def _cylinder(self):
        rng = np.random.default_rng(0)
        ang = rng.uniform(0, 2 * np.pi, 500)
        z = rng.uniform(-5, 7, 500)
        z[:2] = [-5, 7]
        return np.stack([np.cos(ang), np.sin(ang), z], axis=1)

    def test_hand_computed(self):
        pts = self._cylinder()
        kp = axis_keypoints(pts, [0, 0, 2.0], 3)
        assert kp.shape == (3, 3)
        np.testing.assert_allclose(kp[:, 2], [-5, 1, 7], atol=1e-12)
        np.testing.assert_allclose(kp[:, :2], bbox_center(pts)[None, :2].repeat(3, 0), atol=1e-12)

    def test_offset(self):
        pts = self._cylinder() + [3.0, -2.0, 0.0]
        kp = axis_keypoints(pts, [0, 0, -1], 2, offset=[3.0, -2.0, 100.0])
        np.testing.assert_allclose(kp, [[3, -2, 7], [3, -2, -5]], atol=1e-12)

    def test_exception(self):
        pts = self._cylinder()
        with pytest.raises(ValueError, match="axis"):
            axis_keypoints(pts, [0, 0, 0], 2)
        with pytest.raises(ValueError, match="axis"):
            axis_keypoints(pts, [0, 1], 2)
        with pytest.raises(ValueError, match="n must"):
            axis_keypoints(pts, [0, 0, 1], 1)
        with pytest.raises(ValueError, match="offset"):
            axis_keypoints(pts, [0, 0, 1], 2, offset=[0, np.inf, 0])
