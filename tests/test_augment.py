"""kdfvote.data.augment: crops keep keypoints, K and masks consistent; everything is seeded."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import require

cv2 = require("cv2")

from kdfvote.data.augment import (  # noqa: E402
    PHOTOMETRIC_SETTINGS,
    at_sensor_resolution,
    augment,
    bbox_from_mask,
    check_photometric,
    crop_around,
    crop_scale,
    photometric,
)
from kdfvote.geometry import random_rotation  # noqa: E402


def _project(K, R, t, X):
    p = (K @ (X @ R.T + t).T).T
    return p[:, :2] / p[:, 2:]


def _item(seed=0, h=480, w=640):
    rng = np.random.default_rng(seed)
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    R = random_rotation(rng)
    t = np.array([30.0, -20.0, 800.0])
    X = rng.uniform(-50, 50, size=(8, 3))
    kp = _project(K, R, t, X)
    image = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    mask = np.zeros((h, w), bool)
    x0, y0 = np.floor(kp.min(0)).astype(int)
    x1, y1 = np.ceil(kp.max(0)).astype(int)
    mask[y0 : y1 + 1, x0 : x1 + 1] = True
    return {
        "image": image,
        "mask": mask,
        "mask_visib": mask.copy(),
        "keypoints_2d": kp,
        "keypoints_3d": X,
        "K": K,
        "R": R,
        "t": t,
        "obj_id": 5,
    }


class TestCropAround:
    def test_shapes_and_types(self):
        it = _item()
        out = crop_around(it, (128, 96), np.random.default_rng(1))
        assert out["image"].shape == (96, 128, 3) and out["image"].dtype == np.uint8
        assert out["mask"].shape == (96, 128) and out["mask"].dtype == np.bool_
        assert out["mask_visib"].dtype == np.bool_
        assert out["crop"].shape == (2, 3)
        assert out["obj_id"] == 5 and out["R"] is it["R"]
        assert "mask_occluded" not in out
        out = crop_around(it, 64)
        assert out["image"].shape == (64, 64, 3)

    @pytest.mark.parametrize("seed", range(5))
    def test_keypoints_consistent_with_K(self, seed):
        it = _item(seed)
        out = crop_around(it, 256, np.random.default_rng(seed))
        kp = _project(out["K"], it["R"], it["t"], it["keypoints_3d"])
        np.testing.assert_allclose(kp, out["keypoints_2d"], atol=1e-9)
        A = out["crop"]
        np.testing.assert_allclose(it["keypoints_2d"] @ A[:, :2].T + A[:, 2], kp, atol=1e-9)

    def test_pixels_follow_the_affine(self):
        # A single bright pixel lands where the affine sends its centre.
        it = _item()
        it["image"][:] = 0
        it["mask"][:] = False
        it["mask"][200:260, 300:360] = True
        it.pop("keypoints_2d")
        it["image"][230, 330] = 255
        out = crop_around(it, 121, None, scale_range=(2.0, 2.0))
        A = out["crop"]
        assert A[0, 0] == pytest.approx(121 / 118)  # box w = 359 - 300 (BOP convention)
        x, y = A @ np.array([330.0, 230.0, 1.0])
        g = out["image"][..., 0].astype(float)
        iy, ix = np.unravel_index(np.argmax(g), g.shape)
        assert abs(ix - x) <= 0.5 and abs(iy - y) <= 0.5
        # centred crop: the box centre maps to the output centre
        np.testing.assert_allclose(A @ np.array([329.5, 229.5, 1.0]), [60.0, 60.0], atol=1e-9)

    def test_mask_follows_keypoints(self):
        it = _item(3)
        out = crop_around(it, 200, np.random.default_rng(0))
        ys, xs = np.nonzero(out["mask"])
        kp = out["keypoints_2d"]
        assert xs.min() <= kp[:, 0].min() + 1 and xs.max() >= kp[:, 0].max() - 1
        assert ys.min() <= kp[:, 1].min() + 1 and ys.max() >= kp[:, 1].max() - 1

    def test_outside_is_zero(self):
        it = _item()
        it["image"][:] = 200
        it["mask"][:] = False
        it["mask"][0:10, 0:10] = True  # object in the corner: the crop leaves the image
        out = crop_around(it, 64, None)
        assert out["image"][0, 0].sum() == 0 and out["image"][-1, -1].sum() > 0

    def test_bbox_used_and_mapped(self):
        it = _item()
        it["bbox"] = (100, 100, 50, 20)
        out = crop_around(it, 100, None, scale_range=(1.0, 1.0))
        np.testing.assert_allclose(out["bbox"], [-0.5, 29.5, 100.0, 40.0], atol=1e-9)

    def test_deterministic(self):
        it = _item()
        a = crop_around(it, 128, np.random.default_rng(7))
        b = crop_around(it, 128, np.random.default_rng(7))
        c = crop_around(it, 128, np.random.default_rng(8))
        np.testing.assert_array_equal(a["image"], b["image"])
        np.testing.assert_array_equal(a["crop"], b["crop"])
        assert not np.array_equal(a["crop"], c["crop"])

    def test_errors(self):
        it = _item()
        with pytest.raises(ValueError, match="out_size"):
            crop_around(it, 0)
        with pytest.raises(ValueError, match="scale_range"):
            crop_around(it, 64, scale_range=(2.0, 1.0))
        with pytest.raises(ValueError, match="jitter"):
            crop_around(it, 64, jitter=-1)
        with pytest.raises(ValueError, match="bbox"):
            crop_around({"image": it["image"], "mask": np.zeros((480, 640), bool)}, 64)
        with pytest.raises(ValueError, match="keypoints_2d"):
            crop_around({**it, "keypoints_2d": np.zeros((3, 3))}, 64)
        with pytest.raises(ValueError, match="mask"):
            bbox_from_mask(np.zeros((4, 4)))


class TestPhotometric:
    def test_shape_dtype_and_determinism(self):
        img = np.random.default_rng(0).integers(0, 256, (64, 80, 3), dtype=np.uint8)
        a = photometric(img, np.random.default_rng(3))
        b = photometric(img, np.random.default_rng(3))
        assert a.shape == img.shape and a.dtype == np.uint8
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, photometric(img, np.random.default_rng(4)))

    def test_identity_when_disabled(self):
        img = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
        out = photometric(
            img,
            np.random.default_rng(0),
            brightness=0,
            contrast=0,
            saturation=0,
            hue=0,
            blur_prob=0,
            noise_std=(0, 0),
        )
        np.testing.assert_array_equal(out, img)

    def test_errors(self):
        with pytest.raises(ValueError, match="image"):
            photometric(np.zeros((4, 4), np.uint8), np.random.default_rng())
        with pytest.raises(ValueError, match="blur_prob"):
            photometric(np.zeros((4, 4, 3), np.uint8), np.random.default_rng(), blur_prob=2)

    def test_blur_sigma(self):
        """A wider blur is blurrier; the defaults are PHOTOMETRIC_SETTINGS (the same stream)."""
        img = np.random.default_rng(0).integers(0, 256, (48, 48, 3), dtype=np.uint8)
        still = dict(brightness=0, contrast=0, saturation=0, hue=0, noise_std=(0, 0))

        def roughness(sigma):
            out = photometric(img, np.random.default_rng(1), blur_prob=1, blur_sigma=sigma, **still)
            return float(np.abs(np.diff(out.astype(float), axis=1)).mean())

        assert roughness((2.5, 3.0)) < 0.5 * roughness((0.3, 0.4))
        rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
        np.testing.assert_array_equal(
            photometric(img, rng_a), photometric(img, rng_b, **PHOTOMETRIC_SETTINGS)
        )

    def test_jpeg(self):
        """A JPEG round trip: 8x8 blocks and halved colour resolution, stronger at a lower
        quality; the streams of settings without it are unchanged."""
        rng0 = np.random.default_rng(5)
        img = np.repeat(np.repeat(rng0.integers(0, 256, (8, 8, 3), dtype=np.uint8), 6, 0), 6, 1)
        still = dict(brightness=0, contrast=0, saturation=0, hue=0, blur_prob=0, noise_std=(0, 0))

        def change(quality, prob=1.0):
            out = photometric(img, np.random.default_rng(1), jpeg_prob=prob,
                              jpeg_quality=quality, **still)  # fmt: skip
            return float(np.abs(out.astype(float) - img).mean())

        assert change((20, 20)) > 2 * change((95, 95)) > 0
        assert change((20, 20), prob=0.0) == 0.0
        # off (the default), the other draws are as before JPEG existed
        a = photometric(img, np.random.default_rng(2))
        b = photometric(img, np.random.default_rng(2), jpeg_prob=0.0, jpeg_quality=(10, 10))
        np.testing.assert_array_equal(a, b)
        with pytest.raises(ValueError, match="jpeg_quality"):
            photometric(img, np.random.default_rng(), jpeg_quality=(0, 50))
        with pytest.raises(ValueError, match="jpeg_prob"):
            photometric(img, np.random.default_rng(), jpeg_prob=-0.1)

    @pytest.mark.parametrize(
        "bad, words",
        [
            ({"blur": 1}, r"unknown setting\(s\) \['blur'\]"),
            ({"jpeg_quality": (50, 101)}, "jpeg_quality: expected 1 <= min"),
            ({"blur_sigma": (0, 1)}, "blur_sigma: expected 0 < min"),
            ({"blur_sigma": 1.0}, "blur_sigma expected a \\(min, max\\) pair"),
            ({"noise_std": (4, 2)}, "noise_std: expected 0 <= min <= max"),
            ({"noise_std": (0, float("inf"))}, "noise_std"),
            ({"hue": "0.1"}, "hue expected a number"),
            ({"blur_prob": True}, "blur_prob expected a number"),
            ({"blur_prob": 1.5}, "blur_prob: expected a probability"),
            ([0.5], "expected a mapping"),
        ],
    )
    def test_settings_are_checked_by_name(self, bad, words):
        with pytest.raises(ValueError, match=f"^photometric: .*{words}"):
            check_photometric(bad)

    def test_settings_come_back_as_keywords(self):
        assert check_photometric(None) == {}
        got = check_photometric({"noise_std": [0, 12], "blur_prob": 0.7})
        assert got == {"noise_std": (0, 12), "blur_prob": 0.7}


class TestAtSensorResolution:
    """A sharp crop shown as a coarser camera would give it, the jitter applied at its grain."""

    def _edge(self, size=96):
        img = np.zeros((size, size, 3), np.uint8)
        img[:, 50:] = 200  # a vertical step edge between columns 49 and 50 (off the 3 px grid)
        return img

    def test_coarser_camera_blurs_edges_in_place(self):
        img = self._edge()
        sharp, soft = at_sensor_resolution(img, 1.0), at_sensor_resolution(img, 3.0)
        np.testing.assert_array_equal(sharp, img)  # the camera's own resolution: unchanged
        ramp = lambda x: int(np.sum((x[48, :, 0] > 10) & (x[48, :, 0] < 190)))  # noqa: E731
        assert ramp(img) == 0 and ramp(soft) >= 4  # the step now spans sensor pixels
        # the two resizes are inverse maps: the edge stays where it was
        profile = soft[48, :, 0].astype(float)
        assert int(np.argmax(profile >= 100)) == 50  # half-way up where the step was
        assert profile[:40].mean() < 2 and abs(profile[60:].mean() - 200) < 2

    def test_jitter_runs_at_the_sensor_grain(self):
        seen = []

        def jitter(x):
            seen.append(x.shape)
            return x + np.uint8(1)

        out = at_sensor_resolution(self._edge(), 2.0, jitter)
        assert seen == [(48, 48, 3)] and out.shape == (96, 96, 3)
        assert int(out[0, 0, 0]) == 1  # the jitter's change came back up
        # noise drawn at the sensor's grain is correlated across neighbouring crop pixels
        rng = np.random.default_rng(0)
        noisy = at_sensor_resolution(
            np.full((96, 96, 3), 128, np.uint8),
            3.0,
            lambda x: photometric(x, rng, blur_prob=0, noise_std=(20, 20)),
        ).astype(float)[..., 0]
        a, b = noisy[:, :-1].ravel() - 128, noisy[:, 1:].ravel() - 128
        assert np.corrcoef(a, b)[0, 1] > 0.5
        seen.clear()
        at_sensor_resolution(self._edge(), 0.5, jitter)  # a finer camera: jitter at crop size
        assert seen == [(96, 96, 3)]

    def test_bad_input(self):
        with pytest.raises(ValueError, match="scale: expected a finite number > 0"):
            at_sensor_resolution(self._edge(), 0.0)
        with pytest.raises(ValueError, match="scale"):
            at_sensor_resolution(self._edge(), float("nan"))
        with pytest.raises(ValueError, match=r"image: expected \(H, W, 3\) uint8"):
            at_sensor_resolution(np.zeros((8, 8), np.uint8), 2.0)

    def test_crop_scale(self):
        assert crop_scale([[2.5, 0, 10], [0, 2.5, -3]]) == pytest.approx(2.5)
        c, s = np.cos(0.3), np.sin(0.3)
        assert crop_scale([[2 * c, -2 * s, 0], [2 * s, 2 * c, 0]]) == pytest.approx(2.0)
        with pytest.raises(ValueError, match=r"crop: expected a finite \(2, 3\) affine"):
            crop_scale(np.eye(3))
        with pytest.raises(ValueError, match="crop: expected an invertible affine"):
            crop_scale([[0, 0, 1], [0, 0, 1]])


def test_augment_deterministic_and_consistent():
    it = _item(2)
    a = augment(it, 128, np.random.default_rng(5))
    b = augment(it, 128, np.random.default_rng(5))
    np.testing.assert_array_equal(a["image"], b["image"])
    kp = _project(a["K"], it["R"], it["t"], it["keypoints_3d"])
    np.testing.assert_allclose(kp, a["keypoints_2d"], atol=1e-9)
