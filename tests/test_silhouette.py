"""kdfvote.silhouette.fit_depth: the depth at which an object's silhouette matches a mask, with
pixels of other objects allowed to hide it; PoseEstimator(mesh=...) fits each pose's depth so."""

from __future__ import annotations

import numpy as np
import pytest

from kdfvote.data.mesh import Mesh
from kdfvote.data.render import render
from kdfvote.geometry import random_rotation
from kdfvote.silhouette import DEPTH_SEARCH, fit_depth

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


def test_out_of_range_stops_at_its_end(box, truth):
    far = 1.5  # beyond DEPTH_SEARCH: the fit goes as near as it may
    fit = fit_depth(box, R, T * far, K, truth)
    assert fit.scale == pytest.approx(DEPTH_SEARCH[0], rel=0.01)


def test_bad_input_is_named(box, truth):
    with pytest.raises(ValueError, match="mask: no object pixel"):
        fit_depth(box, R, T, K, np.zeros_like(truth))
    with pytest.raises(TypeError, match="mask: expected a bool"):
        fit_depth(box, R, T, K, truth.astype(np.uint8))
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
