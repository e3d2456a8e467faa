"""kdfvote.pipeline: fields -> vote -> PnP (``pose_from_fields``): what PnP used is what the pose
reports, and keypoints the vote did not support never reach PnP."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.voting import VoteResult

from conftest import correspondences, require


class TestPoseFromFields:
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])

    def _fake_vote(self, monkeypatch, res):
        import kdfvote.pipeline as P

        monkeypatch.setattr(P, "vote", lambda *a, **k: res)
        return P

    def test_pose_used_is_what_pnp_used(self, monkeypatch):
        require("cv2")
        obj, img, R, t = correspondences(self.K)
        cov = np.tile(np.eye(2), (8, 1, 1))
        cov[2] = np.inf  # the weighted PnP leaves this keypoint out
        res = VoteResult(img, np.full(8, 100), np.full(8, 200), np.full(8, 0.5), cov)
        P = self._fake_vote(monkeypatch, res)
        pose = P.pose_from_fields(np.zeros((8, 4, 4)), np.ones((4, 4)), self.K, obj)
        assert pose.used.tolist() == [True, True, False] + [True] * 5
        np.testing.assert_allclose(pose.t, t, atol=1e-6)

    def test_unsupported_keypoints_are_left_out(self, monkeypatch):
        require("cv2")
        obj, img, R, t = correspondences(self.K)
        kp = img.copy()
        kp[5] += 85.0  # 4 voters, no inlier, 85 px off: must not reach PnP
        scores, counts = np.full(8, 100), np.full(8, 200)
        scores[5], counts[5] = 0, 4
        res = VoteResult(kp, scores, counts, scores / counts, None)
        P = self._fake_vote(monkeypatch, res)
        pose = P.pose_from_fields(np.zeros((8, 4, 4)), np.ones((4, 4)), self.K, obj, weighted=False)
        assert not pose.used[5] and pose.used.sum() == 7
        np.testing.assert_allclose(pose.t, t, atol=1e-6)
        assert P.supported_keypoints(res, min_voters=0, min_inliers=0).all()
        assert P.supported_keypoints(res, min_voters=300).sum() == 0
        with pytest.raises(ValueError, match="min_inliers"):
            P.supported_keypoints(res, min_inliers=-1)

    def test_a_fit_behind_the_camera_is_refused(self, monkeypatch):
        """Whatever the solver fits, a pose with a model keypoint at or behind the camera plane
        is no view at all (the Lite0 swab model on uniform noise got one, with confidence 0.7):
        an error naming how many keypoints and their depths, not a pose."""
        obj, img, _, t = correspondences(self.K)
        res = VoteResult(img, np.full(8, 100), np.full(8, 200), np.full(8, 0.9), None)
        P = self._fake_vote(monkeypatch, res)

        def fit_at(t_fit):
            fitted = (np.eye(3), np.asarray(t_fit, float), np.ones(8, bool))
            monkeypatch.setattr(P, "solve_pnp", lambda *a, **k: fitted)
            return P.pose_from_fields(
                np.zeros((8, 4, 4)), np.ones((4, 4)), self.K, obj, weighted=False
            )

        assert fit_at([0, 0, 1 - obj[:, 2].min()]).confidence == pytest.approx(0.9)  # 1 in front
        for t_fit in ([0, 0, -obj[:, 2].min()], -t):  # the nearest keypoint at z = 0; mirrored
            with pytest.raises(ValueError, match=r"keypoints at or behind the camera \(z = "):
                fit_at(t_fit)
