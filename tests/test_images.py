"""kdfvote._images: RGB images checked at the entry points, then the network's NCHW input
(issue 20 §3: a float image in 0-255 used to reach the vote as fields of inf)."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote._images import check_image, images_nchw

RNG = np.random.default_rng(0)
U8 = RNG.integers(0, 256, (12, 16, 3), dtype=np.uint8)


class TestCheckImage:
    def test_uint8_and_unit_floats_pass_unchanged(self):
        assert check_image(U8) is U8
        for dtype in (np.float16, np.float32, np.float64):
            im = (U8 / 255).astype(dtype)
            assert check_image(im) is im
        check_image(np.clip(U8 / 255 + 5e-4, 0, None))  # resampling round-off is tolerated

    def test_float_0_255_is_named(self):
        with pytest.raises(ValueError, match=r"^image: .*\[0, 1\].*looks like 0-255.*astype"):
            check_image(U8.astype(np.float32))

    @pytest.mark.parametrize("bad", [-0.5, 2.0, 300.0])
    def test_floats_out_of_range(self, bad):
        im = U8 / 255.0
        im[3, 4, 1] = bad
        with pytest.raises(ValueError, match=r"^image: a float image must hold values in \[0, 1\]"):
            check_image(im)

    @pytest.mark.parametrize("bad", [np.nan, np.inf])
    def test_non_finite(self, bad):
        im = U8 / 255.0
        im[3, 4, 1] = bad
        with pytest.raises(ValueError, match=r"^image: expected finite values.*\[3, 4, 1\]"):
            check_image(im)

    @pytest.mark.parametrize(
        "im, hint",
        [
            (U8.astype(np.uint16), "astype"),
            (U8.astype(np.int64), "astype"),
            (U8.astype(np.uint16) * 257, "scale it to 0-255"),
            (U8 > 100, "bool"),
            (U8.astype(complex), "complex"),
            (U8.astype(object), "object"),
        ],
    )
    def test_other_dtypes(self, im, hint):
        with pytest.raises(TypeError, match=f"^image: expected an H x W x 3 RGB image.*{hint}"):
            check_image(im)

    @pytest.mark.parametrize(
        "im, hint",
        [
            (U8[..., 0], "grayscale"),
            (U8[..., :1], "grayscale"),
            (np.concatenate([U8, U8[..., :1]], axis=2), "RGBA"),
            (U8.transpose(2, 0, 1), "channels-first"),
            (U8[None], "shape"),
            (U8[:0], "at least 1 x 1"),
        ],
    )
    def test_shapes(self, im, hint):
        with pytest.raises(ValueError, match=f"^image: .*{hint}"):
            check_image(im)

    def test_not_an_array(self):
        with pytest.raises(TypeError, match="^image: expected"):
            check_image("photo.png")
        with pytest.raises(TypeError, match="^frame: expected"):
            check_image(None, "frame")


class TestImagesNCHW:
    def test_uint8_and_floats_agree(self):
        want = images_nchw(U8)
        assert want.shape == (1, 3, 12, 16) and want.dtype == np.float32
        np.testing.assert_allclose(images_nchw(U8 / 255.0), want, atol=1e-6)
        np.testing.assert_allclose(images_nchw([U8, U8 / 255.0]), np.concatenate([want, want]))
        np.testing.assert_array_equal(images_nchw(np.stack([U8, U8])), np.concatenate([want] * 2))

    def test_every_image_is_checked(self):
        with pytest.raises(ValueError, match=r"^images\[1\]: .*looks like 0-255"):
            images_nchw([U8, U8.astype(np.float32)])
        with pytest.raises(ValueError, match=r"^images\[0\]: .*looks like 0-255"):
            images_nchw(np.stack([U8, U8]).astype(np.float32))
        with pytest.raises(ValueError, match=r"^images: .*looks like 0-255"):
            images_nchw(np.stack([U8 / 255.0, U8 * 1.0]))  # the first is fine, the second not
        with pytest.raises(ValueError, match=r"^images: .*channels-first"):
            images_nchw(np.stack([U8, U8]).transpose(0, 3, 1, 2))
        with pytest.raises(ValueError, match="^images: all images must have one size"):
            images_nchw([U8, U8[:5]])
        with pytest.raises(ValueError, match="^images: empty list"):
            images_nchw([])
