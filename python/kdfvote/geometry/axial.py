"""Poses of objects whose keypoints lie on one line: a symmetry axis (the swab, bottles, cans).

Collinear keypoints fix five of the six degrees of freedom: the axis' direction (2) and position
(3). The roll about the axis is unobservable from them, so :func:`solve_axis_pose` fixes it by one
documented, canonical rule (:func:`canonical_roll`), and the metrics compare such poses up to the
roll (:func:`kdfvote.evaluation.metrics.proj_sym`, ADD-S, or :func:`canonical_roll` applied to
both poses).

The canonical roll. Let ``u`` be the model's unit axis direction (from the first keypoint to the
last) and ``e`` the model's reference direction perpendicular to it: the model's x axis made
perpendicular to ``u`` (its y axis where x is parallel to ``u``). In the camera frame the axis is
``a = R u`` through the point ``c = R p0 + t`` (``p0`` the keypoints' mean). The canonical ``R``
turns ``e`` towards the camera: ``R e`` is the unit component of ``-c`` (from the object to the
camera centre) perpendicular to ``a``. When the axis points at the camera (that component is
shorter than 1e-9 of ``|c|``) ``R e`` is the component of the camera's ``-y`` (up) instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import _array, _points3, _rank_ok
from .pnp import _check_pixels
from .rigid import check_rotations

__all__ = [
    "axis_of",
    "canonical_roll",
    "is_collinear",
    "mask_axis",
    "onto_mask_axis",
    "solve_axis_pose",
]

#: Relative tolerance of collinearity: second singular value over the first of the centred points.
COLLINEAR_RTOL = 1e-9

#: A mask whose pixels spread at least this many times more along its principal line than across
#: it has that line as its symmetry axis (:func:`mask_axis`); a rounder mask has none we trust.
MIN_ELONGATION = 3.0


def is_collinear(points: Any, rtol: float = COLLINEAR_RTOL) -> bool:
    """True when the (N, 3) points (N >= 2, at least two distinct) lie on one line."""
    pts = _points3(points, "points")
    if len(pts) < 2:
        return False
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    return bool(s[0] > 0 and s[1] <= rtol * s[0])


def axis_of(points: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The line through collinear model points.

    Returns:
        ``(p0, u, s)``: the points' mean (3,), the unit direction (3,) from the first point
        towards the last, and each point's signed position ``s_i`` along it, so that
        ``points[i] = p0 + s_i u``.

    Raises:
        ValueError: the points are not collinear or are all one point.
    """
    pts = _points3(points, "points")
    if not is_collinear(pts):
        raise ValueError("points: expected at least two distinct collinear points")
    p0 = pts.mean(axis=0)
    u = np.linalg.svd(pts - p0)[2][0]
    if np.dot(pts[-1] - pts[0], u) < 0:
        u = -u
    return p0, u, (pts - p0) @ u


def mask_axis(mask: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """The image line of a rotationally symmetric object's axis, from its mask.

    The plane through the camera centre and the object's axis is a mirror plane of the scene,
    so the silhouette is mirror-symmetric about the projected axis, and for an elongated object
    that is the principal line of the mask's pixels.

    Args:
        mask: (H, W) array, nonzero = object.

    Returns:
        ``(centre, direction)`` in pixels (x, y): the pixels' mean and the unit direction of
        their principal line; None when the mask has fewer than 3 pixels or is not elongated
        (spread along the line under :data:`MIN_ELONGATION` times that across it).
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask: expected shape (H, W), got {m.shape}")
    ys, xs = np.nonzero(m)
    if len(xs) < 3:
        return None
    pts = np.stack([xs, ys], axis=1).astype(np.float64)
    centre = pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(pts - centre, full_matrices=False)
    if sv[1] * MIN_ELONGATION > sv[0]:
        return None
    return centre, vt[0]


def onto_mask_axis(keypoints: Any, mask: Any) -> np.ndarray:
    """Keypoints (N, 2) moved onto the mask's symmetry axis (:func:`mask_axis`): each one's
    position along the axis is kept, its offset across it dropped. Unchanged (a copy) when the
    mask has no axis; NaN rows stay NaN.

    Why: the distance fields of a symmetric silhouette are mirror-symmetric about that axis, so
    for a keypoint on the axis the vote sees two equally supported mirror images either side of
    it, and lands on one. On the resnet18 swab model they sat 3.4 px off the axis (median); moved
    onto it, the paper's Table I accuracy at 1 px goes from 47 to 93 % (docs/pipeline.md).
    """
    k = np.array(keypoints, dtype=np.float64)
    if k.ndim != 2 or k.shape[1] != 2:
        raise ValueError(f"keypoints: expected shape (N, 2), got {k.shape}")
    line = mask_axis(mask)
    if line is None:
        return k
    centre, direction = line
    along = (k - centre) @ direction
    return centre + along[:, None] * direction


def _reference_direction(u: np.ndarray) -> np.ndarray:
    """The model's x axis made perpendicular to ``u`` (its y axis where x is parallel to u)."""
    for base in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        e = base - np.dot(base, u) * u
        n = np.linalg.norm(e)
        if n > 1e-6:
            return e / n
    raise AssertionError("unreachable: x and y cannot both be parallel to a unit vector")


def _frame(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Camera-frame direction that the model's reference direction takes (canonical roll)."""
    for v in (-c, np.array([0.0, -1.0, 0.0])):
        w = v - np.dot(v, a) * a
        n = np.linalg.norm(w)
        if n > 1e-9 * max(float(np.linalg.norm(v)), 1e-300):
            return w / n
    w = np.cross(a, [1.0, 0.0, 0.0])  # a is along -y: any perpendicular
    return w / np.linalg.norm(w)


def _rotation_for(u: np.ndarray, e: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking the orthonormal pair (u, e) to (a, b)."""
    M = np.stack([u, e, np.cross(u, e)], axis=1)
    N = np.stack([a, b, np.cross(a, b)], axis=1)
    return N @ M.T


def canonical_roll(R: Any, t: Any, keypoints_3d: Any) -> tuple[np.ndarray, np.ndarray]:
    """The same pose with its roll about the keypoints' axis set by the canonical rule.

    The axis (its direction and every point on it) stays where ``(R, t)`` puts it; only the roll
    changes (see the module docstring). Two poses that differ only by a roll about the axis give
    the same result, so errors between canonicalised poses are roll-invariant.

    Args:
        R: (3, 3) rotation. t: (3,) translation (model units).
        keypoints_3d: (N, 3) collinear model keypoints defining the axis.

    Returns:
        (R, t) float64.
    """
    Rm = check_rotations(R, "R")  # a scaled R gave a plausible pose
    if Rm.shape != (3, 3):
        raise ValueError(f"R: expected a finite (3, 3) rotation, got shape {Rm.shape}")
    tv = _array(t, "t").reshape(-1)
    if tv.shape != (3,) or not np.all(np.isfinite(tv)):
        raise ValueError(f"t: expected a finite (3,) translation, got shape {tv.shape}")
    p0, u, _ = axis_of(keypoints_3d)
    a = Rm @ u
    a /= np.linalg.norm(a)
    c = Rm @ p0 + tv
    Rc = _rotation_for(u, _reference_direction(u), a, _frame(a, c))
    return Rc, c - Rc @ p0


def _line_from_rays(rays: np.ndarray, s: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, ...]:
    """Linear start: rays m_i (unit-free) and positions s_i give c + s_i a up to scale (DLT)."""
    rows = []
    for m, si, wi in zip(rays, s, w, strict=True):
        # m x (c + s a) = 0: two independent rows per point (of the three of the cross product)
        Mx = np.array([[0, -m[2], m[1]], [m[2], 0, -m[0]], [-m[1], m[0], 0]])
        rows.append(wi * np.hstack([Mx, si * Mx]))
    A = np.vstack(rows)
    v = np.linalg.svd(A)[2][-1]
    c, a = v[:3], v[3:]
    n = np.linalg.norm(a)
    if not n > 0:
        raise ValueError("image_points: the keypoints do not determine an axis")
    c, a = c / n, a / n
    if c[2] < 0:  # in front of the camera
        c, a = -c, -a
    return c, a


def solve_axis_pose(
    object_points: Any,
    image_points: Any,
    K: Any,
    *,
    weights: Any = None,
    refine: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Pose of an object from collinear keypoints: the axis exactly, the roll canonically.

    The camera-frame axis ``c + s a`` (``|a| = 1``) is found linearly from the keypoints' rays
    and their known positions ``s_i`` along the model axis, then refined by Gauss-Newton on the
    reprojection error (whitened by ``weights`` where given). The roll follows
    :func:`canonical_roll`.

    Args:
        object_points: (N, 3) collinear model keypoints, N >= 3 (three fix the axis' depth).
        image_points: (N, 2) pixels (x, y); rows may be NaN where ``weights`` marks them unusable.
        K: (3, 3) intrinsic matrix.
        weights: optional (N, 2, 2) pixel covariances; keypoints whose covariance is not finite and
            positive definite are left out.
        refine: run the non-linear refinement after the linear start.

    Returns:
        (R (3, 3), t (3,)) float64, model to camera.

    The positions along the axis are solved at unit scale (the pose mapped back), so model units
    of any magnitude give the same pose.

    Raises:
        ValueError: bad shapes, non-collinear object points, fewer than 3 usable keypoints,
            usable keypoints that all fall on one pixel (they fix no axis), pixels or ``K``
            beyond ``MAX_PIXEL``, no finite pose.
    """
    obj = _points3(object_points, "object_points")
    img = _array(image_points, "image_points")
    if img.shape != (len(obj), 2):
        raise ValueError(f"image_points: expected shape ({len(obj)}, 2), got {img.shape}")
    Km = np.asarray(K, dtype=np.float64)
    if Km.shape != (3, 3) or not np.all(np.isfinite(Km)):
        raise ValueError(f"K: expected a finite (3, 3) intrinsic matrix, got shape {Km.shape}")
    if not (Km[0, 0] > 0 and Km[1, 1] > 0) or not np.allclose(Km[2], [0, 0, 1]):
        raise ValueError("K: expected positive focal lengths and a last row (0, 0, 1)")
    p0, u, s = axis_of(obj)
    usable = np.all(np.isfinite(img), axis=1)
    whiten = np.tile(np.eye(2), (len(obj), 1, 1))
    if weights is not None:
        cov = np.asarray(weights, dtype=np.float64)
        if cov.shape != (len(obj), 2, 2):
            raise ValueError(f"weights: expected shape ({len(obj)}, 2, 2), got {cov.shape}")
        for i in range(len(obj)):
            ci = cov[i]
            ok = np.all(np.isfinite(ci)) and np.all(np.linalg.eigvalsh((ci + ci.T) / 2) > 0)
            if ok:
                whiten[i] = np.linalg.cholesky(np.linalg.inv((ci + ci.T) / 2)).T
            usable[i] &= bool(ok)
    if usable.sum() < 3 or np.ptp(s[usable]) <= 0:
        raise ValueError(
            f"image_points: the axis pose needs 3 usable keypoints, got {int(usable.sum())}"
        )
    _check_pixels(img, Km, usable)
    if not _rank_ok(img[usable], 1):
        raise ValueError("image_points: the usable keypoints all fall on one pixel: no axis")
    scale = float(np.abs(s).max())  # > 0: the points are distinct
    obj_s, img_u, W = s[usable] / scale, img[usable], whiten[usable]
    Kinv = np.linalg.inv(Km)
    rays = (Kinv @ np.hstack([img_u, np.ones((len(img_u), 1))]).T).T
    c, a = _line_from_rays(rays, obj_s, np.ones(len(obj_s)))
    if refine:
        c, a = _refine_axis(c, a, obj_s, img_u, Km, W)
    R = _rotation_for(u, _reference_direction(u), a, _frame(a, c))
    with np.errstate(over="ignore", invalid="ignore"):
        t = scale * c - R @ p0
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError("object_points, image_points, K: no finite axis pose fits them")
    return R, t


def _project_line(c, a, s, K) -> np.ndarray:
    X = c[None] + s[:, None] * a[None]
    x = X @ K.T
    return x[:, :2] / x[:, 2:3]


def _tangent(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to ``a`` and each other: ``a``'s 2 degrees of freedom."""
    # a x e_x or a x e_y, written out: np.cross costs ~0.1 ms a call, most of a refinement step
    b1 = np.array([0.0, a[2], -a[1]]) if abs(a[0]) < 0.9 else np.array([-a[2], 0.0, a[0]])
    b1 /= np.linalg.norm(b1)
    b2 = np.array(
        [a[1] * b1[2] - a[2] * b1[1], a[2] * b1[0] - a[0] * b1[2], a[0] * b1[1] - a[1] * b1[0]]
    )
    return b1, b2


def _axis_jacobian(c, a, b1, b2, s, K, W) -> np.ndarray:
    """d(whitened residual)/d(c, theta1, theta2) at (c, a), where a moves as
    normalise(a + theta1 b1 + theta2 b2): (2N, 5), analytic.

    A pixel ``p_k = (K_k . X) / (K_2 . X)`` of ``X = c + s a`` has ``dp_k/dX = (K_k - p_k K_2)
    / (K_2 . X)``; ``dX/dc`` is the identity and ``dX/dtheta_j = s b_j``. (Forward differences,
    five residual calls an iteration, were most of the swab frame's pose time.)
    """
    X = c[None] + s[:, None] * a[None]
    x = X @ K.T
    p = x[:, :2] / x[:, 2:3]
    dp = (K[None, :2, :] - p[:, :, None] * K[None, 2:3, :]) / x[:, 2, None, None]  # (N, 2, 3)
    J = np.concatenate(
        [dp, (dp @ b1)[..., None] * s[:, None, None], (dp @ b2)[..., None] * s[:, None, None]],
        axis=2,
    )
    return np.einsum("nij,njk->nik", W, J).reshape(-1, 5)


def _refine_axis(c, a, s, img, K, W, iterations: int = 20):
    """Gauss-Newton (Levenberg-damped) on the whitened reprojection error over (c, a), |a| = 1."""

    def residual(cc, aa):
        r = _project_line(cc, aa, s, K) - img
        return np.einsum("nij,nj->ni", W, r).ravel()

    r = residual(c, a)
    cost, lam = float(r @ r), 1e-3
    for _ in range(iterations):
        b1, b2 = _tangent(a)
        J = _axis_jacobian(c, a, b1, b2, s, K, W)
        H, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(10):
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
            cn = c + step[:3]
            an = a + step[3] * b1 + step[4] * b2
            an /= np.linalg.norm(an)
            rn = residual(cn, an)
            cn_cost = float(rn @ rn)
            if np.isfinite(cn_cost) and cn_cost < cost and cn[2] > 0:
                c, a, r = cn, an, rn
                # converged once a step gains under 1e-12 of the cost: far below a pixel
                improved = cost - cn_cost > 1e-12 * max(cost, 1e-300)
                cost, lam = cn_cost, max(lam / 10, 1e-12)
                break
            lam *= 10
        if not improved:
            break
    return c, a
