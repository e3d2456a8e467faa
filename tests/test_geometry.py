"""kdfvote.geometry: projection (both argument orders), PnP (plain / RANSAC / weighted), stereo,
Procrustes."""

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest

from kdfvote.geometry import (
    procrustes,
    project,
    random_rotation,
    refine_pnp_weighted,
    reprojection_errors,
    solve_pnp,
    stereo_pose,
    triangulate_stereo,
)

from conftest import correspondences, require, require_data

cv2 = require("cv2")

K_LMO = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def _rot(rvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]


def _rot_err_deg(Ra, Rb) -> float:
    c = (np.trace(Ra @ Rb.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def _scene(n=9, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3)) * 50.0
    R = _rot([0.3, -0.2, 0.5])
    t = np.array([10.0, -20.0, 800.0])
    return X, R, t, project(X, K_LMO, R, t)


def _lmo_ape():
    """ape (obj 1): vertices, PVNet keypoints and the GT pose in LM-O test frame 3."""
    trimesh = require("trimesh")
    from kdfvote.keypoints import pvnet_keypoints

    verts = np.asarray(
        trimesh.load(require_data("lmo", "models", "obj_000001.ply"), process=False).vertices
    )
    gt = json.loads(require_data("lmo", "test", "000002", "scene_gt.json").read_text())["3"]
    gt = next(g for g in gt if g["obj_id"] == 1)
    R = np.array(gt["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
    t = np.array(gt["cam_t_m2c"], dtype=np.float64)
    return verts, pvnet_keypoints(verts), R, t


class TestProject:
    def test_hand_computed(self):
        K = np.array([[100.0, 0, 50], [0, 100.0, 60], [0, 0, 1]])
        uv = project([[1.0, 2.0, 4.0]], K, np.eye(3), np.zeros(3))
        np.testing.assert_allclose(uv, [[75.0, 110.0]])

    def test_matches_opencv(self):
        X, R, t, uv = _scene()
        cv_uv = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K_LMO, None)[0].reshape(-1, 2)
        np.testing.assert_allclose(uv, cv_uv, atol=1e-9)
        assert uv.dtype == np.float64 and uv.shape == (9, 2)

    def test_cardinality_stacked(self):
        X, R, t, uv = _scene()
        Rs = np.stack([R, np.eye(3)])
        ts = np.stack([t, [0, 0, 500.0]])
        out = project(X, K_LMO, Rs, ts)
        assert out.shape == (2, 9, 2)
        np.testing.assert_allclose(out[0], uv)
        np.testing.assert_allclose(out[1], project(X, K_LMO, np.eye(3), [0, 0, 500.0]))
        np.testing.assert_allclose(project(X, K_LMO, R, t.reshape(3, 1)), uv)

    def test_exception(self):
        X, R, t, _ = _scene()
        with pytest.raises(ValueError, match="K"):
            project(X, np.eye(2), R, t)
        with pytest.raises(ValueError, match="R"):
            project(X, K_LMO, np.eye(4), t)
        with pytest.raises(ValueError, match="t"):
            project(X, K_LMO, R, np.zeros(4))
        with pytest.raises(ValueError, match="points"):
            project(X[:, :2], K_LMO, R, t)

    def test_new_order_does_not_warn(self):
        X, R, t, _ = _scene(3)  # 3 points: X is (3, 3) like K and R, yet nothing is ambiguous
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            uv = project(X, K_LMO, R, t)
            project(X, K_LMO, np.stack([R, R]), np.stack([t, t]))
        cv_uv = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K_LMO, None)[0].reshape(-1, 2)
        np.testing.assert_allclose(uv, cv_uv, atol=1e-9)

    @pytest.mark.parametrize("n", [3, 9])
    def test_old_order_warns_and_gives_the_same(self, n):
        X, R, t, uv = _scene(n)
        for t_old in (t, t.reshape(3, 1), t.tolist()):
            with pytest.warns(DeprecationWarning, match=r"project\(points, K, R, t\)"):
                np.testing.assert_array_equal(project(K_LMO, R, t_old, X), uv)
        Rs, ts = np.stack([R, np.eye(3)]), np.stack([t, [0, 0, 500.0]])
        with pytest.warns(DeprecationWarning):
            np.testing.assert_array_equal(project(K_LMO, Rs, ts, X), project(X, K_LMO, Rs, ts))

    def test_render_alias_is_the_same_function(self):
        from kdfvote.data.render import project_points

        assert project_points is project


class TestSolvePnP:
    @pytest.mark.parametrize("method", ["epnp", "sqpnp", "ap3p", "iterative"])
    @pytest.mark.parametrize("n", [4, 9])
    def test_exact(self, method, n):
        X, R, t, uv = _scene(n)
        Re, te = solve_pnp(X, uv, K_LMO, method=method)
        assert Re.shape == (3, 3) and te.shape == (3,)
        assert Re.dtype == np.float64 and te.dtype == np.float64
        np.testing.assert_allclose(Re, R, atol=1e-6)
        np.testing.assert_allclose(te, t, atol=1e-3)

    @pytest.mark.parametrize("method", ["epnp", "sqpnp", "ap3p", "iterative"])
    def test_noisy_recovers_pose(self, method):
        verts, kp, R, t = _lmo_ape()
        uv = project(kp, K_LMO, R, t)
        rng = np.random.default_rng(3)
        Re, te = solve_pnp(kp, uv + rng.normal(size=uv.shape) * 0.5, K_LMO, method=method)
        assert _rot_err_deg(Re, R) < 3.0
        assert np.linalg.norm(te - t) < 0.02 * np.linalg.norm(t)
        assert np.abs(Re @ Re.T - np.eye(3)).max() < 1e-9 and np.linalg.det(Re) > 0

    def test_ransac_rejects_outliers(self):
        X, R, t, uv = _scene(12, seed=1)
        rng = np.random.default_rng(0)
        noisy = uv + rng.normal(size=uv.shape) * 0.3
        noisy[[2, 7]] += [60.0, -45.0]
        Re, te, inl = solve_pnp(X, noisy, K_LMO, ransac=True, return_inliers=True)
        assert inl.dtype == bool and inl.shape == (12,)
        assert not inl[2] and not inl[7] and inl.sum() == 10
        assert _rot_err_deg(Re, R) < 1.0 and np.linalg.norm(te - t) < 10.0
        # without RANSAC the outliers pull the pose away
        Rp, tp = solve_pnp(X, noisy, K_LMO)
        assert np.linalg.norm(tp - t) > np.linalg.norm(te - t)

    def test_weighted_beats_unweighted(self):
        """3 of 9 keypoints 10x noisier: weighting by their covariance helps (30 seeded trials)."""
        verts, kp, R, t = _lmo_ape()
        uv = project(kp, K_LMO, R, t)
        sigma = np.full(9, 1.0)
        sigma[[0, 3, 6]] = 10.0
        cov = (sigma**2)[:, None, None] * np.eye(2)
        err = {"plain": [], "weighted": []}
        for seed in range(30):
            obs = uv + np.random.default_rng(seed).normal(size=uv.shape) * sigma[:, None]
            for name, w in (("plain", None), ("weighted", cov)):
                Re, te = solve_pnp(kp, obs, K_LMO, weights=w)
                err[name].append((_rot_err_deg(Re, R), np.linalg.norm(te - t)))
        plain = np.median(err["plain"], axis=0)
        weighted = np.median(err["weighted"], axis=0)
        # measured (docs/geometry.md): plain 10.4 deg / 113 mm, weighted 3.4 deg / 38 mm
        assert weighted[0] < 0.6 * plain[0], (weighted, plain)
        assert weighted[1] < 0.6 * plain[1], (weighted, plain)

    def test_ransac_then_weighted(self):
        X, R, t, uv = _scene(12, seed=1)
        noisy = uv + np.random.default_rng(1).normal(size=uv.shape) * 0.3
        noisy[5] += [80.0, 0.0]
        cov = np.tile(np.eye(2) * 0.09, (12, 1, 1))
        Re, te, inl = solve_pnp(X, noisy, K_LMO, ransac=True, weights=cov, return_inliers=True)
        assert not inl[5] and inl.sum() == 11
        assert _rot_err_deg(Re, R) < 1.0 and np.linalg.norm(te - t) < 10.0
        Rn, tn = solve_pnp(X, uv, K_LMO, refine=False)  # the bare EPnP start is exact too
        np.testing.assert_allclose(tn, t, atol=1e-3)

    def test_weighted_skips_nonfinite_covariance(self):
        X, R, t, uv = _scene(9)
        obs = uv.copy()
        obs[4] = np.nan  # a keypoint the vote could not place
        cov = np.tile(np.eye(2), (9, 1, 1))
        cov[4] = np.inf
        Re, te, used = solve_pnp(X, obs, K_LMO, weights=cov, return_inliers=True)
        assert not used[4] and used.sum() == 8
        np.testing.assert_allclose(Re, R, atol=1e-8)
        np.testing.assert_allclose(te, t, atol=1e-5)

    def test_weighted_identity_equals_lm(self):
        X, R, t, uv = _scene(9, seed=2)
        obs = uv + np.random.default_rng(5).normal(size=uv.shape)
        R0, t0 = solve_pnp(X, obs, K_LMO)
        R1, t1 = solve_pnp(X, obs, K_LMO, weights=np.tile(np.eye(2) * 4.0, (9, 1, 1)))
        # the same minimiser (the cost is flat there: OpenCV's LM stops ~1e-7 away)
        np.testing.assert_allclose(R1, R0, atol=1e-6)
        np.testing.assert_allclose(t1, t0, atol=1e-4)

        def cost(Rm, tv):
            return np.sum((project(X, K_LMO, Rm, tv) - obs) ** 2)

        assert cost(R1, t1) <= cost(R0, t0) + 1e-9

    def test_weighted_anisotropic_is_mahalanobis_optimum(self):
        X, R, t, uv = _scene(9, seed=4)
        rng = np.random.default_rng(0)
        A = rng.normal(size=(9, 2, 2))
        cov = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(2)
        obs = uv + np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(9, 2)))
        Rw, tw = solve_pnp(X, obs, K_LMO, weights=cov)
        inv = np.linalg.inv(cov)

        def cost(Rm, tv):
            r = project(X, K_LMO, Rm, tv) - obs
            return float(np.einsum("ni,nij,nj->", r, inv, r))

        c0 = cost(Rw, tw)
        # a stationary point: small perturbations in every direction do not lower the cost
        for k in range(6):
            for s in (-1, 1):
                d = np.zeros(6)
                d[k] = s * (1e-4 if k < 3 else 1e-2)
                assert cost(_rot(d[:3]) @ Rw, tw + d[3:]) >= c0 - 1e-9
        assert c0 <= cost(*solve_pnp(X, obs, K_LMO))

    def test_weighted_with_vote_covariance(self):
        """End to end: fields of 9 projected keypoints -> vote(refine=True) -> weighted PnP."""
        import kdfvote

        verts, kp, R, t = _lmo_ape()
        uv = project(kp, K_LMO, R, t)
        x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 20
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 20
        ys, xs = np.mgrid[y0:y1, x0:x1]
        rng = np.random.default_rng(0)
        kdf = np.stack([np.hypot(xs - u, ys - v) for u, v in uv])
        kdf = np.abs(kdf + rng.normal(size=kdf.shape) * 0.5).astype(np.float32)
        mask = np.ones(kdf.shape[1:], dtype=bool)
        res = kdfvote.vote(kdf, mask, refine=True, seed=0)
        found = res.keypoints + [x0, y0]
        Re, te = solve_pnp(kp, found, K_LMO, weights=res.covariance)
        assert _rot_err_deg(Re, R) < 2.0 and np.linalg.norm(te - t) < 20.0
        assert reprojection_errors(K_LMO, Re, te, kp, found).max() < 1.0

    def test_exception(self):
        X, R, t, uv = _scene(9)
        with pytest.raises(ValueError, match="at least 4"):
            solve_pnp(X[:3], uv[:3], K_LMO)
        with pytest.raises(ValueError, match="object_points must be finite"):
            solve_pnp(np.where(np.eye(9, 3, dtype=bool), np.nan, X), uv, K_LMO)
        bad = uv.copy()
        bad[1, 0] = np.inf
        with pytest.raises(ValueError, match="image_points must be finite"):
            solve_pnp(X, bad, K_LMO)
        line = np.outer(np.arange(9.0), [1.0, 2.0, 3.0])
        with pytest.raises(ValueError, match="collinear"):
            solve_pnp(line, uv, K_LMO)
        with pytest.raises(ValueError, match="distinct"):
            solve_pnp(np.repeat(X[:3], 3, axis=0), uv, K_LMO)
        with pytest.raises(ValueError, match="image_points are collinear"):
            solve_pnp(X, np.repeat(uv[:1], 9, axis=0), K_LMO)
        with pytest.raises(ValueError, match=r"object_points must have shape \(N, 3\)"):
            solve_pnp(X[:, :2], uv, K_LMO)
        with pytest.raises(ValueError, match="same number"):
            solve_pnp(X, uv[:8], K_LMO)
        with pytest.raises(ValueError, match="method"):
            solve_pnp(X, uv, K_LMO, method="dlt")
        with pytest.raises(ValueError, match="K"):
            solve_pnp(X, uv, np.zeros((3, 3)))
        with pytest.raises(ValueError, match="weights must have shape"):
            solve_pnp(X, uv, K_LMO, weights=np.ones((9, 2)))
        neg = np.tile(-np.eye(2), (9, 1, 1))
        with pytest.raises(ValueError, match="positive-definite"):
            solve_pnp(X, uv, K_LMO, weights=neg)
        inf = np.full((9, 2, 2), np.inf)
        inf[:3] = np.eye(2)
        with pytest.raises(ValueError, match="at least 4 points with finite weights"):
            solve_pnp(X, uv, K_LMO, weights=inf)


class TestRefinePnpWeighted:
    def test_converges_from_perturbed_start(self):
        X, R, t, uv = _scene(9)
        cov = np.tile(np.eye(2), (9, 1, 1))
        Rr, tr = refine_pnp_weighted(X, uv, K_LMO, _rot([0.05, -0.03, 0.02]) @ R, t + 5.0, cov)
        np.testing.assert_allclose(Rr, R, atol=1e-9)
        np.testing.assert_allclose(tr, t, atol=1e-6)

    def test_exception(self):
        X, R, t, uv = _scene(9)
        with pytest.raises(ValueError, match="covariances"):
            refine_pnp_weighted(X, uv, K_LMO, R, t, np.ones((8, 2, 2)))
        with pytest.raises(ValueError, match="behind the camera"):
            refine_pnp_weighted(X, uv, K_LMO, R, -t, np.tile(np.eye(2), (9, 1, 1)))


def _tod_records():
    """(camera dict, [(L (2, 5) u v x y z, R (2, 5))] per frame) from the KeyTargets pbtxt files."""
    folder = require_data("tod", "bottle_0", "texture_5_pose_0")

    def parse(path):
        block = path.read_text().split("proj_targets")[0]  # the kp_target record
        cam = {
            k: float(re.search(rf"\b{k}:\s*([-+0-9.eE]+)", block).group(1))
            for k in ("fx", "fy", "cx", "cy", "baseline")
        }
        kps = [
            [float(re.search(rf"\b{k}:\s*([-+0-9.eE]+)", b).group(1)) for k in "uvxyz"]
            for b in re.findall(r"keypoints \{([^}]*)\}", block)
        ]
        return cam, np.array(kps)

    frames = []
    for i in (1, 2, 3):
        cam, left = parse(folder / f"{i:06d}_L.pbtxt")
        _, right = parse(folder / f"{i:06d}_R.pbtxt")
        frames.append((left, right))
    return cam, frames


def _tod_model_keypoints():
    """Centres of the kp.000 / kp.001 marker cubes in objects/bottle_0.obj (metres)."""
    text = require_data("tod", "objects", "bottle_0.obj").read_text()
    out = []
    for part in re.split(r"^o ", text, flags=re.M)[1:]:
        name, *lines = part.splitlines()
        if name.startswith("kp."):
            v = [[float(x) for x in ln.split()[1:4]] for ln in lines if ln.startswith("v ")]
            out.append(np.mean(v, axis=0))
    return np.array(out)


class TestTriangulateStereo:
    def test_hand_computed(self):
        # fx = 500, b = 0.1, d = 25 px -> Z = 2; X = (300 - 250) * 2 / 500 = 0.2;
        # Y = (10 - 50) * 2 / 400 = -0.2
        p = triangulate_stereo([[300.0, 10.0]], [[275.0, 10.0]], 500, 400, 250, 50, 0.1)
        np.testing.assert_allclose(p, [[0.2, -0.2, 2.0]])

    def test_tod_labels_depth(self):
        cam, frames = _tod_records()
        lengths = []
        for left, right in frames:
            pts = triangulate_stereo(left[:, :2], right[:, :2], **cam)
            assert pts.shape == (2, 3) and pts.dtype == np.float64
            np.testing.assert_allclose(pts[:, 2], left[:, 4], atol=1e-5)
            np.testing.assert_allclose(pts[:, 2], right[:, 4], atol=1e-5)
            lengths.append(np.linalg.norm(pts[0] - pts[1]))
        # the bottle is rigid: the keypoint distance is the same in every frame
        assert np.ptp(lengths) < 1e-6
        model = _tod_model_keypoints()
        assert abs(lengths[0] - np.linalg.norm(model[0] - model[1])) < 3e-3

    def test_exception(self):
        with pytest.raises(ValueError, match="disparity"):
            triangulate_stereo([[100.0, 5.0]], [[100.0, 5.0]], 500, 500, 0, 0, 0.1)
        with pytest.raises(ValueError, match="disparity"):
            triangulate_stereo([[100.0, 5.0]], [[120.0, 5.0]], 500, 500, 0, 0, 0.1)
        with pytest.raises(ValueError, match="baseline"):
            triangulate_stereo([[100.0, 5.0]], [[90.0, 5.0]], 500, 500, 0, 0, 0.0)
        with pytest.raises(ValueError, match="fx"):
            triangulate_stereo([[100.0, 5.0]], [[90.0, 5.0]], -1, 500, 0, 0, 0.1)
        with pytest.raises(ValueError, match="same shape"):
            triangulate_stereo([[100.0, 5.0]], [[90.0, 5.0], [1, 1]], 500, 500, 0, 0, 0.1)
        with pytest.raises(ValueError, match="uv_left"):
            triangulate_stereo([[np.nan, 5.0]], [[90.0, 5.0]], 500, 500, 0, 0, 0.1)


class TestProcrustes:
    def test_random_rigid(self):
        rng = np.random.default_rng(0)
        for _ in range(20):
            src = rng.normal(size=(rng.integers(3, 20), 3))
            R, t = random_rotation(rng), rng.normal(size=3) * 10
            Rf, tf = procrustes(src, src @ R.T + t)
            np.testing.assert_allclose(Rf, R, atol=1e-9)
            np.testing.assert_allclose(tf, t, atol=1e-8)

    def test_noisy(self):
        rng = np.random.default_rng(1)
        src = rng.normal(size=(50, 3))
        R, t = random_rotation(rng), rng.normal(size=3)
        Rf, tf = procrustes(src, src @ R.T + t + rng.normal(size=(50, 3)) * 0.01)
        assert _rot_err_deg(Rf, R) < 1.0 and np.linalg.norm(tf - t) < 0.01

    def test_reflection_is_never_returned(self):
        rng = np.random.default_rng(2)
        src = rng.normal(size=(10, 3))
        mirrored = src * [1.0, 1.0, -1.0]
        # the unconstrained orthogonal fit would be the mirror itself (det -1) ...
        u, _, vt = np.linalg.svd((src - src.mean(0)).T @ (mirrored - mirrored.mean(0)))
        assert np.linalg.det(vt.T @ u.T) < 0
        # ... procrustes returns a proper rotation, the best one (no rotation fits better)
        Rf, tf = procrustes(src, mirrored)
        assert np.linalg.det(Rf) == pytest.approx(1.0) and np.allclose(Rf @ Rf.T, np.eye(3))
        cost = np.sum((src @ Rf.T + tf - mirrored) ** 2)
        for _ in range(200):
            Rr = random_rotation(rng)
            tr = mirrored.mean(0) - Rr @ src.mean(0)
            assert cost <= np.sum((src @ Rr.T + tr - mirrored) ** 2) + 1e-9

    def test_planar_points_with_reflected_svd(self):
        rng = np.random.default_rng(3)
        src = np.c_[rng.normal(size=(6, 2)), np.zeros(6)]
        R, t = random_rotation(rng), rng.normal(size=3)
        Rf, tf = procrustes(src, src @ R.T + t)
        np.testing.assert_allclose(Rf, R, atol=1e-9)
        assert np.linalg.det(Rf) == pytest.approx(1.0)

    def test_collinear_axis_keypoints(self):
        src = np.array([[0.0, 0, 0.048], [0.0, 0, -0.040]])
        R = _rot([0.4, -1.1, 0.3])
        t = np.array([0.1, 0.2, 0.8])
        Rf, tf = procrustes(src, src @ R.T + t)
        np.testing.assert_allclose(src @ Rf.T + tf, src @ R.T + t, atol=1e-12)
        assert np.linalg.det(Rf) == pytest.approx(1.0)

    def test_exception(self):
        with pytest.raises(ValueError, match="coincident"):
            procrustes(np.ones((4, 3)), np.zeros((4, 3)))
        with pytest.raises(ValueError, match="at least 2"):
            procrustes(np.ones((1, 3)), np.zeros((1, 3)))
        with pytest.raises(ValueError, match="same shape"):
            procrustes(np.zeros((4, 3)), np.zeros((5, 3)))
        with pytest.raises(ValueError, match="src"):
            procrustes(np.zeros((4, 2)), np.zeros((4, 2)))


class TestStereoPose:
    def test_synthetic(self):
        rng = np.random.default_rng(0)
        fx, fy, cx, cy, b = 675.6, 675.6, 632.1, 338.3, 0.12
        model = rng.normal(size=(6, 3)) * 0.05
        R, t = random_rotation(rng), np.array([0.05, -0.02, 0.7])
        cam = model @ R.T + t
        ul = fx * cam[:, 0] / cam[:, 2] + cx
        ur = fx * (cam[:, 0] - b) / cam[:, 2] + cx
        v = fy * cam[:, 1] / cam[:, 2] + cy
        Rf, tf = stereo_pose(np.c_[ul, v], np.c_[ur, v], model, fx, fy, cx, cy, b)
        np.testing.assert_allclose(Rf, R, atol=1e-9)
        np.testing.assert_allclose(tf, t, atol=1e-9)

    def test_tod(self):
        cam, frames = _tod_records()
        model = _tod_model_keypoints()
        for left, right in frames:
            R, t = stereo_pose(left[:, :2], right[:, :2], model, **cam)
            pts = triangulate_stereo(left[:, :2], right[:, :2], **cam)
            # the fit is as good as the 2.1 mm length mismatch between markers and labels allows
            assert np.linalg.norm(model @ R.T + t - pts, axis=1).max() < 2e-3

    def test_exception(self):
        with pytest.raises(ValueError, match="model_keypoints"):
            stereo_pose([[100.0, 5], [50, 5]], [[90.0, 5], [40, 5]], np.ones((3, 3)), 1, 1, 0, 0, 1)


# ------------------------------------------------------ silent results: magnitudes, degenerate


class TestPnPMagnitudes:
    """Model units of any size give the same pose (solved at unit scale); pixels and K beyond
    MAX_PIXEL, or a solver that returns NaN, are errors, never a pose."""

    @pytest.mark.parametrize("scale", [1e-150, 1e-6, 1e6, 1e150])
    @pytest.mark.parametrize(
        "kw",
        [{}, {"method": "sqpnp"}, {"method": "ap3p"}, {"method": "iterative"}, {"ransac": True}],
    )
    def test_object_points_of_any_magnitude(self, scale, kw):
        X, R, t, uv = _scene(9)
        Rs, ts = solve_pnp(X * scale, uv, K_LMO, **kw)
        assert _rot_err_deg(Rs, R) < 1e-6
        np.testing.assert_allclose(ts / scale, t, rtol=1e-8)

    @pytest.mark.parametrize("scale", [1e-150, 1e150])
    def test_weighted_of_any_magnitude(self, scale):
        X, R, t, uv = _scene(9)
        cov = np.tile(np.eye(2), (9, 1, 1))
        Rs, ts = solve_pnp(X * scale, uv, K_LMO, weights=cov)
        assert _rot_err_deg(Rs, R) < 1e-6
        np.testing.assert_allclose(ts / scale, t, rtol=1e-8)
        start = _rot([0.05, -0.03, 0.02]) @ R
        Rr, tr = refine_pnp_weighted(X * scale, uv, K_LMO, start, (t + 5.0) * scale, cov)
        assert _rot_err_deg(Rr, R) < 1e-6
        np.testing.assert_allclose(tr / scale, t, rtol=1e-8)

    def test_pixels_and_K_beyond_the_limit(self):
        from kdfvote.geometry import MAX_PIXEL

        X, R, t, uv = _scene(9)
        with pytest.raises(ValueError, match="image_points must be pixel coordinates"):
            solve_pnp(X, uv * 1e150, K_LMO)
        with pytest.raises(ValueError, match="image_points must be pixel coordinates"):
            solve_pnp(X, uv + 2 * MAX_PIXEL, K_LMO)
        with pytest.raises(ValueError, match="K must hold pixel values"):
            solve_pnp(X, uv, np.diag([1e150, 1e150, 1.0]))
        cov = np.tile(np.eye(2), (9, 1, 1))
        with pytest.raises(ValueError, match="image_points must be pixel coordinates"):
            refine_pnp_weighted(X, uv * 1e150, K_LMO, R, t, cov)

    def test_non_finite_inputs_name_themselves(self):
        X, R, t, uv = _scene(9)
        for bad in (np.nan, np.inf):
            K = K_LMO.copy()
            K[0, 2] = bad
            with pytest.raises(ValueError, match="K must be finite"):
                solve_pnp(X, uv, K)
            Xb, uvb = X.copy(), uv.copy()
            Xb[3, 1], uvb[2, 0] = bad, bad
            with pytest.raises(ValueError, match="object_points must be finite"):
                solve_pnp(Xb, uv, K_LMO)
            with pytest.raises(ValueError, match="image_points must be finite"):
                solve_pnp(X, uvb, K_LMO)

    def test_a_nan_solution_is_an_error_not_a_pose(self, monkeypatch):
        X, _, _, uv = _scene(9)
        nan = np.full((3, 1), np.nan)
        monkeypatch.setattr(cv2, "solvePnP", lambda *a, **k: (True, nan, nan))
        with pytest.raises(ValueError, match="no finite pose"):
            solve_pnp(X, uv, K_LMO, refine=False)

    def test_an_opencv_error_is_a_runtime_error(self, monkeypatch):
        X, _, _, uv = _scene(9)

        def fail(*a, **k):
            raise cv2.error("boom")

        monkeypatch.setattr(cv2, "solvePnP", fail)
        with pytest.raises(RuntimeError, match="OpenCV's sqpnp solver failed"):
            solve_pnp(X, uv, K_LMO, method="sqpnp")


class TestRefinePnpWeightedStart:
    def test_the_start_must_be_a_rotation_and_finite(self):
        X, R, t, uv = _scene(9)
        cov = np.tile(np.eye(2), (9, 1, 1))
        with pytest.raises(ValueError, match="R must be a rotation matrix"):
            refine_pnp_weighted(X, uv, K_LMO, 2 * R, t, cov)  # scaled: a plausible pose before
        with pytest.raises(ValueError, match="R must be a rotation matrix"):
            refine_pnp_weighted(X, uv, K_LMO, R * [1, 1, -1], t, cov)  # a reflection
        with pytest.raises(ValueError, match="R must be finite"):
            refine_pnp_weighted(X, uv, K_LMO, np.full((3, 3), np.nan), t, cov)
        with pytest.raises(ValueError, match="t must be finite"):
            refine_pnp_weighted(X, uv, K_LMO, R, [np.nan, 0, 800], cov)
        with pytest.raises(ValueError, match="R must have shape"):
            refine_pnp_weighted(X, uv, K_LMO, np.eye(2), t, cov)

    @pytest.mark.parametrize("bad", [2.5, 10.0, None, 1 + 0j, True, np.array([10], object)])
    def test_max_iter_must_be_an_integer(self, bad):
        X, R, t, uv = _scene(9)
        cov = np.tile(np.eye(2), (9, 1, 1))
        with pytest.raises(TypeError, match="max_iter"):
            refine_pnp_weighted(X, uv, K_LMO, R, t, cov, max_iter=bad)
        with pytest.raises(ValueError, match="max_iter"):
            refine_pnp_weighted(X, uv, K_LMO, R, t, cov, max_iter=0)
        with pytest.raises(ValueError, match="tol"):
            refine_pnp_weighted(X, uv, K_LMO, R, t, cov, tol=float("nan"))


class TestProcrustesDegenerate:
    def test_coincident_targets_are_an_error_not_a_rotation(self):
        src = np.random.default_rng(0).normal(size=(6, 3))
        with pytest.raises(ValueError, match="dst points are all coincident"):
            procrustes(src, np.ones((6, 3)))  # was: the identity and the target's centre
        with pytest.raises(ValueError, match="src points are all coincident"):
            procrustes(np.ones((6, 3)), src)

    def test_collinear_targets_of_planar_sources(self):
        src = np.random.default_rng(0).normal(size=(6, 3))
        line = np.outer(np.arange(6.0), [1.0, 2.0, 3.0])
        with pytest.raises(ValueError, match="dst points are collinear while src spans a plane"):
            procrustes(src, line)
        R, t = procrustes(line, line + 1.0)  # a line onto a line stays a fit
        np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(t, [1.0, 1.0, 1.0], atol=1e-12)

    @pytest.mark.parametrize("scale", [1e-200, 1e-100, 1e100, 1e200, 1e300])
    def test_coordinates_of_any_magnitude(self, scale):
        rng = np.random.default_rng(4)
        src = rng.normal(size=(8, 3))
        R, t = random_rotation(rng), rng.normal(size=3)
        Rf, tf = procrustes(src * scale, (src @ R.T + t) * scale)
        np.testing.assert_allclose(
            Rf, R, atol=1e-9
        )  # was the identity at 1e-200, an error at 1e200
        np.testing.assert_allclose(tf / scale, t, atol=1e-9)

    def test_translation_overflow(self):
        spread = np.random.default_rng(0).normal(size=(6, 3)) * 1e306
        # both sets are finite, the translation between them (-2e308) is not
        with pytest.raises(ValueError, match="overflow"):
            procrustes(spread + 1e308, spread - 1e308)


class TestCheckRotations:
    def test_accepts_rotations_and_rounded_annotations(self):
        from kdfvote.geometry import check_rotations

        R = random_rotation(np.random.default_rng(0))
        np.testing.assert_array_equal(check_rotations(R), R)
        assert check_rotations(np.stack([R, R.T])).shape == (2, 3, 3)
        check_rotations(np.round(R, 3))  # three digits, as rounded annotations hold

    @pytest.mark.parametrize(
        "bad, what",
        [
            (2 * np.eye(3), "rotation matrix"),
            (np.diag([1.0, 1.0, -1.0]), "rotation matrix"),
            (np.full((3, 3), np.nan), "finite"),
            (np.diag([1.0, 1.0, np.inf]), "finite"),
            (np.eye(3) + 0j, "real numeric"),
            (np.eye(4), "shape"),
        ],
    )
    def test_rejects(self, bad, what):
        from kdfvote.geometry import check_rotations

        with pytest.raises(ValueError, match=what):
            check_rotations(bad, "R")


# --------------------------------------------- PnP settings and scales (from test_hardening.py)
class TestPnPArguments:
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"ransac_confidence": 2.0}, "ransac_confidence"),
            ({"ransac_confidence": 0.0}, "ransac_confidence"),
            ({"ransac_threshold": -1.0}, "ransac_threshold"),
            ({"ransac_iterations": 0}, "ransac_iterations"),
            ({"ransac_iterations": 2**31}, "ransac_iterations"),
        ],
    )
    def test_ransac_settings(self, kw, name):
        require("cv2")
        from kdfvote.geometry import solve_pnp

        obj, img, _, _ = correspondences(self.K)
        with pytest.raises(ValueError, match=name):
            solve_pnp(obj, img, self.K, ransac=True, **kw)

    @pytest.mark.parametrize("scale", [1e-200, 1e155])
    def test_extreme_covariance_scales(self, scale):
        require("cv2")
        from kdfvote.geometry import solve_pnp

        obj, img, R, t = correspondences(self.K)
        rng = np.random.default_rng(0)
        img = img + rng.normal(0, 0.5, img.shape)
        a = rng.uniform(0.5, 2.0, (8, 1, 1)) * np.array([[1.0, 0.3], [0.3, 1.0]])
        K = self.K
        R1, t1 = solve_pnp(obj, img, K, weights=a)
        R2, t2 = solve_pnp(obj, img, K, weights=a * scale)
        np.testing.assert_allclose(t2, t1, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(R2, R1, atol=1e-8)
        bad = a.copy()
        bad[3] = [[1.0, 1.0], [1.0, 1.0]]
        with pytest.raises(ValueError, match=r"weights\[3\]"):
            solve_pnp(obj, img, K, weights=bad * scale)


def test_stereo_principal_point_must_be_real():
    uv_l, uv_r = np.array([[10.0, 1.0]]), np.array([[5.0, 1.0]])
    for cx in (1j, None, "a"):
        with pytest.raises(ValueError, match="cx and cy must be finite real numbers"):
            triangulate_stereo(uv_l, uv_r, 500, 500, cx, 0, 0.1)
    with pytest.raises(ValueError, match="uv_left must be a real numeric array"):
        triangulate_stereo(uv_l + 0j, uv_r, 500, 500, 0, 0, 0.1)
