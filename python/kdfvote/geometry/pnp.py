"""PnP: a pose from 2D-3D correspondences (plain, RANSAC, covariance-weighted).

A pose is R (3, 3) and t (3,), model-to-camera (``x_cam = R @ x_model + t``), in the model's units.
Pixels are (x, y) = (column, row) as in OpenCV. Everything here works in float64; inputs of other
dtypes are converted once on entry. OpenCV is imported only by :func:`solve_pnp`.

``solve_pnp`` starts from OpenCV's EPnP / SQPnP / AP3P / iterative solver (optionally inside
``cv2.solvePnPRansac``), refines with ``cv2.solvePnPRefineLM`` and, given per-keypoint 2x2
covariances (``kdfvote.vote(..., refine=True).covariance``), finishes with
:func:`refine_pnp_weighted`: a small Levenberg-Marquardt over an axis-angle + translation update
that minimises the Mahalanobis reprojection error sum_i r_i^T S_i^-1 r_i (PVNet's
uncertainty-driven PnP, without its Ceres binary). Objects whose keypoints are collinear have
their own solver, :func:`kdfvote.geometry.axial.solve_axis_pose`.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from .._checks import _array, _check_int, _intrinsics, _points, _rank_ok, is_int
from .rigid import _rodrigues, check_rotations

__all__ = ["MAX_PIXEL", "MAX_RANSAC_ITERATIONS", "refine_pnp_weighted", "solve_pnp"]

_METHODS = ("epnp", "sqpnp", "ap3p", "iterative")
# At most this many 4-point subsets seed method="ap3p" on more than 4 points.
_AP3P_MAX_SUBSETS = 128
#: Most RANSAC iterations :func:`solve_pnp` runs (a bound on the work one call can ask for).
MAX_RANSAC_ITERATIONS = 1_000_000


# --------------------------------------------------------------------------------------------
# degenerate point sets


def _n_distinct(pts: np.ndarray) -> int:
    centred = pts - pts.mean(axis=0)
    scale = float(np.abs(centred).max())
    if scale == 0:
        return 1
    keys = np.round(centred / (scale * 1e-9))
    return int(np.unique(keys, axis=0).shape[0])


def _check_correspondences(obj: np.ndarray, img: np.ndarray, what: str = "") -> None:
    n = obj.shape[0]
    if n < 4:
        raise ValueError(f"object_points must hold at least 4 points{what}, got {n}")
    if _n_distinct(obj) < 4:
        raise ValueError(f"object_points must hold at least 4 distinct points{what}")
    if not _rank_ok(obj, 2):
        raise ValueError(f"object_points are collinear{what}: PnP needs points spanning a plane")
    if not _rank_ok(img, 2):
        raise ValueError(f"image_points are collinear or coincident{what}")


#: Largest magnitude of a pixel coordinate or an entry of K that PnP takes. Beyond it (no camera
#: has a focal length or an image of 1e9 px) the projections lose every digit that fixes a pose.
MAX_PIXEL = 1e9


def _check_pixels(img: np.ndarray, Kf: np.ndarray, use: np.ndarray | None = None) -> None:
    """Pixel coordinates and intrinsics within :data:`MAX_PIXEL` (where used)."""
    pts = img if use is None else img[use]
    if pts.size and not np.all(np.abs(pts) <= MAX_PIXEL):
        i = int(np.flatnonzero(~np.all(np.abs(pts) <= MAX_PIXEL, axis=1))[0])
        raise ValueError(
            f"image_points must be pixel coordinates within +-{MAX_PIXEL:g}; point {i} is "
            f"{pts[i].tolist()}"
        )
    if not np.all(np.abs(Kf) <= MAX_PIXEL):
        raise ValueError(f"K must hold pixel values within +-{MAX_PIXEL:g}, got {Kf.tolist()}")


def _normalise(obj: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Object points centred and divided by their largest centred coordinate, ``(obj_n, c, s)``
    with ``obj = s * obj_n + c``: a pose ``(R, t_n)`` of ``obj_n`` is ``(R, s t_n - R c)`` of
    ``obj`` (the projection does not see the common scale), so coordinates of any magnitude
    (1e-150 or 1e150) are solved at unit scale."""
    c = (obj / obj.shape[0]).sum(axis=0)  # a mean that cannot overflow
    with np.errstate(over="ignore", invalid="ignore"):
        centred = obj - c
    s = float(np.abs(centred).max())
    if not (np.isfinite(s) and s > 0):
        raise ValueError("object_points: their spread overflows float64 (coordinates too large)")
    return centred / s, c, s


def _denormalise(R: np.ndarray, t_n: np.ndarray, c: np.ndarray, s: float) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        t = s * t_n - R @ c
    if not np.all(np.isfinite(t)):
        raise ValueError("object_points: the pose's translation overflows float64")
    return t


def _finite_pose(R: np.ndarray, t: np.ndarray, what: str) -> None:
    """The safety net after OpenCV: a NaN or non-rotation result is an error, never a pose."""
    ok = bool(np.all(np.isfinite(R)) and np.all(np.isfinite(t)))
    if ok:
        ok = bool(np.abs(R.T @ R - np.eye(3)).max() < 1e-6 and np.linalg.det(R) > 0)
    if not ok:
        raise ValueError(
            f"{what}: no finite pose fits these object_points, image_points and K (got R "
            f"{np.round(R, 6).tolist()}, t {t.tolist()})"
        )


# --------------------------------------------------------------------------------------------
# PnP


def _cv2():
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "kdfvote.geometry.solve_pnp needs OpenCV: pip install 'kdfvote[geometry]'"
        ) from exc
    return cv2


def _cv_flag(cv2, method: str) -> int:
    return {
        "epnp": cv2.SOLVEPNP_EPNP,
        "sqpnp": cv2.SOLVEPNP_SQPNP,
        "ap3p": cv2.SOLVEPNP_AP3P,
        "iterative": cv2.SOLVEPNP_ITERATIVE,
    }[method]


def _initial_pose(cv2, obj: np.ndarray, img: np.ndarray, K: np.ndarray, method: str):
    """(rvec (3,1), tvec (3,1)) from the chosen OpenCV solver on all the points."""
    n = obj.shape[0]
    if method == "ap3p":
        # OpenCV's AP3P takes exactly 4 points (3 + 1 to disambiguate). With more, try 4-point
        # subsets (all of them, or a seeded sample) and keep the pose that reprojects all points
        # best.
        if n == 4:
            subsets = [np.arange(4)]
        else:
            combos = itertools.combinations(range(n), 4)
            subsets = [np.array(c) for c in itertools.islice(combos, _AP3P_MAX_SUBSETS + 1)]
            if len(subsets) > _AP3P_MAX_SUBSETS:
                rng = np.random.default_rng(0)
                subsets = [
                    np.sort(rng.choice(n, 4, replace=False)) for _ in range(_AP3P_MAX_SUBSETS)
                ]
        best, best_cost = None, np.inf
        for sub in subsets:
            try:
                count, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                    obj[sub], img[sub], K, None, flags=cv2.SOLVEPNP_AP3P
                )
            except cv2.error:
                continue
            for rv, tv in zip(rvecs[:count], tvecs[:count], strict=True):
                res = _residuals(obj, img, K, _rodrigues(rv.ravel()), tv.ravel())
                cost = float(np.sum(res**2))
                if np.isfinite(cost) and cost < best_cost:
                    best, best_cost = (rv.reshape(3, 1), tv.reshape(3, 1)), cost
        if best is None:
            raise RuntimeError("solve_pnp: AP3P found no pose for any 4-point subset")
        return best
    if method == "iterative":
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:
            # OpenCV's DLT start needs >= 6 non-planar points; start from EPnP instead.
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_EPNP)
            if ok:
                ok, rvec, tvec = cv2.solvePnP(
                    obj,
                    img,
                    K,
                    None,
                    rvec=rvec,
                    tvec=tvec,
                    useExtrinsicGuess=True,
                    flags=cv2.SOLVEPNP_ITERATIVE,
                )
    else:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=_cv_flag(cv2, method))
    if not ok:
        raise RuntimeError(f"solve_pnp: OpenCV's {method} solver found no pose")
    return rvec.reshape(3, 1), tvec.reshape(3, 1)


def _residuals(obj, img, K, R, t) -> np.ndarray:
    """(N, 2) projected minus observed."""
    h = (obj @ R.T + t) @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:3] - img


def _whitening(cov: np.ndarray) -> np.ndarray:
    """(M, 2, 2) SPD covariances S -> (M, 2, 2) L^T where S^-1 = L L^T (L lower Cholesky).

    Each S is divided by its largest entry first (and L scaled back), so that covariances of any
    magnitude (1e-200 or 1e155 px^2) neither underflow nor overflow the determinant.
    """
    bad = ~np.all(np.isfinite(cov), axis=(1, 2))
    s = np.max(np.abs(cov), axis=(1, 2))
    bad |= ~(s > 0)
    s = np.where(bad, 1.0, s)
    c = cov / s[:, None, None]
    a, d = c[:, 0, 0], c[:, 1, 1]
    b = 0.5 * (c[:, 0, 1] + c[:, 1, 0])
    det = a * d - b * b
    bad |= ~((a > 0) & (d > 0) & (det > 0))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"weights[{i}] must be a symmetric positive-definite 2x2 covariance (finite, "
            f"not singular), got {cov[i].tolist()}"
        )
    # S^-1 = [[d, -b], [-b, a]] / det (for the scaled S), then back to S's scale
    w11, w21, w22 = d / det, -b / det, a / det
    l11 = np.sqrt(w11)
    l21 = w21 / l11
    l22 = np.sqrt(np.maximum(w22 - l21 * l21, 0.0))
    lt = np.zeros_like(cov)
    lt[:, 0, 0] = l11
    lt[:, 0, 1] = l21
    lt[:, 1, 1] = l22
    return lt / np.sqrt(s)[:, None, None]


def _weighted_inputs(object_points, image_points, K, covariances):
    """Checked (N, 3), (N, 2), (3, 3), (N, 2, 2) float64 inputs of :func:`refine_pnp_weighted`."""
    obj = _points(object_points, "object_points", 3)
    img = _points(image_points, "image_points", 2)
    Kf = _intrinsics(K)
    cov = _array(covariances, "covariances")
    n = obj.shape[0]
    if img.shape[0] != n or cov.shape != (n, 2, 2):
        raise ValueError(
            f"object_points (N, 3), image_points (N, 2) and covariances (N, 2, 2) must agree, got "
            f"{obj.shape}, {img.shape}, {cov.shape}"
        )
    if n == 0:
        raise ValueError("object_points must hold at least one point")
    if not np.all(np.isfinite(cov)):
        raise ValueError("covariances must be finite")
    _check_pixels(img, Kf)
    return obj, img, Kf, cov


def _start_pose(R: Any, t: Any) -> tuple[np.ndarray, np.ndarray]:
    Rc = check_rotations(R, "R")
    if Rc.shape != (3, 3):
        raise ValueError(f"R must have shape (3, 3), got {Rc.shape}")
    tc = _array(t, "t")
    if tc.shape not in ((3,), (3, 1)):
        raise ValueError(f"t must have shape (3,) or (3, 1), got {tc.shape}")
    if not np.all(np.isfinite(tc)):
        raise ValueError("t must be finite (no NaN or inf)")
    return Rc.copy(), tc.reshape(3).copy()


def _lm_jacobian(cam, tc, Kf, lt) -> np.ndarray:
    """(2N, 6) Jacobian of the whitened residuals w.r.t. the update (w, dt) at the pose."""
    n = cam.shape[0]
    h = cam @ Kf.T
    z = h[:, 2]
    dpi_dh = np.zeros((n, 2, 3))
    dpi_dh[:, 0, 0] = 1.0 / z
    dpi_dh[:, 1, 1] = 1.0 / z
    dpi_dh[:, 0, 2] = -h[:, 0] / z**2
    dpi_dh[:, 1, 2] = -h[:, 1] / z**2
    dpi_dp = dpi_dh @ Kf  # (N, 2, 3)
    rx = cam - tc  # R X
    dp = np.zeros((n, 3, 6))
    # d(exp([w]) R X)/dw at w = 0 is -[R X]_x
    dp[:, 0, 1], dp[:, 0, 2] = rx[:, 2], -rx[:, 1]
    dp[:, 1, 0], dp[:, 1, 2] = -rx[:, 2], rx[:, 0]
    dp[:, 2, 0], dp[:, 2, 1] = rx[:, 1], -rx[:, 0]
    dp[:, :, 3:] = np.eye(3)
    return np.einsum("nij,njk,nkl->nil", lt, dpi_dp, dp).reshape(2 * n, 6)


def _levenberg_marquardt(obj, img, Kf, Rc, tc, lt, max_iter: int, tol: float):
    """The weighted LM loop (see :func:`refine_pnp_weighted`) on prepared inputs."""

    def cost_of(Rm, tv):
        cam = obj @ Rm.T + tv
        if np.any(cam[:, 2] <= 0):
            return np.inf, None, cam
        e = np.einsum("nij,nj->ni", lt, _residuals(obj, img, Kf, Rm, tv))
        return float(np.sum(e * e)), e, cam

    cost, e, cam = cost_of(Rc, tc)
    if not np.isfinite(cost):
        raise ValueError("R, t: the starting pose puts object points behind the camera")
    lam, rel = 1e-3, np.inf
    for _ in range(max_iter):
        J = _lm_jacobian(cam, tc, Kf, lt)
        A, g = J.T @ J, J.T @ e.reshape(-1)
        improved = False
        while lam < 1e12:
            H = A + lam * np.diag(np.maximum(np.diag(A), 1e-12))
            try:
                step = -np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            Rn, tn = _rodrigues(step[:3]) @ Rc, tc + step[3:]
            cn, en, camn = cost_of(Rn, tn)
            if cn < cost:
                rel = (cost - cn) / max(cost, 1e-300)
                Rc, tc, cost, e, cam = Rn, tn, cn, en, camn
                lam = max(lam / 10.0, 1e-12)
                improved = True
                break
            lam *= 10.0
        if not improved or rel < tol or np.linalg.norm(step) < tol:
            break
    # re-orthonormalise (the updates are exact rotations, this only removes rounding drift)
    u, _, vt = np.linalg.svd(Rc)
    return u @ vt, tc


def refine_pnp_weighted(
    object_points,
    image_points,
    K,
    R,
    t,
    covariances,
    *,
    max_iter: int = 100,
    tol: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise the Mahalanobis reprojection error from a starting pose (Levenberg-Marquardt).

    Minimises ``sum_i r_i^T S_i^-1 r_i`` with ``r_i = project(X_i) - x_i``: the residuals are
    whitened by the Cholesky factor of ``S_i^-1`` and the pose is updated as
    ``R <- exp([w]_x) R, t <- t + dt`` with the analytic Jacobian of the pinhole projection.
    Steps that raise the cost or put a point behind the camera are rejected (the damping grows).
    The object points are centred and scaled to unit size first (the pose is mapped back), so
    coordinates of any magnitude are refined alike.

    Args:
        object_points: (N, 3) model points.
        image_points: (N, 2) observed pixels (within ``MAX_PIXEL``).
        K: (3, 3) intrinsic matrix.
        R: (3, 3) starting rotation (a rotation matrix: orthonormal, det +1).
        t: (3,) starting translation.
        covariances: (N, 2, 2) symmetric positive-definite pixel covariances (all finite here;
            :func:`solve_pnp` drops the non-finite ones before calling this).
        max_iter: most LM iterations (an integer >= 1).
        tol: stop when the relative cost decrease or the step norm falls below this (>= 0).

    Returns:
        (R (3, 3), t (3,)) float64.

    Raises:
        ValueError: bad shapes, non-finite values, a starting ``R`` that is not a rotation, a
            covariance that is not positive definite, pixels beyond ``MAX_PIXEL``.
        TypeError: ``max_iter`` is not an integer.
    """
    obj, img, Kf, cov = _weighted_inputs(object_points, image_points, K, covariances)
    Rc, tc = _start_pose(R, t)
    max_iter = _check_int("max_iter", max_iter, 1)
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.integer, np.floating)):
        raise TypeError(f"tol: expected a number >= 0, got {type(tol).__name__}")
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: expected a finite number >= 0, got {tol!r}")
    obj_n, c, s = _normalise(obj)
    lt = _whitening(cov)
    # one common factor does not move the minimum; removing it keeps the LM damping floor and
    # tolerances meaningful for covariances of any magnitude (1e-200 or 1e155 px^2)
    lt = lt / np.median(lt[:, 0, 0])
    R_out, t_n = _levenberg_marquardt(obj_n, img, Kf, Rc, (tc + Rc @ c) / s, lt, max_iter, tol)
    t_out = _denormalise(R_out, t_n, c, s)
    _finite_pose(R_out, t_out, "refine_pnp_weighted")
    return R_out, t_out


def _check_ransac(threshold: Any, iterations: Any, confidence: Any) -> None:
    def real(x: Any) -> bool:
        return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)

    if not (real(threshold) and np.isfinite(threshold) and threshold > 0):
        raise ValueError(
            f"ransac_threshold must be a finite number > 0 (pixels), got {threshold!r}"
        )
    if not is_int(iterations) or not (1 <= iterations <= MAX_RANSAC_ITERATIONS):
        raise ValueError(
            f"ransac_iterations must be an integer in [1, {MAX_RANSAC_ITERATIONS}], got "
            f"{iterations!r}"
        )
    if not (real(confidence) and 0 < confidence < 1):
        raise ValueError(f"ransac_confidence must be a number in (0, 1), got {confidence!r}")


def _pnp_inputs(object_points, image_points, K, weights):
    """Checked inputs of :func:`solve_pnp`: ``(obj, img, K, cov or None, use)``, ``use`` the
    points with finite weights (all without weights)."""
    obj = _points(object_points, "object_points", 3)
    img = _points(image_points, "image_points", 2, finite=False)
    Kf = _intrinsics(K)
    n = obj.shape[0]
    if img.shape[0] != n:
        raise ValueError(
            f"object_points and image_points must hold the same number of points, "
            f"got {n} and {img.shape[0]}"
        )
    use = np.ones(n, dtype=bool)
    cov = None
    if weights is not None:
        cov = _array(weights, "weights")
        if cov.shape != (n, 2, 2):
            raise ValueError(f"weights must have shape (N, 2, 2) = ({n}, 2, 2), got {cov.shape}")
        use = np.all(np.isfinite(cov), axis=(1, 2))
    bad_img = use & ~np.all(np.isfinite(img), axis=1)
    if np.any(bad_img):
        raise ValueError(
            f"image_points must be finite (no NaN or inf) where used; point "
            f"{int(np.flatnonzero(bad_img)[0])} is not"
        )
    what = " with finite weights" if weights is not None else ""
    if int(use.sum()) < 4:
        raise ValueError(f"object_points must hold at least 4 points{what}, got {int(use.sum())}")
    _check_pixels(img, Kf, use)
    _check_correspondences(obj[use], img[use], what)
    return obj, img, Kf, cov, use


def _ransac_start(cv2, obj, img, K, method: str, threshold, iterations, confidence):
    """``cv2.solvePnPRansac``'s start: ``(rvec, tvec, inliers)``."""
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        obj,
        img,
        K,
        None,
        iterationsCount=int(iterations),
        reprojectionError=float(threshold),
        confidence=float(confidence),
        flags=_cv_flag(cv2, method),
    )
    if not ok or inliers is None or len(inliers) < 4:
        found = 0 if inliers is None else len(inliers)
        raise RuntimeError(f"solve_pnp: RANSAC found {found} inliers, needs at least 4")
    inl = np.zeros(obj.shape[0], dtype=bool)
    inl[np.asarray(inliers).ravel()] = True
    return rvec.reshape(3, 1), tvec.reshape(3, 1), inl


def solve_pnp(
    object_points,
    image_points,
    K,
    *,
    method: str = "epnp",
    ransac: bool = False,
    weights=None,
    refine: bool = True,
    ransac_threshold: float = 8.0,
    ransac_iterations: int = 100,
    ransac_confidence: float = 0.99,
    return_inliers: bool = False,
):
    """Pose from 2D-3D correspondences: OpenCV start, LM refinement, optional weighted refinement.

    Steps: (1) a start from ``method`` on all points (or ``cv2.solvePnPRansac`` with that method
    when ``ransac=True``); (2) ``cv2.solvePnPRefineLM`` on the points (RANSAC inliers) when
    ``refine``; (3) with ``weights``, :func:`refine_pnp_weighted` minimising
    ``sum_i r_i^T S_i^-1 r_i``. Keypoints whose covariance is not finite (``vote`` marks an
    unconstrained or missing keypoint so) are left out, and then their image points may be NaN.
    The object points are solved centred and scaled to unit size (the pose mapped back), so
    model units of any magnitude give the same pose; a result that is not a finite rotation and
    translation is an error, never a pose.

    ``method="ap3p"`` is a minimal solver (OpenCV's takes exactly 4 points): with more points it
    runs on 4-point subsets and keeps the start that reprojects all points best. OpenCV's
    ``"iterative"`` needs 6 non-planar points for its DLT start; with fewer it starts from EPnP.

    Args:
        object_points: (N, 3) model points (model units), N >= 4.
        image_points: (N, 2) pixels (x, y), within ``MAX_PIXEL`` (1e9).
        K: (3, 3) intrinsic matrix (no distortion), entries within ``MAX_PIXEL``.
        method: ``"epnp"``, ``"sqpnp"``, ``"ap3p"`` or ``"iterative"``.
        ransac: run the start inside ``cv2.solvePnPRansac``.
        weights: optional (N, 2, 2) pixel covariances per keypoint, e.g.
            ``kdfvote.vote(kdf, mask, refine=True).covariance``.
        refine: run ``cv2.solvePnPRefineLM`` after the start.
        ransac_threshold: RANSAC inlier threshold in pixels.
        ransac_iterations: RANSAC iterations.
        ransac_confidence: RANSAC confidence.
        return_inliers: also return the (N,) bool mask of the points used in the final fit.

    Returns:
        ``(R, t)``: R (3, 3) and t (3,) float64, model-to-camera; ``(R, t, inliers)`` with
        ``return_inliers=True``.

    Raises:
        ValueError: wrong shapes; fewer than 4 (usable) points; NaN/inf in the points or ``K``;
            pixels or ``K`` beyond ``MAX_PIXEL``; collinear or coincident points; an unknown
            ``method``; a covariance that is not positive definite; no finite pose.
        RuntimeError: OpenCV found no pose (RANSAC with too few inliers, say).
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if ransac:
        _check_ransac(ransac_threshold, ransac_iterations, ransac_confidence)
    obj, img, Kf, cov, use = _pnp_inputs(object_points, image_points, K, weights)
    obj_n, c, s = _normalise(obj[use])
    obj_u = np.ascontiguousarray(obj_n)
    img_u = np.ascontiguousarray(img[use])
    cv2 = _cv2()
    try:
        if ransac:
            rvec, tvec, inl_u = _ransac_start(
                cv2,
                obj_u,
                img_u,
                Kf,
                method,
                ransac_threshold,
                ransac_iterations,
                ransac_confidence,
            )
        else:
            rvec, tvec = _initial_pose(cv2, obj_u, img_u, Kf, method)
            inl_u = np.ones(obj_u.shape[0], dtype=bool)
        obj_f = np.ascontiguousarray(obj_u[inl_u])
        img_f = np.ascontiguousarray(img_u[inl_u])
        if refine:
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-12)
            rvec, tvec = cv2.solvePnPRefineLM(obj_f, img_f, Kf, None, rvec, tvec, criteria=criteria)
    except cv2.error as exc:
        raise RuntimeError(f"solve_pnp: OpenCV's {method} solver failed ({exc})") from None
    R = _rodrigues(np.asarray(rvec, dtype=np.float64).ravel())
    t_n = np.asarray(tvec, dtype=np.float64).reshape(3)
    _finite_pose(R, t_n, "solve_pnp")
    if cov is not None:
        R, t_n = refine_pnp_weighted(obj_f, img_f, Kf, R, t_n, cov[use][inl_u])
    t = _denormalise(R, t_n, c, s)
    if return_inliers:
        mask = np.zeros(obj.shape[0], dtype=bool)
        mask[np.flatnonzero(use)[inl_u]] = True
        return R, t, mask
    return R, t
