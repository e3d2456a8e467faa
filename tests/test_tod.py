"""kdfvote.data.tod: the text-proto parser and the TOD stereo reader (KeyPose sample)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kdfvote.data.tod import PbtxtError, TODDataset, parse_pbtxt, read_key_targets, read_pbtxt

from conftest import require, require_data


class TestParser:
    def test_syntax(self):
        text = """
        # a comment
        a: 1  b: -2.5e-3 c: 7f
        name: "q\\"uo\\nte" name: 'single' 'joined'
        flag: true other: False kind: ENUM_VALUE
        inf_val: -inf nan_val: nan hex: 0x1F
        sub { x: 1; y: 2, }
        sub: < x: 3 >
        lst: [1, 2, 3] msgs: [{ z: 1 }, { z: 2 }]
        empty {}
        """
        d = parse_pbtxt(text)
        assert d["a"] == [1] and isinstance(d["a"][0], int)
        assert d["b"] == [-0.0025] and d["c"] == [7.0]
        assert d["name"] == ['q"uo\nte', "singlejoined"]
        assert d["flag"] == [True] and d["other"] == [False] and d["kind"] == ["ENUM_VALUE"]
        assert d["inf_val"][0] == -np.inf and np.isnan(d["nan_val"][0]) and d["hex"] == [31]
        assert d["sub"] == [{"x": [1], "y": [2]}, {"x": [3]}]
        assert d["lst"] == [1, 2, 3] and d["msgs"] == [{"z": [1]}, {"z": [2]}]
        assert d["empty"] == [{}]

    @pytest.mark.parametrize(
        "text, where",
        [
            ("a { b: 1", "end of input"),
            ("a: 1 }", "1:6"),
            ("a: ", "end of input"),
            ("a 1", "1:3"),
            ("a: 1\n b: @", "2:5"),
            ("a: [1, 2", "']'"),
        ],
    )
    def test_errors_locate_the_problem(self, text, where):
        with pytest.raises(PbtxtError, match="src.pbtxt") as e:
            parse_pbtxt(text, source="src.pbtxt")
        assert where in str(e.value)

    def test_files(self, tmp_path):
        p = tmp_path / "x.pbtxt"
        with pytest.raises(FileNotFoundError, match="x.pbtxt"):
            read_pbtxt(p)
        p.write_text("kp_target { camera { fx: 1 } }")
        with pytest.raises(ValueError, match="x.pbtxt.*transform"):
            read_key_targets(p)
        p.write_text("kp_target { transform { element: 1 } }")
        with pytest.raises(ValueError, match="16 elements"):
            read_key_targets(p)


@pytest.fixture(scope="module")
def tod():
    return TODDataset(require_data("tod"))


class TestTOD:
    def test_frames_and_params(self, tod):
        assert len(tod) == 3
        p = tod.data_params()
        assert (p["resx"], p["resy"], p["num_kp"]) == (1280, 720, 2)
        assert p["camera"]["baseline"] == pytest.approx(0.120007)

    def test_values_from_the_files(self, tod):
        # hand-copied from bottle_0/texture_5_pose_0/000001_L.pbtxt and _R.pbtxt
        it = tod[0]
        assert it["frame"] == "000001"
        cam = it["camera"]
        assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"]) == pytest.approx(
            (675.61713, 675.61713, 632.1181, 338.28537)
        )
        assert it["baseline"] == pytest.approx(0.120007)
        np.testing.assert_allclose(
            it["K"], [[675.61713, 0, 632.1181], [0, 675.61713, 338.28537], [0, 0, 1]]
        )
        np.testing.assert_allclose(
            it["keypoints_left"],
            [[417.01191, 412.04999, 0.75923024], [417.13662, 479.85671, 0.78489091]],
        )
        np.testing.assert_allclose(it["keypoints_right"][:, 0], [310.22114, 313.83719])
        np.testing.assert_array_equal(it["visible_left"], [1.0, 1.0])
        T = it["transform_left"]
        assert T[0, 0] == pytest.approx(-0.75454066) and T[0, 3] == pytest.approx(0.35567248)
        assert T[2, 3] == pytest.approx(0.99051199)
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
        # the right camera sits one baseline to the right: t_R = t_L - (b, 0, 0)
        np.testing.assert_allclose(
            it["transform_right"][:, 3] - T[:, 3], [-0.120007, 0, 0, 0], atol=1e-7
        )
        np.testing.assert_allclose(it["transform_right"][:3, :3], T[:3, :3])
        assert len(it["proj_targets_left"]) == 6

    def test_stereo_depth_matches_z(self, tod):
        for it in tod:
            uL, uR = it["keypoints_left"][:, 0], it["keypoints_right"][:, 0]
            np.testing.assert_allclose(it["keypoints_left"][:, 1], it["keypoints_right"][:, 1])
            z = it["camera"]["fx"] * it["baseline"] / (uL - uR)
            np.testing.assert_allclose(z, it["keypoints_left"][:, 2], rtol=1e-4)
            # back-projection reprojects to (u, v)
            X = it["keypoints_cam"]
            p = X @ it["K"].T
            np.testing.assert_allclose(p[:, :2] / p[:, 2:], it["keypoints_2d"], atol=1e-9)

    def test_images_and_mask(self, tod):
        require("cv2")
        it = tod[1]
        assert it["image_left"].shape == (720, 1280, 3) and it["image_left"].dtype == np.uint8
        assert it["image_right"].shape == (720, 1280, 3)
        assert it["mask"].dtype == np.bool_ and it["mask"].shape == (720, 1280)
        assert 0 < it["mask"].mean() < 0.2
        # the keypoints (the bottle's top and bottom centres) lie on or near its mask
        ys, xs = np.nonzero(it["mask"])
        for u, v in it["keypoints_2d"]:
            assert np.min(np.hypot(xs - u, ys - v)) < 10

    def test_errors(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="nowhere"):
            TODDataset(tmp_path / "nowhere")
        with pytest.raises(FileNotFoundError, match="no TOD frames"):
            TODDataset(tmp_path)


# --------------------------------------------- consistency checks (from test_hardening.py)
class TestConsistency:
    def _tod(self, folder: Path, fx: float = 500.0, n_right: int = 2) -> Path:
        cv2 = require("cv2")
        folder.mkdir(parents=True, exist_ok=True)

        def record(n):
            kps = "".join(
                f"keypoints {{ u: {10 + i} v: 12 z: 0.5 visible: 1 }}\n" for i in range(n)
            )
            el = " ".join(f"element: {v}" for v in np.eye(4).ravel())
            return (
                f"kp_target {{ transform {{ {el} }}\n"
                f"camera {{ fx: {fx} fy: 500 cx: 32 cy: 24 baseline: 0.12 }}\n{kps}}}\n"
            )

        (folder / "000000_L.pbtxt").write_text(record(2))
        (folder / "000000_R.pbtxt").write_text(record(n_right))
        for side in ("L", "R"):
            cv2.imwrite(str(folder / f"000000_{side}.png"), np.zeros((48, 64, 3), np.uint8))
        return folder

    def test_tod_consistency(self, tmp_path):
        assert TODDataset(self._tod(tmp_path / "ok"))[0]["keypoints_2d"].shape == (2, 2)
        with pytest.raises(ValueError, match="fx must be"):
            TODDataset(self._tod(tmp_path / "fx", fx=0.0))[0]
        with pytest.raises(ValueError, match="000000_R.pbtxt: 3 keypoints"):
            TODDataset(self._tod(tmp_path / "lr", n_right=3))[0]
        cv2 = require("cv2")
        cv2.imwrite(str(tmp_path / "ok" / "000000_mask.png"), np.zeros((10, 10), np.uint8))
        with pytest.raises(ValueError, match="mask is"):
            TODDataset(tmp_path / "ok")[0]

    def test_deep_pbtxt(self):
        assert parse_pbtxt("a { " * 60 + "}" * 60)["a"]
        with pytest.raises(PbtxtError, match="nested deeper"):
            parse_pbtxt("a { " * 100_000 + "}" * 100_000, source="deep.pbtxt")


class TestSilentResults:
    """Non-finite keypoints and images of another size than the camera's are refused."""

    def _tod(
        self,
        folder: Path,
        kp: str = "u: 10 v: 12 z: 0.5",
        res: str = "resx: 64 resy: 48",
        image=(48, 64, 3),
    ) -> Path:
        cv2 = require("cv2")
        folder.mkdir(parents=True, exist_ok=True)
        el = " ".join(f"element: {v}" for v in np.eye(4).ravel())
        record = (
            f"kp_target {{ transform {{ {el} }}\n"
            f"camera {{ fx: 500 fy: 500 cx: 32 cy: 24 baseline: 0.12 {res} }}\n"
            f"keypoints {{ u: 5 v: 6 z: 0.4 }}\nkeypoints {{ {kp} }}\n}}\n"
        )
        for side in ("L", "R"):
            (folder / f"000000_{side}.pbtxt").write_text(record)
            cv2.imwrite(str(folder / f"000000_{side}.png"), np.zeros(image, np.uint8))
        return folder

    @pytest.mark.parametrize(
        "kp",
        [
            "u: nan v: 12 z: 0.5",
            "u: 10 v: inf z: 0.5",
            "u: 10 v: 12 z: -inf",
            "u: 10 v: 12 z: 0.5 visible: nan",
        ],
    )
    def test_non_finite_keypoints(self, tmp_path, kp):
        with pytest.raises(
            ValueError, match=r"000000_L.pbtxt: keypoints.* must be finite, keypoint 1"
        ):
            TODDataset(self._tod(tmp_path, kp=kp))[0]
        with pytest.raises(ValueError, match="must be finite"):
            read_key_targets(tmp_path / "000000_L.pbtxt")

    def test_image_size_against_the_record_camera(self, tmp_path):
        assert TODDataset(self._tod(tmp_path / "ok"))[0]["image_left"].shape == (48, 64, 3)
        with pytest.raises(
            ValueError, match=r"000000_L.png: image is 32x24, 000000_L.pbtxt camera says 64x48"
        ):
            TODDataset(self._tod(tmp_path / "half", image=(24, 32, 3)))[0]

    def test_image_size_against_data_params(self, tmp_path):
        folder = self._tod(tmp_path, res="")
        assert TODDataset(folder)[0]["image_left"].shape == (48, 64, 3)
        (folder / "data_params.pbtxt").write_text("resx: 1280 resy: 720 num_kp: 2\n")
        with pytest.raises(ValueError, match=r"image is 64x48, data_params.pbtxt says 1280x720"):
            TODDataset(folder)[0]
        (folder / "data_params.pbtxt").write_text("resx: 64.5 resy: 48\n")
        with pytest.raises(ValueError, match="'resx' must be a whole number"):
            TODDataset(folder).data_params()

    def test_principal_point_outside_the_image(self, tmp_path):
        with pytest.raises(ValueError, match="principal point"):
            TODDataset(self._tod(tmp_path, res="", image=(20, 30, 3)))[0]
