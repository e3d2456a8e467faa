"""End to end: a rendered scene with a known pose -> fields -> vote -> PnP -> the pose back."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from conftest import require

require("cv2")
require("trimesh")

from kdfvote.cli.demo_synthetic import make_scene, run_demo  # noqa: E402
from kdfvote.evaluation import metrics  # noqa: E402
from kdfvote.pipeline import PoseEstimator, pose_from_fields  # noqa: E402


class TestPoseFromFields:
    @pytest.mark.parametrize("seed", [0, 1, 2])
    def test_exact_fields_give_the_pose(self, seed):
        s = make_scene(seed, sigma=0.0, outliers=0.0)
        for weighted in (False, True):
            pose = pose_from_fields(s.distances, s.mask, s.K, s.keypoints_3d, weighted=weighted)
            assert np.abs(pose.keypoints_2d - s.keypoints_2d).max() < 0.01
            assert metrics.re(pose.R, s.R) < 0.05
            assert metrics.te(pose.t, s.t) < 0.5  # mm, at ~0.5 m
            assert metrics.proj(pose.R, pose.t, s.R, s.t, s.K, s.points) < 0.01

    @pytest.mark.parametrize("seed", [3, 4, 5])
    def test_noisy_fields_give_a_correct_pose(self, seed):
        # 1 px noise and 10 % outliers: well within ADD < 10 % of the diameter and 2D proj < 5 px.
        s = make_scene(seed, sigma=1.0, outliers=0.1)
        pose = pose_from_fields(s.distances, s.mask, s.K, s.keypoints_3d, weighted=True)
        assert metrics.add(pose.R, pose.t, s.R, s.t, s.points) < 0.02 * s.diameter
        assert metrics.proj(pose.R, pose.t, s.R, s.t, s.K, s.points) < 1.0
        assert metrics.re(pose.R, s.R) < 1.0

    def test_too_few_keypoints_is_an_error(self):
        s = make_scene(0, sigma=0.0, outliers=0.0)
        with pytest.raises(ValueError, match="keypoints"):
            pose_from_fields(s.distances[:3], s.mask, s.K, s.keypoints_3d[:3])
        with pytest.raises(ValueError, match="distances"):
            pose_from_fields(s.distances, s.mask, s.K, s.keypoints_3d[:4])


class _FieldsModel:
    """Stands in for a trained network: returns the scene's fields and mask."""

    def __init__(self, scene):
        self.scene = scene

    def eval(self):
        return self

    def predict_fields(self, image):
        assert image.shape == self.scene.image.shape
        return SimpleNamespace(
            distances=self.scene.distances[None], mask=self.scene.mask[None].astype(np.float32)
        )


class TestPoseEstimator:
    def test_estimate_runs_the_chain(self):
        s = make_scene(6, sigma=0.5, outliers=0.05)
        est = PoseEstimator(_FieldsModel(s), s.keypoints_3d)
        pose = est(s.image, s.K)
        assert metrics.add(pose.R, pose.t, s.R, s.t, s.points) < 0.02 * s.diameter
        assert pose.used.all() and pose.covariance.shape == (9, 2, 2)

    def test_needs_keypoints(self):
        s = make_scene(6)
        with pytest.raises(ValueError, match="keypoints_3d"):
            PoseEstimator(_FieldsModel(s))


class TestDemo:
    def test_demo_writes_a_picture_and_reports_a_correct_pose(self, tmp_path, capsys):
        res = run_demo(seed=0, out=tmp_path / "demo.png")
        assert (tmp_path / "demo.png").stat().st_size > 1000
        assert res["add_mm"] < 0.1 * res["diameter_mm"]
        assert "ADD" in res["report"] and "correct at 10 %" in res["report"]
        assert capsys.readouterr().out == ""  # library code prints nothing; the CLI prints it
