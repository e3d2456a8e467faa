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


class TestPicturesReadOnTheirOwn:
    """Issue 20 section 5: titled panels, truth and estimate both visible, labels not clipped."""

    def test_titled_adds_a_strip_with_the_text(self):
        img = np.zeros((40, 120, 3), np.uint8)
        out = viz.titled(img, "predicted field")
        assert out.shape == (40 + 22, 120, 3)
        strip = out[:22]
        assert (strip < 128).any() and (strip == 255).mean() > 0.5  # dark text on white
        np.testing.assert_array_equal(out[22:], img)
        wide = viz.titled(np.zeros((20, 40, 3), np.uint8), "a title much wider than the panel")
        assert wide.shape[1] == 40  # shrunk to fit, the panel's width kept

    def test_labels_at_the_border_stay_inside(self):
        img = np.zeros((50, 50, 3), np.uint8)
        for corner in ([48.0, 1.0], [1.0, 1.0], [48.0, 48.0]):
            plain = viz.draw_keypoints(img, np.array([corner]), labels=False)
            labelled = viz.draw_keypoints(img, np.array([corner]), labels=True)
            # the label's pixels: the text "0" (and its halo) drawn within the image
            assert (np.abs(labelled.astype(int) - plain.astype(int)).sum(axis=2) > 0).sum() > 10

    def test_estimate_outline_leaves_the_truth_fill_visible(self):
        img = np.zeros((60, 60, 3), np.uint8)
        stick = np.zeros((60, 60), bool)
        stick[10:50, 30] = True  # one pixel wide: an outline alone would cover it
        pic = viz.draw_outline(viz.fill_silhouette(img, stick), stick, thickness=1)
        truth = np.all(pic == (np.array(viz.TRUTH) * 0.5).astype(np.uint8), axis=2)
        r, g, b = (pic[..., c].astype(int) for c in range(3))
        outline = (r < 100) & (g > 120) & (b > 120)  # cyan, anti-aliased
        assert truth.sum() > stick.sum() and outline.sum() > 0
        block = np.zeros((60, 60), bool)
        block[10:50, 10:50] = True  # wide enough: filled as it is, not widened
        filled = viz.fill_silhouette(img, block)
        assert (filled.sum(axis=2) > 0).sum() == block.sum()

    def test_legend_axes_and_pose(self):
        img = np.zeros((100, 100, 3), np.uint8)
        leg = viz.draw_legend(img, [(viz.TRUTH, "true"), (viz.ESTIMATE, "estimate", "outline")])
        assert np.all(leg[5:12, 5:12] == viz.TRUTH) and leg[20:30].any()
        K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
        axes = viz.draw_axes(img, K, np.eye(3), [0, 0, 100.0], 20.0)
        for c in range(3):  # x red, y green, z (towards the camera: a dot) blue-ish
            assert (axes[..., c] > 200).any()
        line = np.array([[0, 0, -30.0], [0, 0, 0], [0, 0, 30.0]])  # collinear: a line, no box
        pose = viz.draw_pose(img, K, np.eye(3)[[1, 2, 0]], [0, 0, 200.0], keypoints_3d=line)
        assert np.all(pose[50, 40:60] > 0, axis=1).any()
        assert not img.any()
