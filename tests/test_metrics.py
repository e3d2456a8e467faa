"""kdfvote.evaluation.metrics: bop_toolkit's pose errors and the paper's accuracy helpers.

The errors are checked on real LM-O models and poses against plain re-implementations written
independently here (other formulas: a 3x4 camera matrix with OpenCV's homogeneous conversions, 4x4
homogeneous transforms, brute-force nearest neighbours, SciPy's rotation magnitude), to 1e-6
relative.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kdfvote.evaluation import metrics as M

from conftest import require, require_data

cv2 = require("cv2")
trimesh = require("trimesh")
Rotation = require("scipy.spatial.transform").Rotation

RTOL = 1e-6
LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)


def _models_info():
    return json.loads(require_data("lmo", "models", "models_info.json").read_text())


def _verts(obj_id: int, folder: str = "models") -> np.ndarray:
    path = require_data("lmo", folder, f"obj_{obj_id:06d}.ply")
    return np.asarray(trimesh.load(path, process=False).vertices, dtype=np.float64)


def _lmo_poses(n_frames: int = 3):
    """[(obj_id, R_gt, t_gt, R_est, t_est, K)] from LM-O scene 2, estimates = GT perturbed."""
    scene = require_data("lmo", "test", "000002")
    gt = json.loads((scene / "scene_gt.json").read_text())
    cams = json.loads((scene / "scene_camera.json").read_text())
    rng = np.random.default_rng(0)
    out = []
    for im_id in sorted(gt, key=int)[:n_frames]:
        K = np.array(cams[im_id]["cam_K"], dtype=np.float64).reshape(3, 3)
        for g in gt[im_id]:
            R = np.array(g["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
            t = np.array(g["cam_t_m2c"], dtype=np.float64)
            dR = Rotation.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()
            out.append((g["obj_id"], R, t, dR @ R, t + rng.normal(size=3) * 15.0, K))
    return out


# independent references ---------------------------------------------------------------------


def ref_add(Re, te, Rg, tg, pts):
    return float(np.mean(np.linalg.norm(pts @ (Re - Rg).T + (te - tg), axis=1)))


def ref_adi(Re, te, Rg, tg, pts):
    from scipy.spatial.distance import cdist

    est, gt = pts @ Re.T + te, pts @ Rg.T + tg
    mins = [cdist(gt[i : i + 1000], est).min(axis=1) for i in range(0, len(gt), 1000)]
    return float(np.mean(np.concatenate(mins)))


def _cv_project(pts, K, R, t):
    # a 3x4 camera matrix on homogeneous points (cv2.projectPoints would first turn R into a
    # rotation vector, i.e. re-orthonormalise the 8-digit rotations of scene_gt.json)
    P = K @ np.c_[R, np.ravel(t)]
    h = cv2.convertPointsToHomogeneous(pts).reshape(-1, 4) @ P.T
    return cv2.convertPointsFromHomogeneous(h).reshape(-1, 2)


def ref_proj(Re, te, Rg, tg, K, pts):
    d = _cv_project(pts, K, Re, te) - _cv_project(pts, K, Rg, tg)
    return float(np.mean(np.hypot(d[:, 0], d[:, 1])))


def ref_re(Re, Rg):
    return float(np.degrees(Rotation.from_matrix(Re @ Rg.T).magnitude()))


def ref_te(te, tg):
    return math.sqrt(sum((a - b) ** 2 for a, b in zip(te, tg, strict=True)))


def _T(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.ravel(t)
    return T


def ref_mssd(Re, te, Rg, tg, pts, sym_4x4):
    ph = np.c_[pts, np.ones(len(pts))]
    est = ph @ _T(Re, te).T
    return min(float(np.linalg.norm(est - ph @ (_T(Rg, tg) @ S).T, axis=1).max()) for S in sym_4x4)


def ref_mspd(Re, te, Rg, tg, K, pts, sym_4x4):
    est = _cv_project(pts, K, Re, te)
    errs = []
    for S in sym_4x4:
        T = _T(Rg, tg) @ S
        errs.append(np.linalg.norm(est - _cv_project(pts, K, T[:3, :3], T[:3, 3]), axis=1).max())
    return float(min(errs))


def _sym_4x4(info):
    return [np.eye(4)] + [np.reshape(s, (4, 4)) for s in info.get("symmetries_discrete", [])]


# tests --------------------------------------------------------------------------------------


class TestAdd:
    def test_hand_computed(self):
        pts = np.array([[1.0, 0, 0], [0, 2, 0]])
        assert M.add(np.eye(3), [3.0, 4, 0], np.eye(3), np.zeros(3), pts) == pytest.approx(5.0)
        # a half turn about z moves (1,0,0) by 2 and (0,2,0) by 4
        Rz = np.diag([-1.0, -1.0, 1.0])
        assert M.add(Rz, np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(3.0)

    def test_real_models(self):
        models = {i: _verts(i) for i in LMO_IDS}
        for obj_id, Rg, tg, Re, te, _ in _lmo_poses():
            got = M.add(Re, te, Rg, tg, models[obj_id])
            assert isinstance(got, float)
            assert got == pytest.approx(ref_add(Re, te, Rg, tg, models[obj_id]), rel=RTOL)

    def test_cardinality_stacked(self):
        poses = _lmo_poses(2)
        pts = _verts(1, "models_eval")
        Re = np.stack([p[3] for p in poses])
        te = np.stack([p[4] for p in poses])
        Rg = np.stack([p[1] for p in poses])
        tg = np.stack([p[2] for p in poses])
        got = M.add(Re, te, Rg, tg, pts)
        assert got.shape == (len(poses),) and got.dtype == np.float64
        np.testing.assert_allclose(got, [M.add(*a, pts) for a in zip(Re, te, Rg, tg, strict=True)])
        # one ground truth against many estimates; t as (3, 1) columns
        one = M.add(Re, te, Rg[0], tg[0].reshape(3, 1), pts)
        each = [M.add(r, s, Rg[0], tg[0], pts) for r, s in zip(Re, te, strict=True)]
        np.testing.assert_allclose(one, each)

    def test_exception(self):
        pts = np.ones((5, 3))
        with pytest.raises(ValueError, match="R_est"):
            M.add(np.eye(4), np.zeros(3), np.eye(3), np.zeros(3), pts)
        with pytest.raises(ValueError, match="t_gt"):
            M.add(np.eye(3), np.zeros(3), np.eye(3), np.zeros(2), pts)
        with pytest.raises(ValueError, match="pts"):
            M.add(np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), np.ones((5, 2)))
        with pytest.raises(ValueError, match="different numbers"):
            M.add(
                np.stack([np.eye(3)] * 2),
                np.zeros((2, 3)),
                np.stack([np.eye(3)] * 3),
                np.zeros((3, 3)),
                pts,
            )
        with pytest.raises(ValueError, match="finite"):
            M.add(np.eye(3), [np.nan, 0, 0], np.eye(3), np.zeros(3), pts)


class TestAdi:
    def test_hand_computed(self):
        # a square turned by 90 degrees about its centre lands on itself: ADD-S = 0, ADD > 0
        pts = np.array([[1.0, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]])
        Rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
        assert M.adi(Rz, np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(0.0, abs=1e-12)
        assert M.add(Rz, np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(2.0)

    def test_direction_is_gt_to_estimate(self):
        # points {0, 1, 10} on x; the estimate shifts them by 9: {9, 10, 19}. GT -> nearest
        # estimate: 0 -> 9, 1 -> 9, 10 -> 10, mean 17 / 3; the other direction would give
        # 9 -> 10, 10 -> 10, 19 -> 10, mean 10 / 3.
        pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [10.0, 0, 0]])
        got = M.adi(np.eye(3), [9.0, 0, 0], np.eye(3), np.zeros(3), pts)
        assert got == pytest.approx(17 / 3)

    def test_real_models(self):
        models = {i: _verts(i, "models_eval") for i in LMO_IDS}
        for obj_id, Rg, tg, Re, te, _ in _lmo_poses(1):
            got = M.adi(Re, te, Rg, tg, models[obj_id])
            assert got == pytest.approx(ref_adi(Re, te, Rg, tg, models[obj_id]), rel=RTOL)

    def test_cardinality_stacked(self):
        poses = _lmo_poses(1)[:3]
        pts = _verts(9, "models_eval")
        args = [np.stack([p[k] for p in poses]) for k in (3, 4, 1, 2)]
        got = M.adi(*args, pts)
        assert got.shape == (3,)
        np.testing.assert_allclose(got, [M.adi(p[3], p[4], p[1], p[2], pts) for p in poses])

    @settings(max_examples=40, deadline=None)
    @given(
        rvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
        tvec=st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
        seed=st.integers(0, 2**16),
    )
    def test_add_s_never_exceeds_add(self, rvec, tvec, seed):
        rng = np.random.default_rng(seed)
        pts = rng.normal(size=(60, 3)) * 30
        Rg = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        tg = rng.normal(size=3) * 100
        Re = Rotation.from_rotvec(rvec).as_matrix() @ Rg
        te = tg + np.asarray(tvec)
        assert M.adi(Re, te, Rg, tg, pts) <= M.add(Re, te, Rg, tg, pts) + 1e-9


class TestProj:
    def test_hand_computed(self):
        K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
        pts = np.array([[0.0, 0, 10], [1, 1, 10]])
        # shifting by 0.3 in x at depth 10 moves every projection by 100 * 0.3 / 10 = 3 px
        got = M.proj(np.eye(3), [0.3, 0, 0], np.eye(3), np.zeros(3), K, pts)
        assert got == pytest.approx(3.0)

    def test_real_models(self):
        models = {i: _verts(i) for i in LMO_IDS}
        for obj_id, Rg, tg, Re, te, K in _lmo_poses():
            got = M.proj(Re, te, Rg, tg, K, models[obj_id])
            assert got == pytest.approx(ref_proj(Re, te, Rg, tg, K, models[obj_id]), rel=RTOL)

    def test_exception(self):
        with pytest.raises(ValueError, match="K"):
            M.proj(np.eye(3), np.ones(3), np.eye(3), np.ones(3), np.eye(2), np.ones((3, 3)))


class TestRe:
    def test_hand_computed(self):
        Rz30 = Rotation.from_euler("z", 30, degrees=True).as_matrix()
        assert M.re(Rz30, np.eye(3)) == pytest.approx(30.0)
        assert M.re(np.diag([-1.0, -1, 1]), np.eye(3)) == pytest.approx(180.0)

    def test_clipping(self):
        # identical rotations whose trace rounds above 3 must give 0, not NaN
        R = Rotation.from_rotvec([1e-9, 2e-9, 0]).as_matrix() * (1 + 1e-15)
        assert M.re(R, R) == 0.0
        assert M.re(np.eye(3) * (1 + 1e-12), np.eye(3)) == 0.0

    def test_real_poses(self):
        for _, Rg, _tg, Re, _te, _ in _lmo_poses():
            assert M.re(Re, Rg) == pytest.approx(ref_re(Re, Rg), rel=RTOL)

    def test_cardinality_stacked(self):
        poses = _lmo_poses(1)
        Re, Rg = np.stack([p[3] for p in poses]), np.stack([p[1] for p in poses])
        got = M.re(Re, Rg)
        assert got.shape == (len(poses),)
        np.testing.assert_allclose(got, [M.re(a, b) for a, b in zip(Re, Rg, strict=True)])

    def test_exception(self):
        with pytest.raises(ValueError, match="R_gt"):
            M.re(np.eye(3), np.eye(2))


class TestTe:
    def test_hand_computed(self):
        assert M.te([3.0, 4.0, 0.0], [0.0, 0.0, 0.0]) == 5.0
        assert M.te(np.array([[1.0], [2.0], [2.0]]), np.zeros(3)) == 3.0

    def test_real_poses(self):
        for _, _Rg, tg, _Re, te, _ in _lmo_poses():
            assert M.te(te, tg) == pytest.approx(ref_te(te, tg), rel=RTOL)

    def test_cardinality_stacked(self):
        got = M.te(np.zeros((4, 3)), np.ones(3))
        np.testing.assert_allclose(got, [math.sqrt(3)] * 4)

    def test_exception(self):
        with pytest.raises(ValueError, match="t_est"):
            M.te(np.zeros(4), np.zeros(3))


class TestGetSymmetryTransformations:
    def test_lmo_discrete(self):
        info = _models_info()
        assert len(M.get_symmetry_transformations(info["1"], 0.01)) == 1
        for obj in ("10", "11"):
            syms = M.get_symmetry_transformations(info[obj], 0.01)
            assert len(syms) == 2
            np.testing.assert_array_equal(syms[0]["R"], np.eye(3))
            assert syms[1]["t"].shape == (3, 1)
            S = np.reshape(info[obj]["symmetries_discrete"][0], (4, 4))
            np.testing.assert_array_equal(syms[1]["R"], S[:3, :3])
            np.testing.assert_array_equal(syms[1]["t"].ravel(), S[:3, 3])

    def test_continuous(self):
        info = {
            "symmetries_continuous": [{"axis": [0, 0, 2], "offset": [1.0, 2.0, 0.0]}],
            "symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 5, 0, 0, 0, 1]],
        }
        syms = M.get_symmetry_transformations(info, 0.01)
        n = math.ceil(math.pi / 0.01)
        assert n == 315 and len(syms) == 2 * n
        off = np.array([[1.0], [2.0], [0.0]])
        for i in (0, 1, 100, n - 1):
            R = Rotation.from_rotvec([0, 0, i * 2 * math.pi / n]).as_matrix()
            np.testing.assert_allclose(syms[i]["R"], R, atol=1e-12)
            np.testing.assert_allclose(syms[i]["t"], off - R @ off, atol=1e-12)
            # the second block: each continuous one after the discrete one
            D = np.array(info["symmetries_discrete"][0], dtype=float).reshape(4, 4)
            np.testing.assert_allclose(syms[n + i]["R"], R @ D[:3, :3], atol=1e-12)
            exp_t = R @ D[:3, 3:] + off - R @ off
            np.testing.assert_allclose(syms[n + i]["t"], exp_t, atol=1e-12)

    def test_exception(self):
        with pytest.raises(ValueError, match="max_sym_disc_step"):
            M.get_symmetry_transformations({}, 0.0)


class TestMssdMspd:
    def test_real_models(self):
        info = _models_info()
        models = {i: _verts(i, "models_eval") for i in LMO_IDS}
        for obj_id, Rg, tg, Re, te, K in _lmo_poses(2):
            syms = M.get_symmetry_transformations(info[str(obj_id)], 0.01)
            pts, S = models[obj_id], _sym_4x4(info[str(obj_id)])
            got = M.mssd(Re, te, Rg, tg, pts, syms)
            assert got == pytest.approx(ref_mssd(Re, te, Rg, tg, pts, S), rel=RTOL)
            got = M.mspd(Re, te, Rg, tg, K, pts, syms)
            assert got == pytest.approx(ref_mspd(Re, te, Rg, tg, K, pts, S), rel=RTOL)

    def test_symmetric_pose_has_zero_error(self):
        info = _models_info()["10"]
        pts = _verts(10, "models_eval")
        syms = M.get_symmetry_transformations(info, 0.01)
        _, Rg, tg, *_ = next(p for p in _lmo_poses() if p[0] == 10)
        Rs, ts = syms[1]["R"], syms[1]["t"].ravel()
        Re, te = Rg @ Rs, Rg @ ts + tg  # the eggbox's other indistinguishable pose
        assert M.mssd(Re, te, Rg, tg, pts, syms) < 1e-9
        assert M.add(Re, te, Rg, tg, pts) > 50.0
        K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
        assert M.mspd(Re, te, Rg, tg, K, pts, syms) < 1e-9

    def test_cardinality_stacked(self):
        info = _models_info()["11"]
        pts = _verts(11, "models_eval")
        syms = M.get_symmetry_transformations(info, 0.01)
        poses = _lmo_poses(2)
        args = [np.stack([p[k] for p in poses]) for k in (3, 4, 1, 2)]
        got = M.mssd(*args, pts, syms)
        assert got.shape == (len(poses),)
        np.testing.assert_allclose(got, [M.mssd(p[3], p[4], p[1], p[2], pts, syms) for p in poses])

    def test_exception(self):
        with pytest.raises(ValueError, match="syms"):
            M.mssd(np.eye(3), np.ones(3), np.eye(3), np.ones(3), np.ones((3, 3)), [])
        with pytest.raises(ValueError, match="syms"):
            M.mssd(np.eye(3), np.ones(3), np.eye(3), np.ones(3), np.ones((3, 3)), [{"R": 1}])


class TestAddSAccuracy:
    def test_threshold(self):
        pts = np.random.default_rng(0).normal(size=(100, 3)) * 20
        d = 100.0
        # ADD of a shift is the shift; ADD-S (nearest neighbours, ref_adi) is smaller: 10.1 mm
        # fails under ADD and passes under ADD-S, 30 mm fails under both
        for shift, ok_add, ok_adds in (
            (9.9, True, True),
            (10.1, False, True),
            (30.0, False, False),
        ):
            t_est = np.array([shift, 0, 0])
            adds = ref_adi(np.eye(3), t_est, np.eye(3), np.zeros(3), pts)
            assert (adds < 0.1 * d) is ok_adds  # the case is what it says
            for sym, ok in ((False, ok_add), (True, ok_adds)):
                got = M.add_s_accuracy(
                    np.eye(3), t_est, np.eye(3), np.zeros(3), pts, d, symmetric=sym
                )
                assert got is ok, (shift, sym)

    def test_eggbox_symmetric(self):
        info = _models_info()
        pts = _verts(10, "models_eval")
        _, Rg, tg, *_ = next(p for p in _lmo_poses() if p[0] == 10)
        S = M.get_symmetry_transformations(info["10"], 0.01)[1]
        Re, te = Rg @ S["R"], Rg @ S["t"].ravel() + tg
        d = info["10"]["diameter"]
        assert 10 in M.LMO_SYMMETRIC_IDS and 11 in M.LMO_SYMMETRIC_IDS
        assert M.add_s_accuracy(Re, te, Rg, tg, pts, d, symmetric=True)
        assert not M.add_s_accuracy(Re, te, Rg, tg, pts, d, symmetric=False)

    def test_cardinality_stacked(self):
        pts = np.ones((4, 3))
        t = np.array([[0.0, 0, 0], [20.0, 0, 0]])
        got = M.add_s_accuracy(np.stack([np.eye(3)] * 2), t, np.eye(3), np.zeros(3), pts, 100.0)
        np.testing.assert_array_equal(got, [True, False])

    def test_exception(self):
        with pytest.raises(ValueError, match="diameter"):
            M.add_s_accuracy(np.eye(3), np.ones(3), np.eye(3), np.ones(3), np.ones((3, 3)), 0)


class TestProjAccuracy:
    def test_threshold(self):
        K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
        pts = np.array([[0.0, 0, 10], [1, 1, 10]])
        assert M.proj_accuracy(np.eye(3), [0.49, 0, 0], np.eye(3), np.zeros(3), K, pts)
        assert not M.proj_accuracy(np.eye(3), [0.51, 0, 0], np.eye(3), np.zeros(3), K, pts)

    def test_exception(self):
        with pytest.raises(ValueError, match="threshold"):
            M.proj_accuracy(
                np.eye(3),
                np.ones(3),
                np.eye(3),
                np.ones(3),
                np.eye(3),
                np.ones((3, 3)),
                threshold=-1,
            )


class TestCmDegree:
    def test_hand_computed(self):
        R49 = Rotation.from_euler("x", 4.9, degrees=True).as_matrix()
        R51 = Rotation.from_euler("x", 5.1, degrees=True).as_matrix()
        z = np.zeros(3)
        assert M.cm_degree(R49, [49.0, 0, 0], np.eye(3), z)
        assert not M.cm_degree(R49, [51.0, 0, 0], np.eye(3), z)
        assert not M.cm_degree(R51, [1.0, 0, 0], np.eye(3), z)
        assert M.cm_degree(R49, [0.049, 0, 0], np.eye(3), z, units_per_cm=0.01)
        got = M.cm_degree(np.stack([R49, R51]), np.zeros((2, 3)), np.eye(3), z)
        np.testing.assert_array_equal(got, [True, False])


class TestAuc:
    def test_hand_computed(self):
        e = [0.0, 50.0, 100.0, 200.0]
        # exact: mean(max(0, 1 - e / 100)) = (1 + 0.5 + 0 + 0) / 4
        assert M.auc(e, 100.0) == pytest.approx(0.375)
        # VOCap: 50 * 0.5 + 50 * 0.75 over 100; = exact + (largest error <= T) / (N T)
        assert M.auc(e, 100.0, method="vocap") == pytest.approx(0.625)
        assert M.auc([], 100.0) == 0.0
        assert M.auc([np.nan, np.inf, 0.0], 100.0) == pytest.approx(1 / 3)

    def test_matches_numeric_integral(self):
        e = np.random.default_rng(0).gamma(2.0, 25.0, size=500)
        taus = np.linspace(0, 100, 200001)
        curve = M.accuracy_curve(e, taus)
        assert curve.shape == taus.shape and curve[0] == 0.0
        assert M.auc(e, 100.0) == pytest.approx(np.trapezoid(curve, taus) / 100, abs=1e-4)

    def test_exception(self):
        with pytest.raises(ValueError, match="method"):
            M.auc([1.0], method="trapz")
        with pytest.raises(ValueError, match="max_threshold"):
            M.auc([1.0], 0.0)
        with pytest.raises(ValueError, match="non-negative"):
            M.auc([-1.0])


class TestNoNaNOrPlausibleNumbers:
    """NaN, inf and matrices that are not rotations never come out of a metric as a number."""

    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    PTS = np.random.default_rng(0).normal(size=(30, 3)) * 20
    T = np.array([0.0, 0, 500])

    @pytest.mark.parametrize("bad", [2 * np.eye(3), np.diag([1.0, 1, -1]), np.ones((3, 3))])
    def test_rotations_must_be_rotations(self, bad):
        # a scaled identity gave re = 0 deg, ADD / proj plausible numbers
        with pytest.raises(ValueError, match="R_est must be a rotation matrix"):
            M.re(bad, np.eye(3))
        with pytest.raises(ValueError, match="R_gt must be a rotation matrix"):
            M.re(np.eye(3), bad)
        for fn, extra in ((M.add, ()), (M.adi, ()), (M.proj, (self.K,))):
            with pytest.raises(ValueError, match="R_est must be a rotation matrix"):
                fn(bad, self.T, np.eye(3), self.T, *extra, self.PTS)
        with pytest.raises(ValueError, match=r"R_gt\[1\] must be a rotation matrix"):
            M.add(np.eye(3), self.T, np.stack([np.eye(3), bad]), self.T, self.PTS)

    def test_rounded_annotations_are_rotations(self):
        from scipy.spatial.transform import Rotation

        R = np.round(Rotation.from_rotvec([0.3, -1.2, 0.4]).as_matrix(), 3)
        assert M.re(R, R) == pytest.approx(0.0, abs=0.1)

    def test_nan_in_a_symmetry(self):
        syms = [{"R": np.eye(3), "t": np.zeros((3, 1))}]
        bad_t = [*syms, {"R": np.eye(3), "t": np.full((3, 1), np.nan)}]
        bad_r = [*syms, {"R": np.full((3, 3), np.nan), "t": np.zeros((3, 1))}]
        args = (np.eye(3), self.T, np.eye(3), self.T)
        with pytest.raises(ValueError, match=r"syms\[1\]\['t'\] must be finite"):
            M.mssd(*args, self.PTS, bad_t)  # was NaN
        with pytest.raises(ValueError, match=r"syms\[1\]\['R'\] must be finite"):
            M.mspd(*args, self.K, self.PTS, bad_r)
        with pytest.raises(ValueError, match=r"syms\[1\]\['R'\] must be a rotation"):
            M.proj_sym(*args, self.K, self.PTS, [*syms, {"R": 3 * np.eye(3), "t": np.zeros(3)}])

    def test_overflow_is_an_error_not_inf(self):
        # finite inputs whose error overflows float64
        with pytest.raises(ValueError, match="add: the error is inf, not a finite number"):
            M.add(np.eye(3), [1e308, 0, 0], np.eye(3), [-1e308, 0, 0], self.PTS)
        with pytest.raises(ValueError, match="te: the error is inf"):
            M.te([1.5e308, 0, 0], [-1.5e308, 0, 0])

    def test_zero_depth_is_an_error_not_nan(self):
        # a model point at the camera centre: its projection is undefined (was NaN)
        pts = np.vstack([self.PTS, [[0.0, 0.0, -500.0]]])
        with pytest.raises(ValueError, match="proj: the error is nan.*zero depth"):
            M.proj(np.eye(3), self.T, np.eye(3), self.T + 1, self.K, pts)
        with pytest.raises(ValueError, match="for pose 1"):
            M.proj(
                np.stack([np.eye(3)] * 2), [self.T + 1, self.T], np.eye(3), self.T + 1, self.K, pts
            )

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, -1.0])
    def test_accuracy_curve_thresholds(self, bad):
        with pytest.raises(ValueError, match="thresholds must be finite numbers >= 0"):
            M.accuracy_curve([1.0, 2.0, 3.0], [2.0, bad])  # NaN gave 0 %, inf 100 %
        np.testing.assert_allclose(M.accuracy_curve([1.0, np.nan, np.inf], [2.0]), [1 / 3])

    def test_errors_minus_inf(self):
        with pytest.raises(ValueError, match="errors must be non-negative"):
            M.auc([1.0, -np.inf], 100.0)
        with pytest.raises(ValueError, match="errors must be non-negative"):
            M.accuracy_curve([-np.inf], [1.0])

    @pytest.mark.parametrize(
        "bad",
        [np.eye(3) + 1j * np.eye(3), np.array([[1, 0, 0], [0, 1, 0], [0, 0, None]], object)],
    )
    def test_complex_and_object_inputs(self, bad):
        # complex: the imaginary part was dropped (ADD 0.0); object: None became NaN
        with pytest.raises(ValueError, match="R_est must be a real numeric array"):
            M.add(bad, self.T, np.eye(3), self.T, self.PTS)
        with pytest.raises(ValueError, match="pts must be a real numeric array"):
            M.add(np.eye(3), self.T, np.eye(3), self.T, self.PTS + 0j)


# --------------------------------------------- bounded work, bad arguments (from test_hardening.py)
class TestBoundedWork:
    INFO = {"diameter": 10.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}

    @pytest.mark.parametrize("step", [1e-9, float("inf"), float("nan"), 0.0, -1.0, True, "0.1"])
    def test_max_sym_disc_step_is_validated(self, step):
        from kdfvote.evaluation.metrics import get_symmetry_transformations

        with pytest.raises(ValueError, match="max_sym_disc_step"):
            get_symmetry_transformations(self.INFO, step)

    def test_large_steps_give_one_rotation(self):
        from kdfvote.evaluation.metrics import MAX_SYM_STEPS, get_symmetry_transformations

        assert len(get_symmetry_transformations(self.INFO, 10.0)) == 1
        assert len(get_symmetry_transformations(self.INFO, 0.01)) == 315  # bop_toolkit's count
        assert len(get_symmetry_transformations(self.INFO, np.pi / MAX_SYM_STEPS)) == MAX_SYM_STEPS

    @pytest.mark.parametrize(
        "info, where",
        [
            ({"symmetries_discrete": [[1, 2, 3]]}, "symmetries_discrete"),
            ({"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]}, "continuous"),
            ({"symmetries_continuous": [{"offset": [0, 0, 0]}]}, "continuous"),
            ({"symmetries_continuous": 5}, "symmetries_continuous"),
        ],
    )
    def test_malformed_symmetries(self, info, where):
        from kdfvote.evaluation.metrics import get_symmetry_transformations

        with pytest.raises(ValueError, match=where):
            get_symmetry_transformations(info, 0.01)


class TestArgumentsNameThemselves:
    def test_singular_rotations_in_re(self):
        from kdfvote.evaluation.metrics import re

        with pytest.raises(ValueError, match="R_gt must be a rotation matrix"):
            re(np.eye(3), np.zeros((3, 3)))
        with pytest.raises(ValueError, match=r"R_gt\[1\] must be a rotation matrix"):
            re(np.stack([np.eye(3)] * 2), np.stack([np.eye(3), np.zeros((3, 3))]))

    def test_accuracy_curve_thresholds_name_themselves(self):
        from kdfvote.evaluation.metrics import accuracy_curve

        with pytest.raises(ValueError, match="thresholds"):
            accuracy_curve([1.0, 2.0], "x")
