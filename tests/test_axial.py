"""Objects whose keypoints lie on a symmetry axis: the 5-DoF solver, the canonical roll, and
roll-invariant errors, down to exact toy fields through the package's own chain."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.geometry import project, random_rotation
from kdfvote.geometry.axial import (
    axis_of,
    canonical_roll,
    is_collinear,
    mask_axis,
    onto_mask_axis,
    solve_axis_pose,
)

from conftest import require

SWAB = np.array([[0, 0, -70.0], [0, 0, -25.0], [0, 0, 25.0], [0, 0, 66.0]])
K = np.array([[460.0, 0, 127.5], [0, 455.0, 120.0], [0, 0, 1]])


def _roll(R, t, kps3, angle):
    """The same pose turned by ``angle`` about the keypoints' axis (the axis stays put)."""
    p0, u, _ = axis_of(kps3)
    c, s = np.cos(angle), np.sin(angle)
    ux = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    Ru = np.eye(3) + s * ux + (1 - c) * ux @ ux
    R2 = R @ Ru
    return R2, t + R @ p0 - R2 @ p0


class TestCollinear:
    def test_detects_lines_only(self):
        assert is_collinear(SWAB)
        assert is_collinear(SWAB * 3 + [1.0, 2.0, 3.0])
        assert not is_collinear(SWAB + [[0, 0, 0], [0, 0, 0], [1e-3, 0, 0], [0, 0, 0]])
        assert not is_collinear(np.zeros((3, 3)))

    def test_axis_of_orders_from_first_to_last(self):
        p0, u, s = axis_of(SWAB[::-1])
        np.testing.assert_allclose(u, [0, 0, -1], atol=1e-12)
        np.testing.assert_allclose(p0 + s[:, None] * u, SWAB[::-1], atol=1e-12)

    def test_not_a_line_is_an_error(self):
        with pytest.raises(ValueError, match="collinear"):
            axis_of(np.eye(3))


class TestSolveAxisPose:
    @pytest.mark.parametrize("seed", range(6))
    def test_exact_keypoints_give_the_pose_up_to_roll(self, seed):
        rng = np.random.default_rng(seed)
        kps3 = SWAB @ random_rotation(rng).T + rng.normal(0, 20, 3)  # any axis, any offset
        R = random_rotation(rng)
        t = np.array([rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(250, 600)])
        uv = project(kps3, K, R, t)
        Rs, ts = solve_axis_pose(kps3, uv, K)
        np.testing.assert_allclose(project(kps3, K, Rs, ts), uv, atol=1e-8)
        Rc, tc = canonical_roll(R, t, kps3)
        np.testing.assert_allclose(Rs, Rc, atol=1e-9)
        np.testing.assert_allclose(ts, tc, atol=1e-7)
        assert np.linalg.det(Rs) == pytest.approx(1.0)

    def test_roll_is_canonical_whatever_the_true_roll(self):
        rng = np.random.default_rng(3)
        R, t = random_rotation(rng), np.array([5.0, -3.0, 300.0])
        base = canonical_roll(R, t, SWAB)
        for angle in (0.3, 1.7, -2.9):
            R2, t2 = _roll(R, t, SWAB, angle)
            np.testing.assert_allclose(
                project(SWAB, K, R2, t2), project(SWAB, K, R, t), atol=1e-9
            )  # the roll is invisible in the keypoints
            Rc, tc = canonical_roll(R2, t2, SWAB)
            np.testing.assert_allclose(Rc, base[0], atol=1e-12)
            np.testing.assert_allclose(tc, base[1], atol=1e-9)

    def test_axis_towards_the_camera_uses_the_fallback(self):
        R = np.eye(3)  # the swab's axis (+z) along the optical axis
        Rc, _ = canonical_roll(R, np.array([0.0, 0.0, 400.0]), SWAB)
        np.testing.assert_allclose(Rc @ [1.0, 0, 0], [0, -1.0, 0], atol=1e-12)

    def test_noise_is_averaged(self):
        rng = np.random.default_rng(9)
        R, t = random_rotation(rng), np.array([0.0, 0.0, 300.0])
        uv = project(SWAB, K, R, t)
        errs = []
        for _ in range(20):
            Rs, ts = solve_axis_pose(SWAB, uv + rng.normal(0, 0.3, uv.shape), K)
            errs.append(np.abs(project(SWAB, K, Rs, ts) - uv).max())
        assert np.median(errs) < 0.6

    @pytest.mark.parametrize("seed", range(4))
    def test_refinement_jacobian_is_the_residuals_derivative(self, seed):
        from kdfvote.geometry.axial import _axis_jacobian, _project_line, _tangent

        rng = np.random.default_rng(seed)
        c = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(3, 8)])
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        s = np.array([-1.0, -0.35, 0.4, 0.95])
        img = _project_line(c, a, s, K) + rng.normal(0, 2, (4, 2))
        L = rng.normal(size=(4, 2, 2)) + 3 * np.eye(2)  # any whitening, not the identity

        def residual(p):
            an = a + p[3] * b1 + p[4] * b2
            r = _project_line(c + p[:3], an / np.linalg.norm(an), s, K) - img
            return np.einsum("nij,nj->ni", L, r).ravel()

        b1, b2 = _tangent(a)
        assert abs(b1 @ a) < 1e-12 and abs(b2 @ a) < 1e-12 and abs(b1 @ b2) < 1e-12
        h = 1e-6
        numeric = np.stack(
            [(residual(h * e) - residual(-h * e)) / (2 * h) for e in np.eye(5)], axis=1
        )
        J = _axis_jacobian(c, a, b1, b2, s, K, L)
        np.testing.assert_allclose(J, numeric, rtol=1e-5, atol=1e-4 * np.abs(numeric).max())

    def test_refinement_lowers_the_reprojection_error(self):
        rng = np.random.default_rng(11)
        R, t = random_rotation(rng), np.array([10.0, -5.0, 320.0])
        uv = project(SWAB, K, R, t) + rng.normal(0, 1.0, (4, 2))

        def cost(refine):
            Rs, ts = solve_axis_pose(SWAB, uv, K, refine=refine)
            return float(np.sum((project(SWAB, K, Rs, ts) - uv) ** 2))

        assert cost(True) < cost(False)

    def test_weights_drop_unusable_keypoints(self):
        R, t = random_rotation(np.random.default_rng(2)), np.array([0.0, 0.0, 300.0])
        uv = project(SWAB, K, R, t)
        uv[1] = np.nan
        cov = np.tile(np.eye(2), (4, 1, 1))
        cov[1] = np.nan
        Rs, ts = solve_axis_pose(SWAB, uv, K, weights=cov)
        np.testing.assert_allclose(project(SWAB, K, Rs, ts)[[0, 2, 3]], uv[[0, 2, 3]], atol=1e-8)

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"object_points": np.eye(3)}, "collinear"),
            ({"image_points": np.zeros((3, 2))}, "image_points"),
            ({"K": 2 * K}, "K"),
            ({"weights": np.ones((4, 2))}, "weights"),
        ],
    )
    def test_bad_input(self, kwargs, match):
        uv = project(SWAB, K, np.eye(3), np.array([0, 0, 300.0]))
        args = {"object_points": SWAB, "image_points": uv, "K": K, **kwargs}
        if kwargs.get("object_points") is not None and len(args["object_points"]) != 4:
            args["image_points"] = uv[:3]
        with pytest.raises(ValueError, match=match):
            solve_axis_pose(
                args.pop("object_points"), args.pop("image_points"), args.pop("K"), **args
            )

    def test_two_keypoints_are_not_enough(self):
        uv = project(SWAB, K, np.eye(3), np.array([0, 0, 300.0]))
        uv[:2] = np.nan
        with pytest.raises(ValueError, match="3 usable"):
            solve_axis_pose(SWAB, uv, K)


class TestMaskAxis:
    """The symmetry axis of an elongated mask, and keypoints moved onto it."""

    @staticmethod
    def _stick(angle: float, half_width: float = 2.0):
        from kdfvote.data.scenes import stick

        c, s = np.cos(angle), np.sin(angle)
        a, b = (100 - 70 * c, 90 - 70 * s), (100 + 70 * c, 90 + 70 * s)
        return stick(180, 200, a, b, half_width), np.array([c, s])

    @pytest.mark.parametrize("angle", [0.0, 0.4, 1.3, 2.5])
    def test_the_axis_of_a_stick(self, angle):
        mask, u = self._stick(angle)
        centre, direction = mask_axis(mask)
        np.testing.assert_allclose(centre, [100, 90], atol=0.3)
        assert abs(abs(direction @ u) - 1) < 1e-4

    def test_mirror_images_meet_on_the_axis(self):
        mask, u = self._stick(0.7)
        n = np.array([-u[1], u[0]])
        on_axis = np.array([100, 90]) + np.outer([-50.0, 10.0, 60.0], u)
        offsets = np.array([[4.0], [-3.0], [4.5]])
        moved = onto_mask_axis(on_axis + offsets * n, mask)
        np.testing.assert_allclose(moved, on_axis, atol=0.3)
        # the position along the axis is kept; a keypoint the vote missed stays missing
        got = onto_mask_axis(np.array([[np.nan, np.nan], [100.0, 90.0]]), mask)
        assert np.isnan(got[0]).all() and np.isfinite(got[1]).all()

    def test_a_round_or_tiny_mask_has_no_axis(self):
        ys, xs = np.mgrid[0:60, 0:60]
        disc = np.hypot(xs - 30, ys - 30) < 20
        assert mask_axis(disc) is None
        assert mask_axis(np.eye(60)[:2]) is None  # 2 pixels
        k = np.array([[31.0, 12.0]])
        np.testing.assert_array_equal(onto_mask_axis(k, disc), k)

    def test_bad_input(self):
        with pytest.raises(ValueError, match="mask"):
            mask_axis(np.ones((3, 4, 5)))
        with pytest.raises(ValueError, match="keypoints"):
            onto_mask_axis(np.ones((3, 3)), np.ones((4, 4)))


class TestToyChain:
    """Exact toy fields -> vote -> axis pose: the pose up to roll, roll-invariant errors zero."""

    def test_exact_fields(self):
        require("cv2")
        from kdfvote.data.toy import SwabDataset
        from kdfvote.evaluation.metrics import proj
        from kdfvote.kdf import field
        from kdfvote.pipeline import pose_from_fields

        ds = SwabDataset(3, seed=4242)
        for item in ds:
            d = field(item["keypoints_2d"], 256, 256)
            # Moved onto the mask's principal line (the default) the keypoints are off by the
            # line's own error, ~0.1 px under perspective; the vote alone is exact.
            folded = pose_from_fields(d, item["mask"], item["K"], ds.keypoints_3d, weighted=False)
            np.testing.assert_allclose(folded.keypoints_2d, item["keypoints_2d"], atol=0.3)
            pose = pose_from_fields(
                d, item["mask"], item["K"], ds.keypoints_3d, weighted=False, onto_axis=False
            )
            assert pose.solver == "axis"
            Rg, tg = canonical_roll(item["R"], item["t"], ds.keypoints_3d)
            np.testing.assert_allclose(pose.keypoints_2d, item["keypoints_2d"], atol=0.02)
            Re, te = canonical_roll(pose.R, pose.t, ds.keypoints_3d)
            assert proj(Re, te, Rg, tg, item["K"], ds.mesh.vertices) < 0.05
            # and the symmetric metric sees no error from the roll alone
            R2, t2 = _roll(item["R"], item["t"], ds.keypoints_3d, 1.234)
            Rc, tc = canonical_roll(R2, t2, ds.keypoints_3d)
            assert proj(Rc, tc, Rg, tg, item["K"], ds.mesh.vertices) < 1e-9


class TestSymmetricMetrics:
    def test_continuous_symmetry_hides_the_roll(self):
        require("cv2")
        from kdfvote.data.toy import swab_mesh
        from kdfvote.evaluation.metrics import adi, get_symmetry_transformations, proj, proj_sym

        pts = swab_mesh().vertices
        info = {
            "diameter": 150.0,
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
        }
        syms = get_symmetry_transformations(info, max_sym_disc_step=0.01)
        R, t = random_rotation(np.random.default_rng(4)), np.array([3.0, -2.0, 300.0])
        R2, t2 = _roll(R, t, SWAB, 0.9)
        assert proj(R2, t2, R, t, K, pts) > 1.0  # the plain metric counts the roll
        assert proj_sym(R2, t2, R, t, K, pts, syms) < 0.1  # the symmetric one does not
        assert adi(R2, t2, R, t, pts) < 0.3  # ADD-S: the swab is (nearly) a solid of revolution
        # a real error still shows
        assert proj_sym(R2, t2 + [2.0, 0, 0], R, t, K, pts, syms) > 2.0


def test_bf16_torch_fields_are_converted():
    torch = require("torch")
    require("cv2")
    from kdfvote.data.toy import SwabDataset
    from kdfvote.kdf import field
    from kdfvote.pipeline import pose_from_fields

    ds = SwabDataset(1, seed=3)
    item = ds[0]
    d = torch.from_numpy(field(item["keypoints_2d"], 256, 256)).to(torch.bfloat16)
    pose = pose_from_fields(d, item["mask"], item["K"], ds.keypoints_3d, weighted=False)
    # bf16 holds distances to ~0.4 % (up to 1 px at 256 px): the pose is still close
    np.testing.assert_allclose(pose.t, item["t"], atol=5.0)


class TestAxisPoseSilentResults:
    """Magnitudes, pixels, one-pixel keypoints and non-rotations: a right pose or an error."""

    R = random_rotation(np.random.default_rng(3))
    t = np.array([5.0, -8.0, 300.0])

    @pytest.mark.parametrize("scale", [1e-150, 1e-3, 1e3, 1e150])
    def test_model_units_of_any_magnitude(self, scale):
        uv = project(SWAB, K, self.R, self.t)
        R0, t0 = solve_axis_pose(SWAB, uv, K)
        Rs, ts = solve_axis_pose(SWAB * scale, uv, K)  # 1e150 gave a wrong, valid-looking pose
        np.testing.assert_allclose(Rs, R0, atol=1e-9)
        np.testing.assert_allclose(ts / scale, t0, rtol=1e-8, atol=1e-9)

    def test_pixels_complex_and_one_pixel(self):
        uv = project(SWAB, K, self.R, self.t)
        with pytest.raises(ValueError, match="image_points must be pixel coordinates"):
            solve_axis_pose(SWAB, uv * 1e150, K)
        with pytest.raises(ValueError, match="K must hold pixel values"):
            solve_axis_pose(SWAB, uv, np.diag([1e150, 1e150, 1.0]))
        with pytest.raises(ValueError, match="image_points must be a real numeric array"):
            solve_axis_pose(SWAB, uv + 0j, K)
        with pytest.raises(ValueError, match="all fall on one pixel"):
            solve_axis_pose(SWAB, np.full((4, 2), 100.0), K)  # was a plausible pose

    def test_canonical_roll_needs_a_rotation(self):
        with pytest.raises(ValueError, match="R must be a rotation matrix"):
            canonical_roll(2 * self.R, self.t, SWAB)
        with pytest.raises(ValueError, match="t: expected a finite"):
            canonical_roll(self.R, [np.nan, 0, 1], SWAB)
