"""Pose error metrics with bop_toolkit's names and definitions, plus the paper's accuracy helpers.

The error functions follow ``bop_toolkit_lib/pose_error.py`` (``add``, ``adi``, ``proj``, ``re``,
``te``, ``mssd``, ``mspd``) and ``misc.get_symmetry_transformations`` formula by formula, so
numbers compare with published ones: ADD / ADD-S / MSSD / te are in the model's units (BOP:
mm), ``proj`` and MSPD in pixels, ``re`` in degrees (the cosine clipped to [-1, 1] before
``acos``). ADD-S (``adi``) builds the k-d tree on the points in the *estimated* pose and queries
it with the points in the ground-truth pose, as bop_toolkit does.

Every error function takes one pose (R (3, 3), t (3,) or (3, 1)) and returns a float, or a stack of
poses (R (B, 3, 3), t (B, 3)) and returns (B,) float64; a single ground-truth pose broadcasts
against a stack of estimates.

Accuracy helpers (the paper's Sec. 4.2): :func:`add_s_accuracy` (ADD, or ADD-S for symmetric
objects, below 10 % of the diameter), :func:`proj_accuracy` (2D projection error below 5 px),
:func:`cm_degree` (5 cm, 5 degrees) and :func:`auc` (area under the ADD(-S) accuracy-threshold
curve up to 10 cm).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._checks import _array, _intrinsics, _points, _pose_stack, _positive
from ..geometry.projection import _project_poses
from ..geometry.rigid import check_rotations

__all__ = [
    "LMO_SYMMETRIC_IDS",
    "accuracy_curve",
    "add",
    "add_s",
    "add_s_accuracy",
    "adi",
    "auc",
    "cm_degree",
    "get_symmetry_transformations",
    "mspd",
    "mssd",
    "proj",
    "proj_sym",
    "proj_accuracy",
    "re",
    "te",
]

#: LM-O objects evaluated with ADD-S in the paper (and PVNet): eggbox (10) and glue (11).
LMO_SYMMETRIC_IDS: frozenset[int] = frozenset({10, 11})

# Points x poses handled at once (bounds the temporary (B, P, 3) arrays to ~100 MB).
_CHUNK = 1 << 22


def _pair(R_est, t_est, R_gt, t_gt):
    """Validated (B,3,3),(B,3),(B,3,3),(B,3) stacks and whether the result is a scalar."""
    check_rotations(R_est, "R_est")
    check_rotations(R_gt, "R_gt")
    Re, tE, single_e = _pose_stack(R_est, t_est, "R_est", "t_est")
    Rg, tG, single_g = _pose_stack(R_gt, t_gt, "R_gt", "t_gt")
    try:
        b = np.broadcast_shapes((Re.shape[0],), (Rg.shape[0],))[0]
    except ValueError as exc:
        raise ValueError(
            f"the estimated and ground-truth poses hold different numbers of poses: "
            f"{Re.shape[0]} and {Rg.shape[0]}"
        ) from exc
    Re = np.broadcast_to(Re, (b, 3, 3))
    tE = np.broadcast_to(tE, (b, 3))
    Rg = np.broadcast_to(Rg, (b, 3, 3))
    tG = np.broadcast_to(tG, (b, 3))
    for name, arr in (("R_est", Re), ("t_est", tE), ("R_gt", Rg), ("t_gt", tG)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite (no NaN or inf)")
    return Re, tE, Rg, tG, single_e and single_g


def _model(pts) -> np.ndarray:
    arr = _points(pts, "pts", 3)
    if arr.shape[0] == 0:
        raise ValueError("pts must hold at least one model point")
    return arr


def _out(values: np.ndarray, single: bool, what: str):
    """The error (or errors), never NaN or inf: a non-finite one comes from inputs that overflow
    float64 or from a point at zero depth (its projection is undefined)."""
    if not np.all(np.isfinite(values)):
        i = int(np.flatnonzero(~np.isfinite(values))[0])
        where = "" if single else f" for pose {i}"
        raise ValueError(
            f"{what}: the error{where} is {values[i]}, not a finite number: the coordinates "
            "overflow float64, or a model point lies at zero depth in a pose (its projection "
            "is undefined)"
        )
    return float(values[0]) if single else values


def _transform(pts: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(P,3) by (B,3,3),(B,3) -> (B,P,3): bop's ``transform_pts_Rt`` for each pose."""
    return np.einsum("bij,pj->bpi", R, pts) + t[:, None, :]


def _chunks(n_poses: int, n_pts: int):
    step = max(1, _CHUNK // max(1, n_pts))
    for start in range(0, n_poses, step):
        yield slice(start, min(n_poses, start + step))


def add(R_est, t_est, R_gt, t_gt, pts):
    """ADD: mean distance between model points in the estimated and the true pose (Hinterstoisser).

    Args:
        R_est: (3, 3) or (B, 3, 3) estimated rotation.
        t_est: (3,), (3, 1) or (B, 3) estimated translation.
        R_gt: (3, 3) or (B, 3, 3) ground-truth rotation.
        t_gt: (3,), (3, 1) or (B, 3) ground-truth translation.
        pts: (P, 3) model points.

    Returns:
        float, or (B,) float64 for stacked poses; in the model's units.
    """
    Re, tE, Rg, tG, single = _pair(R_est, t_est, R_gt, t_gt)
    p = _model(pts)
    out = np.empty(Re.shape[0])
    for s in _chunks(Re.shape[0], p.shape[0]):
        diff = _transform(p, Re[s], tE[s]) - _transform(p, Rg[s], tG[s])
        out[s] = np.linalg.norm(diff, axis=2).mean(axis=1)
    return _out(out, single, "add")


def adi(R_est, t_est, R_gt, t_gt, pts):
    """ADD-S: mean distance from each model point in the true pose to the nearest in the estimate.

    As bop_toolkit: a ``scipy.spatial.cKDTree`` on the points in the estimated pose, queried with
    the points in the ground-truth pose (k = 1); without SciPy (the torch-free ``[onnx]``
    install) the same nearest distances by brute force in NumPy, in blocks.

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        pts: (P, 3) model points.

    Returns:
        float, or (B,) float64; in the model's units. Never larger than :func:`add`.
    """
    Re, tE, Rg, tG, single = _pair(R_est, t_est, R_gt, t_gt)
    p = _model(pts)
    out = np.empty(Re.shape[0])
    for i in range(Re.shape[0]):
        pts_est = p @ Re[i].T + tE[i]
        pts_gt = p @ Rg[i].T + tG[i]
        out[i] = _nearest_distances(pts_est, pts_gt).mean()
    return _out(out, single, "adi")


def _nearest_distances(ref: np.ndarray, query: np.ndarray) -> np.ndarray:
    """For each query point, the distance to the nearest point of ``ref``."""
    try:
        from scipy.spatial import cKDTree
    except ImportError:
        out = np.empty(len(query))
        ref_sq = (ref**2).sum(1)
        for s in range(0, len(query), 256):  # |q - r|^2 = |q|^2 - 2 q.r + |r|^2, 256 rows at once
            q = query[s : s + 256]
            d2 = (q**2).sum(1)[:, None] - 2.0 * q @ ref.T + ref_sq[None, :]
            out[s : s + 256] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
        return out
    return cKDTree(ref).query(query, k=1)[0]


def add_s(R_est, t_est, R_gt, t_gt, pts, *, symmetric: bool = False):
    """ADD(-S): :func:`adi` for symmetric objects, :func:`add` otherwise (the paper's Eq. 8/9).

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        pts: (P, 3) model points.
        symmetric: use ADD-S (on LM-O: ``obj_id in LMO_SYMMETRIC_IDS``).

    Returns:
        float, or (B,) float64.
    """
    fn = adi if symmetric else add
    return fn(R_est, t_est, R_gt, t_gt, pts)


def proj(R_est, t_est, R_gt, t_gt, K, pts):
    """2D projection error: mean pixel distance between the projected model points (Brachmann).

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        K: (3, 3) intrinsic matrix.
        pts: (P, 3) model points.

    Returns:
        float, or (B,) float64, in pixels.
    """
    Re, tE, Rg, tG, single = _pair(R_est, t_est, R_gt, t_gt)
    Kf = _intrinsics(K)
    p = _model(pts)
    out = np.empty(Re.shape[0])
    for s in _chunks(Re.shape[0], p.shape[0]):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            diff = _project_poses(p, Kf, Re[s], tE[s]) - _project_poses(p, Kf, Rg[s], tG[s])
            out[s] = np.linalg.norm(diff, axis=2).mean(axis=1)
    return _out(out, single, "proj")


def proj_sym(R_est, t_est, R_gt, t_gt, K, pts, syms):
    """Symmetry-aware 2D projection error: :func:`proj` against the closest symmetric GT pose.

    ``min_S proj(est, gt . S)`` over the symmetry transformations ``syms`` (the list
    :func:`get_symmetry_transformations` returns, identity included; a continuous symmetry such as
    the swab's or a bottle's comes discretised). For objects whose keypoints lie on the symmetry
    axis, :func:`kdfvote.geometry.axial.canonical_roll` applied to both poses gives the exact
    roll-invariant error instead of a discretised one.

    Returns:
        float, or (B,) float64, in pixels.
    """
    Re, tE, Rg, tG, single = _pair(R_est, t_est, R_gt, t_gt)
    best = np.full(Re.shape[0], np.inf)
    for Rs, ts in _syms(syms):
        e = proj(Re, tE, Rg @ Rs, (Rg @ ts.reshape(3) + tG), K, pts)
        best = np.minimum(best, np.atleast_1d(e))
    return _out(best, single, "proj_sym")


def _rotations(R: Any, name: str) -> tuple[np.ndarray, bool]:
    arr = check_rotations(R, name)
    return (arr[None], True) if arr.ndim == 2 else (arr, False)


def re(R_est, R_gt):
    """Rotation error in degrees: ``acos(clip((trace(R_est R_gt^-1) - 1) / 2, -1, 1))``.

    Computed per pose exactly as bop_toolkit (``np.linalg.inv(R_gt)``, clipping, ``math.acos``).

    Args:
        R_est: (3, 3) or (B, 3, 3).
        R_gt: (3, 3) or (B, 3, 3).

    Returns:
        float, or (B,) float64, in degrees, in [0, 180].
    """
    Re, se = _rotations(R_est, "R_est")
    Rg, sg = _rotations(R_gt, "R_gt")
    try:
        b = np.broadcast_shapes((Re.shape[0],), (Rg.shape[0],))[0]
    except ValueError as exc:
        raise ValueError(
            f"R_est and R_gt hold different numbers of rotations: {Re.shape[0]} and {Rg.shape[0]}"
        ) from exc
    Re = np.broadcast_to(Re, (b, 3, 3))
    Rg = np.broadcast_to(Rg, (b, 3, 3))
    out = np.empty(b)
    for i in range(b):
        inv = np.linalg.inv(Rg[i])  # a checked rotation: never singular
        error_cos = float(0.5 * (np.trace(Re[i].dot(inv)) - 1.0))
        error_cos = min(1.0, max(-1.0, error_cos))
        out[i] = 180.0 * math.acos(error_cos) / np.pi
    return _out(out, se and sg, "re")


def te(t_est, t_gt):
    """Translation error ``|t_gt - t_est|`` in the units of t (BOP: mm).

    Args:
        t_est: (3,), (3, 1) or (B, 3).
        t_gt: (3,), (3, 1) or (B, 3).

    Returns:
        float, or (B,) float64.
    """
    a = _vectors(t_est, "t_est")
    b = _vectors(t_gt, "t_gt")
    single = a.shape[0] == 1 and b.shape[0] == 1 and _is_single(t_est) and _is_single(t_gt)
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            out = np.linalg.norm(b - a, axis=-1)
    except ValueError as exc:
        raise ValueError(
            f"t_est and t_gt hold different numbers of translations: {a.shape[0]} and {b.shape[0]}"
        ) from exc
    return _out(out, single, "te")


def _is_single(t: Any) -> bool:
    return np.shape(t) in ((3,), (3, 1))


def _vectors(t: Any, name: str) -> np.ndarray:
    arr = _array(t, name)
    if arr.shape in ((3,), (3, 1)):
        arr = arr.reshape(1, 3)
    elif not (arr.ndim == 2 and arr.shape[1] == 3):
        raise ValueError(f"{name} must have shape (3,), (3, 1) or (B, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


# --------------------------------------------------------------------------------------------
# symmetry-aware errors (BOP 2019)


def _unit_vector(v: np.ndarray) -> np.ndarray:
    data = np.array(v, dtype=np.float64, copy=True)
    data /= math.sqrt(np.dot(data, data))
    return data


def _rotation_matrix(angle: float, direction) -> np.ndarray:
    """bop_toolkit's ``transform.rotation_matrix(angle, direction)[:3, :3]`` (Gohlke's formula)."""
    sina = math.sin(angle)
    cosa = math.cos(angle)
    direction = _unit_vector(np.asarray(direction, dtype=np.float64)[:3])
    R = np.diag([cosa, cosa, cosa])
    R += np.outer(direction, direction) * (1.0 - cosa)
    direction *= sina
    R += np.array(
        [
            [0.0, -direction[2], direction[1]],
            [direction[2], 0.0, -direction[0]],
            [-direction[1], direction[0], 0.0],
        ]
    )
    return R


#: Most rotations :func:`get_symmetry_transformations` makes of one continuous symmetry (0.01 deg).
MAX_SYM_STEPS = 36000


def _sym_list(model_info: Mapping[str, Any], key: str) -> list[Any]:
    v = model_info.get(key, [])
    if v is None:
        return []
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"model_info[{key!r}]: expected a list, got {type(v).__name__}")
    return list(v)


def get_symmetry_transformations(
    model_info: Mapping[str, Any], max_sym_disc_step: float
) -> list[dict[str, np.ndarray]]:
    """The symmetry transformations of a model, as bop_toolkit's ``misc`` function of that name.

    The identity, then each of ``model_info["symmetries_discrete"]`` (row-major 4x4); each
    continuous symmetry (``"symmetries_continuous"``: ``axis``, ``offset``) is discretised into
    ``ceil(pi / max_sym_disc_step)`` rotations by multiples of ``2 pi / count`` about the axis
    through the offset, and combined with every discrete one.

    Args:
        model_info: one object's entry of ``models_info.json``.
        max_sym_disc_step: the largest fraction of the diameter that the vertex farthest from the
            axis may travel between consecutive discretised rotations (BOP's default: 0.01).

    Returns:
        A list of ``{"R": (3, 3) float64, "t": (3, 1) float64}``, identity first.

    Raises:
        ValueError: ``max_sym_disc_step`` is not a finite positive number or asks for more than
            ``MAX_SYM_STEPS`` rotations per continuous symmetry; a malformed symmetry.
    """
    if (
        isinstance(max_sym_disc_step, bool)
        or not isinstance(max_sym_disc_step, (int, float, np.integer, np.floating))
        or not (math.isfinite(max_sym_disc_step) and max_sym_disc_step > 0)
    ):
        raise ValueError(
            f"max_sym_disc_step must be a finite positive number, got {max_sym_disc_step!r}"
        )
    # at least one rotation (the identity) per continuous symmetry, at most MAX_SYM_STEPS
    discrete_steps_count = max(1, math.ceil(math.pi / max_sym_disc_step))
    if discrete_steps_count > MAX_SYM_STEPS:
        raise ValueError(
            f"max_sym_disc_step={max_sym_disc_step!r} asks for {discrete_steps_count} rotations "
            f"per continuous symmetry; at most {MAX_SYM_STEPS} (max_sym_disc_step >= "
            f"pi / {MAX_SYM_STEPS})"
        )
    if not isinstance(model_info, Mapping):
        raise ValueError(
            f"model_info: expected a dict (models_info.json entry), got {type(model_info).__name__}"
        )
    trans_disc = [{"R": np.eye(3), "t": np.array([[0, 0, 0]]).T}]
    for i, sym in enumerate(_sym_list(model_info, "symmetries_discrete")):
        try:
            sym_4x4 = np.reshape(np.asarray(sym, dtype=np.float64), (4, 4))
        except (TypeError, ValueError):
            raise ValueError(
                f"model_info['symmetries_discrete'][{i}]: expected 16 numbers (a 4x4 matrix)"
            ) from None
        if not np.all(np.isfinite(sym_4x4)):
            raise ValueError(f"model_info['symmetries_discrete'][{i}]: expected finite values")
        trans_disc.append({"R": sym_4x4[:3, :3], "t": sym_4x4[:3, 3].reshape((3, 1))})

    trans_cont = []
    for i, sym in enumerate(_sym_list(model_info, "symmetries_continuous")):
        where = f"model_info['symmetries_continuous'][{i}]"
        try:
            axis = np.array(sym["axis"], dtype=np.float64).reshape(3)
            offset = np.array(sym["offset"], dtype=np.float64).reshape((3, 1))
        except (TypeError, ValueError, KeyError, IndexError):
            raise ValueError(
                f"{where}: expected {{'axis': 3 numbers, 'offset': 3 numbers}}, got {sym!r}"
            ) from None
        if not (
            np.all(np.isfinite(axis)) and np.all(np.isfinite(offset)) and np.linalg.norm(axis) > 0
        ):
            raise ValueError(f"{where}: expected a finite nonzero axis and a finite offset")
        discrete_step = 2.0 * np.pi / discrete_steps_count
        for i in range(discrete_steps_count):
            R = _rotation_matrix(i * discrete_step, axis)
            t = -R.dot(offset) + offset
            trans_cont.append({"R": R, "t": t})

    trans = []
    for tran_disc in trans_disc:
        if trans_cont:
            for tran_cont in trans_cont:
                R = tran_cont["R"].dot(tran_disc["R"])
                t = tran_cont["R"].dot(tran_disc["t"]) + tran_cont["t"]
                trans.append({"R": R, "t": t})
        else:
            trans.append(tran_disc)
    return trans


def _syms(syms: Sequence[Mapping[str, Any]]) -> list[tuple[np.ndarray, np.ndarray]]:
    if isinstance(syms, Mapping) or len(syms) == 0:
        raise ValueError(
            "syms must be a non-empty list of {'R': (3, 3), 't': (3, 1)} dicts "
            "(get_symmetry_transformations)"
        )
    out = []
    for i, sym in enumerate(syms):
        try:
            R = np.asarray(sym["R"], dtype=np.float64)
            t = np.asarray(sym["t"], dtype=np.float64)
        except (KeyError, TypeError, IndexError) as exc:
            raise ValueError(f"syms[{i}] must be a dict with 'R' and 't'") from exc
        if R.shape != (3, 3) or t.size != 3:
            raise ValueError(f"syms[{i}] must have R (3, 3) and t (3, 1), got {R.shape}, {t.shape}")
        check_rotations(R, f"syms[{i}]['R']")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"syms[{i}]['t'] must be finite (no NaN or inf)")
        out.append((R, t.reshape(3)))
    return out


def _sym_max_errors(R_est, t_est, R_gt, t_gt, pts, syms, fn, what: str):
    Re, tE, Rg, tG, single = _pair(R_est, t_est, R_gt, t_gt)
    p = _model(pts)
    sy = _syms(syms)
    out = np.full(Re.shape[0], np.inf)
    for s in _chunks(Re.shape[0], p.shape[0]):
        est = fn(p, Re[s], tE[s])
        for Rs, ts in sy:
            R_gt_sym = Rg[s] @ Rs
            t_gt_sym = Rg[s] @ ts + tG[s]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                e = np.linalg.norm(est - fn(p, R_gt_sym, t_gt_sym), axis=2).max(axis=1)
            out[s] = np.minimum(out[s], e)
    return _out(out, single, what)


def mssd(R_est, t_est, R_gt, t_gt, pts, syms):
    """MSSD: the maximum symmetry-aware surface distance (BOP 2019).

    ``min over symmetries S of max over points |T_est x - T_gt S x|``.

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        pts: (P, 3) model points.
        syms: symmetry transformations from :func:`get_symmetry_transformations`.

    Returns:
        float, or (B,) float64, in the model's units.
    """
    return _sym_max_errors(R_est, t_est, R_gt, t_gt, pts, syms, _transform, "mssd")


def mspd(R_est, t_est, R_gt, t_gt, K, pts, syms):
    """MSPD: the maximum symmetry-aware projection distance (BOP 2019), in pixels.

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        K: (3, 3) intrinsic matrix.
        pts: (P, 3) model points.
        syms: symmetry transformations from :func:`get_symmetry_transformations`.

    Returns:
        float, or (B,) float64.
    """
    Kf = _intrinsics(K)

    def fn(p, R, t):
        return _project_poses(p, Kf, R, t)

    return _sym_max_errors(R_est, t_est, R_gt, t_gt, pts, syms, fn, "mspd")


# --------------------------------------------------------------------------------------------
# accuracies


def add_s_accuracy(
    R_est,
    t_est,
    R_gt,
    t_gt,
    pts,
    diameter: float,
    *,
    symmetric: bool = False,
    threshold: float = 0.1,
):
    """ADD(-S) accuracy: correct when ADD (ADD-S if ``symmetric``) < ``threshold * diameter``.

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        pts: (P, 3) model points.
        diameter: the object's diameter (``models_info.json``), in the model's units.
        symmetric: use ADD-S (on LM-O: eggbox and glue, ``LMO_SYMMETRIC_IDS``).
        threshold: fraction of the diameter (the paper: 0.1).

    Returns:
        bool, or (B,) bool.
    """
    d = _positive(diameter, "diameter")
    th = _positive(threshold, "threshold")
    err = add_s(R_est, t_est, R_gt, t_gt, pts, symmetric=symmetric)
    return _lt(err, th * d)


def proj_accuracy(R_est, t_est, R_gt, t_gt, K, pts, *, threshold: float = 5.0):
    """2D projection accuracy: correct when :func:`proj` < ``threshold`` pixels (the paper: 5).

    Returns:
        bool, or (B,) bool.
    """
    th = _positive(threshold, "threshold")
    return _lt(proj(R_est, t_est, R_gt, t_gt, K, pts), th)


def cm_degree(
    R_est,
    t_est,
    R_gt,
    t_gt,
    *,
    cm: float = 5.0,
    degree: float = 5.0,
    units_per_cm: float = 10.0,
):
    """n cm, n degree accuracy: correct when ``te < cm`` and ``re < degree``.

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        cm: translation threshold in centimetres.
        degree: rotation threshold in degrees.
        units_per_cm: model units per centimetre (10 for BOP's millimetres, 0.01 for metres).

    Returns:
        bool, or (B,) bool.
    """
    c = _positive(cm, "cm")
    deg = _positive(degree, "degree")
    u = _positive(units_per_cm, "units_per_cm")
    t_err = te(t_est, t_gt)
    r_err = re(R_est, R_gt)
    ok = (np.asarray(t_err) < c * u) & (np.asarray(r_err) < deg)
    return bool(ok) if np.ndim(ok) == 0 else ok


def accuracy_curve(errors, thresholds) -> np.ndarray:
    """Fraction of errors strictly below each threshold.

    Args:
        errors: (N,) errors >= 0 (NaN or +inf count as failures).
        thresholds: (T,) finite thresholds >= 0.

    Returns:
        (T,) float64 in [0, 1].

    Raises:
        ValueError: a threshold that is NaN, inf or negative; a negative error.
    """
    e = _errors(errors)
    th = _array(thresholds, "thresholds").reshape(-1)
    if not np.all(np.isfinite(th) & (th >= 0)):
        bad = th[~(np.isfinite(th) & (th >= 0))][0]
        raise ValueError(f"thresholds must be finite numbers >= 0, got {bad}")
    if e.size == 0:
        return np.zeros(th.shape)
    return (e[None, :] < th[:, None]).mean(axis=1)


def auc(errors, max_threshold: float = 100.0, *, method: str = "exact") -> float:
    """Area under the accuracy-threshold curve on [0, max_threshold], normalised to [0, 1].

    The paper's TOD table uses ADD(-S) up to 10 cm (``max_threshold=100`` for millimetres, 0.1
    for metres).

    ``method="exact"`` integrates the step curve ``A(tau) = mean(e < tau)`` exactly:
    ``AUC = mean_i max(0, 1 - e_i / max_threshold)`` (NaN/inf errors contribute 0).
    ``method="vocap"`` is the PoseCNN / YCB-Video toolbox ``VOCap`` (a right-endpoint sum over the
    sorted errors below the threshold), which is what KeyPose-era tables report; it exceeds the
    exact area by (largest error below the threshold) / (N * max_threshold).

    Args:
        errors: (N,) ADD(-S) errors in the same units as ``max_threshold``.
        max_threshold: upper end of the threshold range (> 0).
        method: ``"exact"`` or ``"vocap"``.

    Returns:
        float in [0, 1] (0 for no errors).
    """
    e = _errors(errors)
    T = _positive(max_threshold, "max_threshold")
    if method not in ("exact", "vocap"):
        raise ValueError(f"method must be 'exact' or 'vocap', got {method!r}")
    if e.size == 0:
        return 0.0
    if method == "exact":
        with np.errstate(invalid="ignore"):
            area = np.where(np.isfinite(e), np.clip(1.0 - e / T, 0.0, 1.0), 0.0)
        return float(area.mean())
    # VOCap as in the YCB-Video toolbox (PoseCNN): rec = sorted errors (inf beyond the
    # threshold), prec = cumulative fraction; area of the monotone step curve, normalised by T.
    d = np.sort(np.where(np.isfinite(e), e, np.inf))
    d[d > T] = np.inf
    acc = np.arange(1, d.size + 1, dtype=np.float64) / d.size
    keep = np.isfinite(d)
    if not np.any(keep):
        return 0.0
    rec, prec = d[keep], acc[keep]
    mrec = np.concatenate([[0.0], rec, [T]])
    mpre = np.concatenate([[0.0], prec, [prec[-1]]])
    for i in range(1, prec.shape[0]):
        mpre[i] = max(mpre[i], mpre[i - 1])
    steps = np.where(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[steps] - mrec[steps - 1]) * mpre[steps]) / T)


def _errors(errors) -> np.ndarray:
    """Errors >= 0; NaN and +inf are failed estimates (they count as wrong), -inf is an error."""
    e = _array(errors, "errors").reshape(-1)
    if np.any(e[~np.isnan(e)] < 0):
        raise ValueError("errors must be non-negative (NaN or +inf for a failed estimate)")
    return e


def _lt(err, limit: float):
    ok = np.asarray(err) < limit
    return bool(ok) if ok.ndim == 0 else ok
