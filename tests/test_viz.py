"""kdfvote.viz: pictures have the right shape, draw where they should, and save atomically."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import require

cv2 = require("cv2")

from kdfvote import viz  # noqa: E402


class TestFieldHeatmap:
    def test_shape_rings_and_dimming(self):
        ys, xs = np.mgrid[0:64, 0:80]
        d = np.hypot(xs - 40, ys - 32).astype(np.float32)
        mask = d < 10
        img = viz.field_heatmap(d, mask, period=8)
        assert img.shape == (64, 80, 3) and img.dtype == np.uint8
        assert img[mask].mean() > img[~mask].mean()  # outside the mask is dimmed

    def test_rejects_a_stack(self):
        with pytest.raises(ValueError, match="kdf"):
            viz.field_heatmap(np.zeros((2, 4, 4)))


class TestDrawing:
    def test_keypoints_are_drawn_at_their_pixels(self):
        img = np.zeros((50, 50, 3), np.uint8)
        out = viz.draw_keypoints(img, np.array([[10.0, 20.0], [np.nan, np.nan]]), labels=False)
        assert out[20, 10].any() and not out[45, 45].any()
        assert not img.any()  # the input is not modified

    def test_box_and_mask(self):
        K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
        corners = viz.box_corners(np.array([[-10, -10, -10], [10, 10, 10.0]]))
        assert corners.shape == (8, 3)
        img = viz.draw_box(np.zeros((100, 100, 3), np.uint8), K, np.eye(3), [0, 0, 100], corners)
        assert img[:, :, 1].max() == 255
        m = np.zeros((100, 100), bool)
        m[:10] = True
        out = viz.overlay_mask(img, m)
        assert out[:10].mean() > img[:10].mean()
        with pytest.raises(ValueError, match="mask"):
            viz.overlay_mask(img, m[:5])
        with pytest.raises(TypeError, match="image"):
            viz.draw_keypoints(np.zeros((4, 4, 3), np.float32), np.zeros((1, 2)))


class TestSavePng:
    def test_round_trip(self, tmp_path):
        img = (np.arange(30 * 40 * 3) % 251).astype(np.uint8).reshape(30, 40, 3)
        path = viz.save_png(tmp_path / "sub" / "a.png", img)
        back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(back, img)
        assert [p.name for p in path.parent.iterdir()] == ["a.png"]  # no temporary left

    def test_grid(self):
        g = viz.grid([np.zeros((10, 10, 3), np.uint8)] * 3, cols=2, pad=2)
        assert g.shape == (2 * 10 + 3 * 2, 2 * 10 + 3 * 2, 3)
        with pytest.raises(ValueError, match="images"):
            viz.grid([])
