"""kdfvote.silhouette: fit_depth, the depth at which an object's silhouette matches a mask, and
fit_pose, the whole pose, with pixels of other objects allowed to hide it; PoseEstimator(mesh=...)
fits each pose so (silhouette_fit "depth" or "pose")."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.data.mesh import Mesh
from kdfvote.data.render import render
from kdfvote.geometry import random_rotation
from kdfvote.silhouette import DEPTH_SEARCH, fit_depth, fit_pose

K = np.array([[600.0, 0.0, 63.5], [0.0, 600.0, 63.5], [0.0, 0.0, 1.0]])
R = random_rotation(np.random.default_rng(11))
T = np.array([5.0, -3.0, 800.0])


def _box(w=60.0, h=40.0, d=30.0) -> Mesh:
    """A closed box, ``w x h x d`` mm, centred on its origin."""
    s = np.array([w, h, d]) / 2
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * s
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]  # fmt: skip
    return Mesh(v, np.array(f))


@pytest.fixture(scope="module")
def box():
    return _box()


@pytest.fixture(scope="module")
def truth(box):
    return render(box, (R, T), K, 128, 128).mask(0)


@pytest.mark.parametrize("off", [0.85, 0.95, 1.04, 1.18])
def test_the_depth_comes_back(box, truth, off):
    fit = fit_depth(box, R, T * off, K, truth)
    assert abs(fit.scale * off - 1) < 0.004, (off, fit)
    assert fit.iou > 0.97 and fit.iou > fit.iou_before


def test_the_right_depth_stays(box, truth):
    fit = fit_depth(box, R, T, K, truth)
    assert fit.scale == 1.0 and fit.iou == fit.iou_before > 0.99


def test_pixels_of_other_objects_may_hide_it(box, truth):
    """The left half hidden by another object: told so, the fit finds the depth with the
    silhouette matching all that is seen; not told, the hidden half counts against every
    depth."""
    hidden = np.zeros_like(truth)
    hidden[:, :64] = True
    seen = truth & ~hidden
    told = fit_depth(box, R, T * 1.06, K, seen, hidden)
    assert abs(told.scale * 1.06 - 1) < 0.006, told
    assert told.iou > 0.99
    blind = fit_depth(box, R, T * 1.06, K, seen)
    assert blind.iou < 0.8, blind


def _coverage(box, t, n=4) -> np.ndarray:
    """The share of each pixel the box covers at ``(R, t)``: rendered n x n finer, averaged."""
    Kn = K.copy()
    Kn[:2] *= n
    Kn[:2, 2] += (n - 1) / 2  # pixel centres: pixel u of the fine image is (u - (n-1)/2) / n
    fine = render(box, (R, t), Kn, 128 * n, 128 * n).mask(0)
    return fine.reshape(128, n, 128, n).mean(axis=(1, 3))


def test_probabilities_fix_the_depth_between_pixels(box, truth):
    """A float mask is weighed pixel by pixel (the soft IoU): 0/1 floats fit as the bool mask
    does; the share of each outline pixel the object covers puts the depth within 0.2 %, where
    the same map's threshold at 0.5 moves the outline to whole pixels and errs more."""
    cover = _coverage(box, T)
    for off in (0.93, 1.05):
        as_bool = fit_depth(box, R, T * off, K, truth)
        as_float = fit_depth(box, R, T * off, K, truth.astype(np.float32))
        assert as_float == as_bool
        soft = abs(fit_depth(box, R, T * off, K, cover).scale * off - 1)
        hard = abs(fit_depth(box, R, T * off, K, cover >= 0.5).scale * off - 1)
        assert soft < 0.002 and soft < hard / 2, (off, soft, hard)
    half = fit_depth(box, R, T, K, truth * np.float32(0.5))  # unsure everywhere: a lower IoU
    assert half.scale == 1.0 and half.iou == pytest.approx(0.5, abs=0.01)


def test_out_of_range_stops_at_its_end(box, truth):
    far = 1.5  # beyond DEPTH_SEARCH: the fit goes as near as it may
    fit = fit_depth(box, R, T * far, K, truth)
    assert fit.scale == pytest.approx(DEPTH_SEARCH[0], rel=0.01)


def test_bad_input_is_named(box, truth):
    with pytest.raises(ValueError, match="mask: no object pixel"):
        fit_depth(box, R, T, K, np.zeros_like(truth))
    with pytest.raises(TypeError, match="mask: expected a bool array or float probabilities"):
        fit_depth(box, R, T, K, truth.astype(np.uint8))
    for bad, why in [(1.5, r"got values in \[0.0, 1.5\]$"), (np.nan, "and NaN or inf")]:
        p = truth.astype(np.float64)
        p[60, 60] = bad
        with pytest.raises(ValueError, match=r"mask: expected probabilities in \[0, 1\].* " + why):
            fit_depth(box, R, T, K, p)
    with pytest.raises(ValueError, match="others: expected the mask's shape"):
        fit_depth(box, R, T, K, truth, np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="t: expected"):
        fit_depth(box, R, T * -1, K, truth)
    with pytest.raises(ValueError, match="R: expected"):
        fit_depth(box, np.eye(2), T, K, truth)
    with pytest.raises(ValueError, match="K"):
        fit_depth(box, R, T, np.eye(3) * 2, truth)
    with pytest.raises(TypeError, match="mesh: expected"):
        fit_depth("box.ply", R, T, K, truth)


def test_the_estimator_fits_the_depth_to_its_mask():
    """A network with the true fields and mask (test_estimator's stand-in) on a toy scene: the
    pose is right, and with the swab's mesh its silhouette matches the mask at its depth; only
    the depth may move."""
    pytest.importorskip("torch")
    from test_estimator import _fake_network

    from kdfvote.data.toy import SwabDataset, swab_mesh
    from kdfvote.pipeline import PoseEstimator

    item = SwabDataset(1, seed=8080)[0]
    est = PoseEstimator(_fake_network(item))
    assert est.mesh is None
    fitted = est.with_mesh(swab_mesh())
    assert est.mesh is None and fitted.mesh is not None
    assert fitted.for_object(0).mesh is None  # another object: not this one's mesh
    z = float(np.ravel(item["t"])[2])
    plain = est.estimate(item["image"], item["K"])
    pose = fitted.estimate(item["image"], item["K"])
    assert plain.silhouette_iou is None and pose.silhouette_iou > 0.9
    assert abs(pose.t[2] / z - 1) < 0.005, (plain.t, pose.t, z)
    np.testing.assert_array_equal(pose.R, plain.R)
    np.testing.assert_allclose(pose.t / pose.t[2], plain.t / plain.t[2])  # along its ray
    with pytest.raises(TypeError, match="mesh: expected"):
        PoseEstimator(_fake_network(item), mesh=3)


def _turned(axis, degrees) -> np.ndarray:
    import cv2

    v = np.zeros(3)
    v[axis] = np.radians(degrees)
    return cv2.Rodrigues(v)[0]


def _angle(Ra, Rb) -> float:
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def _origin_px(t) -> np.ndarray:
    uvw = K @ t
    return uvw[:2] / uvw[2]


@pytest.mark.parametrize(
    ("axis", "degrees", "shift", "depth"),
    [(0, 6.0, (2.5, -1.5), 1.04), (1, -5.0, (-3.0, 0.0), 0.97), (2, 8.0, (0.0, 2.0), 1.0)],
)
def test_the_pose_comes_back(box, truth, axis, degrees, shift, depth):
    """Turned, shifted in the image and moved in depth, the pose comes back to the truth's:
    the depth fit alone can correct neither the turn nor the shift."""
    R0 = _turned(axis, degrees) @ R
    uv = _origin_px(T) + shift
    t0 = T[2] * depth * np.linalg.solve(K, (*uv, 1.0))
    fit = fit_pose(box, R0, t0, K, truth)
    assert _angle(fit.R, R) < 1.0, fit
    assert np.abs(_origin_px(fit.t) - _origin_px(T)).max() < 0.3, fit
    assert abs(fit.t[2] / T[2] - 1) < 0.005, fit
    assert fit.iou > 0.98 and fit.iou > fit.iou_before and fit.moves > 0
    depth_only = fit_depth(box, R0, t0, K, truth)
    assert depth_only.iou < fit.iou - 0.05


def test_the_right_pose_stays(box, truth):
    fit = fit_pose(box, R, T, K, truth)
    assert fit.moves == 0 and fit.iou == fit.iou_before > 0.99
    np.testing.assert_array_equal(fit.R, R)
    np.testing.assert_allclose(fit.t, T, rtol=1e-12)


def test_the_pose_fit_may_be_hidden(box, truth):
    """The left half hidden by another object: told so, the fit comes back to the truth; not
    told, it gives up the hidden half's match."""
    hidden = np.zeros_like(truth)
    hidden[:, :64] = True
    seen = truth & ~hidden
    R0 = _turned(1, 5.0) @ R
    told = fit_pose(box, R0, T * 1.03, K, seen, hidden)
    assert _angle(told.R, R) < 1.5 and abs(told.t[2] / T[2] - 1) < 0.01, told
    assert told.iou > 0.97
    blind = fit_pose(box, R0, T * 1.03, K, seen)
    assert blind.iou < told.iou - 0.1


def test_bad_input_to_the_pose_fit_is_named(box, truth):
    with pytest.raises(ValueError, match="mask: no object pixel"):
        fit_pose(box, R, T, K, np.zeros_like(truth))
    with pytest.raises(ValueError, match="others: expected the mask's shape"):
        fit_pose(box, R, T, K, truth, np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="t: expected"):
        fit_pose(box, R, np.array([0.0, 0.0, np.nan]), K, truth)
    with pytest.raises(TypeError, match="mesh: expected"):
        fit_pose(None, R, T, K, truth)


def test_the_estimator_fits_the_whole_pose():
    """silhouette_fit="pose": the estimator's pose is fit_pose's from the keypoint pose against
    its mask, and matches the mask at least as well as the depth fit's; the setting comes from
    the weights' metadata, and a bad one is named."""
    pytest.importorskip("torch")
    from test_estimator import _fake_network

    from kdfvote.data.toy import SwabDataset, swab_mesh
    from kdfvote.pipeline import PoseEstimator

    item = SwabDataset(1, seed=8080)[0]
    est = PoseEstimator(_fake_network(item), mesh=swab_mesh(), keypoint_scale=1.08)
    assert est.silhouette_fit == "depth"
    whole = est.with_silhouette_fit("pose")
    assert est.silhouette_fit == "depth" and whole.silhouette_fit == "pose"
    plain = est.with_mesh(None).estimate(item["image"], item["K"])
    depth = est.estimate(item["image"], item["K"])
    pose = whole.estimate(item["image"], item["K"])
    pred, seen = whole.predict(item["image"], item["K"])
    want = fit_pose(swab_mesh(), plain.R, plain.t, seen["K"], pred.mask[0])  # probabilities
    assert want.moves > 0
    np.testing.assert_allclose(pose.R, want.R, atol=1e-12)
    np.testing.assert_allclose(pose.t, want.t, rtol=1e-12)
    assert pose.silhouette_iou == want.iou >= depth.silhouette_iou > 0.9
    net = _fake_network(item)
    net.checkpoint_meta = {**(getattr(net, "checkpoint_meta", None) or {}),
                           "vote": {"silhouette_fit": "pose"}}  # fmt: skip
    assert PoseEstimator(net).silhouette_fit == "pose"
    with pytest.raises(ValueError, match="silhouette_fit: expected one of"):
        PoseEstimator(_fake_network(item), silhouette_fit="rotation")
    with pytest.raises(ValueError, match="silhouette_fit: expected one of"):
        est.with_silhouette_fit("all")
