"""PoseEstimator uses what the network was trained for: the checkpoint's max_distance and r,
voters from the predicted mask, the crop mode, the field type and the axis solver."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import require

torch = require("torch")
require("cv2")

from kdfvote.data.toy import SwabDataset  # noqa: E402
from kdfvote.kdf import field  # noqa: E402
from kdfvote.model import KDFNet, Prediction  # noqa: E402
from kdfvote.pipeline import PoseEstimator  # noqa: E402
from kdfvote.voting.direction import direction_field  # noqa: E402


def _fake_network(item, *, field_kind="distance", garbage=0.0, max_distance=64.0, crop="window"):
    """A KDFNet whose predict_fields returns the item's true fields, with ``garbage`` px added
    to every distance at or beyond ``max_distance`` (what a distance-limited network does)."""
    net = KDFNet(4, field=field_kind)
    net.checkpoint_meta = {
        "object": {"keypoints_3d": SwabDataset.split("val", 1).keypoints_3d.tolist()},
        "input_size": [128, 128],
        "config": {"max_distance": max_distance, "crop": crop, "field": field_kind},
    }
    h, w = item["mask"].shape
    d = field(item["keypoints_2d"], h, w).astype(np.float32)
    d = np.where(d >= 64.0, d + garbage, d).astype(np.float32)
    mask = item["mask"].astype(np.float32)

    def predict_fields(images, r=None, *, bf16=None):
        del r, bf16
        assert np.shape(images)[:2] == (h, w)  # window-trained: the whole image, unresized
        if field_kind == "direction":
            return Prediction(
                None, mask[None], None, direction_field(item["keypoints_2d"], h, w)[None]
            )
        return Prediction(d[None], mask[None], np.log(np.maximum(d, 1e-3) / 16)[None])

    net.predict_fields = predict_fields
    return net


@pytest.fixture(scope="module")
def item():
    return SwabDataset(1, seed=8080)[0]


def test_defaults_come_from_the_checkpoint(item):
    est = PoseEstimator(_fake_network(item))
    assert est.max_distance == 64.0 and est.input_size is None and est.solver == "axis"
    est = PoseEstimator(_fake_network(item, crop="object"))
    assert est.input_size == (128, 128)
    assert PoseEstimator(_fake_network(item), max_distance=None).max_distance is None
    # vote settings tuned on a val split (weights files carry them) come first; arguments win
    tuned = _fake_network(item)
    tuned.checkpoint_meta["vote"] = {"max_distance": 40.0, "threshold": 2.0}
    est = PoseEstimator(tuned)
    assert est.max_distance == 40.0
    assert est.vote_kwargs == {"threshold": 2.0, "refine": "log", "max_distance": 40.0}
    est = PoseEstimator(tuned, max_distance=None, threshold=1.0)
    assert est.max_distance is None
    assert est.vote_kwargs == {"threshold": 1.0, "refine": "log", "max_distance": None}


class TestSettingsAreCheckedAtOnce:
    """Issue 19: a misspelt or bad setting fails when the estimator is made, not at the first
    estimate."""

    def test_a_misspelt_keyword_is_a_type_error(self, item):
        with pytest.raises(TypeError, match="treshold"):
            PoseEstimator(_fake_network(item), treshold=2.0)
        with pytest.raises(TypeError, match="onto_axes"):
            PoseEstimator(_fake_network(item), onto_axes=False)

    @pytest.mark.parametrize(
        ("kw", "exc", "name"),
        [
            ({"threshold": -1.0}, ValueError, "threshold"),
            ({"n_voters": 2}, ValueError, "n_voters"),
            ({"n_triplets": 1.5}, TypeError, "n_triplets"),
            ({"refine": "cubic"}, ValueError, "refine"),
            ({"strategy": "greedy"}, ValueError, "strategy"),
            ({"seed": -1}, ValueError, "seed"),
            ({"num_threads": 0}, ValueError, "num_threads"),
            ({"method": "p3p"}, ValueError, "method"),
            ({"min_inlier_ratio": 1.5}, ValueError, "min_inlier_ratio"),
            ({"min_voters": -1}, ValueError, "min_voters"),
            ({"weighted": "yes"}, TypeError, "weighted"),
            ({"onto_axis": 1}, TypeError, "onto_axis"),
            ({"solver": "dlt"}, ValueError, "solver"),
            ({"mask_threshold": 1.0}, ValueError, "mask_threshold"),
            ({"cos_threshold": 0.99}, ValueError, "cos_threshold"),  # a direction setting
            ({"keypoint_scale": 0.0}, ValueError, "keypoint_scale"),
            ({"keypoint_scale": float("nan")}, ValueError, "keypoint_scale"),
            ({"keypoint_scale": "1.05"}, TypeError, "keypoint_scale"),
            ({"keypoint_scale": True}, TypeError, "keypoint_scale"),
        ],
    )
    def test_bad_values_name_the_setting(self, item, kw, exc, name):
        with pytest.raises(exc, match=name):
            PoseEstimator(_fake_network(item), **kw)

    def test_direction_settings_are_checked_too(self, item):
        net = _fake_network(item, field_kind="direction")
        with pytest.raises(ValueError, match="cos_threshold"):
            PoseEstimator(net, cos_threshold=1.5)
        with pytest.raises(ValueError, match="threshold"):
            PoseEstimator(net, threshold=2.0)  # the distance vote's setting
        with pytest.raises(ValueError, match="max_distance"):
            PoseEstimator(net, max_distance=30.0)
        est = PoseEstimator(net, cos_threshold=0.995, n_hypotheses=64, weighted=False)
        assert est.vote_kwargs == {"cos_threshold": 0.995, "n_hypotheses": 64, "refine": False}

    def test_the_settings_reach_the_vote_and_the_pose(self, item, monkeypatch):
        import kdfvote.pipeline as pipeline

        seen = {}
        real_vote, real_pose = pipeline.vote, pipeline.pose_from_keypoints

        def spy_vote(kdf, mask, **kw):
            seen["vote"] = kw
            return real_vote(kdf, mask, **kw)

        def spy_pose(res, K, kps, **kw):
            seen["pose"] = kw
            return real_pose(res, K, kps, **kw)

        monkeypatch.setattr(pipeline, "vote", spy_vote)
        monkeypatch.setattr(pipeline, "pose_from_keypoints", spy_pose)
        est = PoseEstimator(_fake_network(item), n_voters=512, seed=3, min_inliers=4)
        est.estimate(item["image"], item["K"])
        assert seen["vote"]["n_voters"] == 512 and seen["vote"]["seed"] == 3
        assert seen["vote"]["max_distance"] == 64.0 and seen["vote"]["refine"] == "log"
        assert seen["pose"]["min_inliers"] == 4 and seen["pose"]["solver"] == "axis"


def test_fields_beyond_the_limit_do_not_change_the_pose(item):
    poses = [
        PoseEstimator(_fake_network(item, garbage=g)).estimate(item["image"], item["K"])
        for g in (0.0, 37.0, 500.0)
    ]
    for p in poses[1:]:
        np.testing.assert_array_equal(p.R, poses[0].R)
        np.testing.assert_array_equal(p.t, poses[0].t)
    np.testing.assert_allclose(poses[0].keypoints_2d, item["keypoints_2d"], atol=0.05)
    assert poses[0].solver == "axis"
    # without the limit the garbage votes and moves the keypoints
    free = PoseEstimator(_fake_network(item, garbage=37.0), max_distance=None)
    moved = free.estimate(item["image"], item["K"])
    assert not np.allclose(moved.keypoints_2d, poses[0].keypoints_2d, atol=1e-6)


def test_distance_networks_refine_in_log_space(item):
    """A distance network regresses ln D, so its winners are refined on log residuals by
    default; refine=True (pixel residuals) and refine=False are still there."""
    import kdfvote

    net = _fake_network(item)
    pred = net.predict_fields(item["image"])
    mask = pred.mask[0] > 0.5
    rng = np.random.default_rng(5)
    noisy = pred.distances * np.exp(rng.normal(0, 0.05, pred.distances.shape))
    pred = Prediction(noisy.astype(np.float32), pred.mask, None)
    for refine, mode in ((None, "log"), (True, "distance"), (False, False)):
        kw = {} if refine is None else {"refine": refine}
        got = PoseEstimator(net, **kw).vote(pred, mask)
        want = kdfvote.vote(pred.distances[0], mask, max_distance=64.0, refine=mode)
        np.testing.assert_array_equal(got.keypoints, want.keypoints)
        assert (got.covariance is None) == (mode is False)
    # weighted=False: neither the vote's covariance nor a log refinement
    assert PoseEstimator(net, weighted=False).vote(pred, mask).covariance is None


def test_a_direction_checkpoint_votes_directions(item):
    est = PoseEstimator(_fake_network(item, field_kind="direction"))
    assert est.field == "direction" and est.max_distance is None
    pose = est.estimate(item["image"], item["K"])
    np.testing.assert_allclose(pose.keypoints_2d, item["keypoints_2d"], atol=0.05)


def test_roi_keeps_native_scale(item):
    x, y, w, h = item["bbox"]
    est = PoseEstimator(_fake_network(item))
    view = est._prepare(item["image"], item["K"], (x, y, w, h))
    assert view["image"].shape[0] % 32 == 0
    np.testing.assert_allclose(np.diag(view["crop"][:, :2]), [1.0, 1.0])


def test_no_object_is_an_error(item):
    net = _fake_network(item)
    empty = Prediction(
        np.ones((1, 4, 256, 256), np.float32), np.zeros((1, 256, 256), np.float32), None
    )
    net.predict_fields = lambda images, r=None, bf16=None: empty
    with pytest.raises(ValueError, match="no object pixel"):
        PoseEstimator(net).estimate(item["image"], item["K"])


def test_max_distance_is_checked(item):
    with pytest.raises(ValueError, match="max_distance"):
        PoseEstimator(_fake_network(item), max_distance=-3)


def test_spread_keypoints_scales_the_constellation_about_its_centroid():
    from kdfvote.pipeline import spread_keypoints
    from kdfvote.voting import VoteResult

    kp = np.array([[10.0, 10.0], [30.0, 10.0], [np.nan, np.nan], [20.0, 40.0]])
    cov = np.tile(np.eye(2), (4, 1, 1))
    res = VoteResult(kp, np.ones(4, np.int64), np.ones(4, np.int64), np.ones(4), cov)
    assert spread_keypoints(res, 1.0) is res
    out = spread_keypoints(res, 1.5)
    centre = np.array([20.0, 20.0])  # of the three found
    np.testing.assert_allclose(out.keypoints[[0, 1, 3]], centre + 1.5 * (kp[[0, 1, 3]] - centre))
    assert np.isnan(out.keypoints[2]).all()
    np.testing.assert_allclose(out.covariance, 2.25 * cov)
    np.testing.assert_array_equal(out.scores, res.scores)
    np.testing.assert_array_equal(res.keypoints[0], [10.0, 10.0])  # the input is left alone


def test_keypoint_scale_moves_the_pose_as_a_larger_object_would(item):
    """The voted keypoints spread by ``keypoint_scale`` before the pose: the object reads as
    larger, so nearer. The default is what the weights store (``meta["vote"]``), else 1."""
    net = _fake_network(item)
    plain = PoseEstimator(net)
    assert plain.keypoint_scale == 1.0
    base = plain.estimate(item["image"], item["K"])
    wide = PoseEstimator(net, keypoint_scale=1.1).estimate(item["image"], item["K"])
    # nearer, by up to 1 / 1.1 (a stick seen at a slant may also turn to look longer)
    assert 1 / 1.1 - 0.01 < wide.t[2] / base.t[2] < 0.99, (base.t, wide.t)
    centre = np.nanmean(base.keypoints_2d, axis=0)
    np.testing.assert_allclose(wide.keypoints_2d, centre + 1.1 * (base.keypoints_2d - centre))
    net.checkpoint_meta["vote"] = {"keypoint_scale": 1.1}
    stored = PoseEstimator(net)
    assert stored.keypoint_scale == 1.1
    np.testing.assert_allclose(stored.estimate(item["image"], item["K"]).t, wide.t)
    assert PoseEstimator(net, keypoint_scale=1.0).keypoint_scale == 1.0  # the argument wins
    net.checkpoint_meta["vote"] = {"keypoint_scale": -2}
    with pytest.raises(ValueError, match=r"meta\['vote'\]\['keypoint_scale'\]"):
        PoseEstimator(net)


def _crop_network(item, roi):
    """A crop-trained KDFNet that gives every crop the same fields: the item's keypoints where
    they are in the centred crop around ``roi``. Its calls' batch sizes are in ``net.calls``."""
    net = _fake_network(item, crop="object")
    centre = PoseEstimator(net)._crops({"image": item["image"], "K": item["K"]}, roi, (128, 128))
    A = np.asarray(centre["crop"])
    kp = item["keypoints_2d"] * np.diag(A[:, :2]) + A[:, 2]
    d = field(kp, 128, 128).astype(np.float32)
    yy, xx = np.mgrid[:128, :128]
    mask = (np.hypot(xx - kp[:, 0].mean(), yy - kp[:, 1].mean()) < 40).astype(np.float32)
    net.calls = []

    def predict_fields(images, r=None, *, bf16=None):
        del r, bf16
        n = 1 if np.ndim(images) == 3 else len(images)  # one image, or a batch
        net.calls.append(n)
        return Prediction(np.repeat(d[None], n, 0), np.repeat(mask[None], n, 0), None)

    net.predict_fields = predict_fields
    return net


def test_views_average_the_keypoints_of_shifted_crops(item):
    """Each view's keypoints are brought into the first crop's pixels and averaged. A network
    that sees the same thing in every crop places the object where each crop puts it: with the
    first two views (centred, shifted right) half the shift to the right; with five (right,
    left, down, up) back where the centred crop alone has it."""
    from kdfvote.pipeline import VIEW_SHIFTS

    roi = tuple(float(v) for v in item["bbox"])
    net = _crop_network(item, roi)
    kw = {"onto_axis": False, "seed": 0}
    plain = PoseEstimator(net, **kw).estimate(item["image"], item["K"], roi=roi)
    assert net.calls == [1]
    np.testing.assert_allclose(plain.keypoints_2d, item["keypoints_2d"], atol=0.3)
    shift = VIEW_SHIFTS[0][0] * 1.3 * max(roi[2], roi[3])
    two = PoseEstimator(net, views=2, **kw).estimate(item["image"], item["K"], roi=roi)
    np.testing.assert_allclose(two.keypoints_2d - plain.keypoints_2d, [[shift / 2, 0.0]] * 4,
                               atol=0.3)  # fmt: skip
    net.calls.clear()
    five = PoseEstimator(net, views=5, **kw).estimate(item["image"], item["K"], roi=roi)
    assert net.calls == [1, 4]  # the extra views in one batch
    np.testing.assert_allclose(five.keypoints_2d, plain.keypoints_2d, atol=0.3)
    # the four diagonals after them: the sixth view alone pulls a sixth of its shift; all nine
    # cancel again
    net.calls.clear()
    six = PoseEstimator(net, views=6, **kw).estimate(item["image"], item["K"], roi=roi)
    diag = np.array(VIEW_SHIFTS[4]) * 1.3 * max(roi[2], roi[3])
    assert diag[0] == diag[1] > 0 and np.hypot(*diag) == pytest.approx(shift)
    np.testing.assert_allclose(six.keypoints_2d - plain.keypoints_2d, [diag / 6] * 4, atol=0.3)
    nine = PoseEstimator(net, views=9, **kw).estimate(item["image"], item["K"], roi=roi)
    assert net.calls == [1, 5, 1, 8]
    np.testing.assert_allclose(nine.keypoints_2d, plain.keypoints_2d, atol=0.3)
    # estimate_many reads the same views
    many = PoseEstimator(net, views=2, **kw).estimate_many([item["image"]], [item["K"]], [roi])
    np.testing.assert_allclose(many[0].keypoints_2d, two.keypoints_2d, atol=1e-9)


def test_views_default_to_the_weights_and_are_checked(item):
    net = _fake_network(item, crop="object")
    assert PoseEstimator(net).views == 1
    net.checkpoint_meta["vote"] = {"views": 3}
    assert PoseEstimator(net).views == 3
    assert PoseEstimator(net, views=1).views == 1  # the argument wins
    assert PoseEstimator(net).with_views(5).views == 5
    for bad, exc in ((0, ValueError), (10, ValueError), (2.0, TypeError), (True, TypeError)):
        with pytest.raises(exc, match="views"):
            PoseEstimator(net, views=bad)
    net.checkpoint_meta["vote"] = {"views": 10}
    with pytest.raises(ValueError, match=r"meta\['vote'\]\['views'\]"):
        PoseEstimator(net)
    with pytest.raises(ValueError, match="views: 2 views need a network trained on object crops"):
        PoseEstimator(_fake_network(item), views=2)  # native-scale windows: one view


def test_views_average_the_masks_the_silhouette_fit_compares_with(item):
    """The fit's mask is the views' mean probability, each view resampled into the first
    crop's pixels: the disk every crop shows, seen by two crops 7.68 px apart, is where both put
    it (bilinear, so within a pixel of it)."""
    from kdfvote.data.toy import swab_mesh
    from kdfvote.pipeline import VIEW_SHIFTS

    roi = tuple(float(v) for v in item["bbox"])
    net = _crop_network(item, roi)
    est = PoseEstimator(net, views=2, seed=0, mesh=swab_mesh())  # the masks are the fit's
    view = est._prepare(item["image"], item["K"], roi)
    assert len(view["views"]) == 1
    pred = net.predict_fields(view["image"])
    mask = pred.mask[0] > 0.5
    _, fit_prob, others = est._read(pred, 0, view, mask)
    assert others is None  # a network of one object
    assert fit_prob.dtype == np.float64 and 0.0 <= fit_prob.min() and fit_prob.max() <= 1.0
    fit_mask = fit_prob > 0.5  # the probabilities, which the fit weighs (kdfvote.silhouette)
    shift = VIEW_SHIFTS[0][0] * 128  # px of the crop: the view looks further right
    assert 7 < shift < 8
    right = lambda m, n: np.pad(m, ((0, 0), (n, 0)))[:, :128]  # noqa: E731
    assert not (fit_mask & ~(mask & right(mask, 7))).any()
    assert not ((mask & right(mask, 8)) & ~fit_mask).any()
    assert fit_mask.sum() < mask.sum()
    # where only one of the two crops gives the disk, the fit is half sure of it
    one = (mask & ~right(mask, 7) & ~right(mask, 8)) | (~mask & right(mask, 7) & right(mask, 8))
    assert one.sum() > 100
    np.testing.assert_allclose(fit_prob[one], 0.5, atol=1e-6)
    single = PoseEstimator(net, seed=0, mesh=swab_mesh())
    _, plain, _ = single._read(pred, 0, single._prepare(item["image"], item["K"], roi), mask)
    np.testing.assert_array_equal(plain, pred.mask[0])  # one view: its probabilities as they are


def test_views_that_miss_the_object_leave_the_fit_its_first_crop(item):
    """Where the views' mean mask is empty (the object a sliver only the first crop sees), the
    silhouette fit compares with the first crop's mask: an estimate, not an error."""
    from kdfvote.data.toy import swab_mesh

    roi = tuple(float(v) for v in item["bbox"])
    net = _crop_network(item, roi)
    seen = net.predict_fields

    def only_the_first(images, r=None, *, bf16=None):
        pred = seen(images, r, bf16=bf16)
        if np.ndim(images) == 3:  # the first crop: a faint mask; the other views: nothing
            return Prediction(pred.distances, 0.6 * pred.mask, None)
        return Prediction(pred.distances, 0.0 * pred.mask, None)

    net.predict_fields = only_the_first
    est = PoseEstimator(net, views=5, seed=0, onto_axis=False, mesh=swab_mesh())
    view = est._prepare(item["image"], item["K"], roi)
    pred = net.predict_fields(view["image"])
    mask = pred.mask[0] > 0.5
    _, fit_prob, _ = est._read(pred, 0, view, mask)
    np.testing.assert_array_equal(fit_prob, pred.mask[0])  # the first crop's own (0.6 each)
    pose = est.estimate(item["image"], item["K"], roi=roi)
    assert pose.silhouette_iou is not None
