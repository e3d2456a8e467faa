"""The shipped swab model: image -> network -> vote -> axis pose on held-out toy scenes.

The seeds here are used nowhere else (training used 0, 1 and 3, the validation split 2000, the
demo 31337). The bounds are issue 8's bar: at least 90 % of scenes with every reprojected keypoint
within 5 px, and a median of each scene's largest error under 2 px. The model that ships today
(EfficientNet-Lite0, 8100 steps over flat, procedural and photographic backgrounds; issue 18)
gets 96 % and 1.72 px on these 24 scenes (seed 4242, 100 scenes: 97 % and 1.71 px; the val
split 96 % and 1.82 px), with the vote refined on log distances (``refine="log"``, the
estimator's default for distance networks) at its tuned 2.5 px and 48 px (chosen on the val
split), and the keypoints moved onto the mask's symmetry axis before the axis pose (``onto_axis``,
the default). Without that step: 88 % and 3.90 px here, 89 % and 3.63 px on seed 4242.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import require

torch = require("torch")
require("cv2")

from kdfvote.cli.demo_swab import run_swab_demo, scene_errors  # noqa: E402
from kdfvote.data.toy import SwabDataset  # noqa: E402
from kdfvote.pipeline import PoseEstimator  # noqa: E402
from kdfvote.weights import pretrained_path  # noqa: E402


@pytest.fixture(scope="module")
def est():
    return PoseEstimator.pretrained("swab")


def test_shipped_file_is_compact_and_described(est):
    from pathlib import Path

    assert Path(pretrained_path("swab")).stat().st_size < 10e6
    meta = est.model.checkpoint_meta
    assert est.field == "distance" and est.solver == "axis"
    # the vote's limit tuned on the val split, within the one it was trained with
    assert est.max_distance == meta["vote"]["max_distance"] <= meta["config"]["max_distance"]
    assert meta["trained"]["val"]["n"] >= 50


def test_the_model_files_fit_the_budget():
    """Issue 18: every shipped model's files (``.onnx`` + slim ``.pt``) come to 60 MB at most."""
    from kdfvote.weights import PRETRAINED, PRETRAINED_KINDS

    sizes = {
        f"{n}{suffix}": Path(pretrained_path(n, kind)).stat().st_size
        for n in PRETRAINED
        for kind, suffix in PRETRAINED_KINDS.items()
    }
    assert sum(sizes.values()) <= 60e6, sizes


def _worst_errors(est, ds, background=None, zoom=1.0, roi=False) -> np.ndarray:
    """Each scene's largest reprojected keypoint error (inf where no pose), the pixels outside
    the swab's mask set to ``background`` (an RGB triple) where given; ``zoom``: seen through
    another lens (the image resized by it, K scaled with it; the pose, one camera frame either
    way, reprojected into the scene's pixels),
    ``roi``: with the swab's box as the detection."""
    import cv2

    worst = []
    for item in ds:
        img, K = item["image"], item["K"]
        if background is not None:
            img = np.where(item["mask"][..., None], img, np.uint8(background))
        if zoom != 1.0:
            side = round(img.shape[0] * zoom)
            img, K = cv2.resize(img, (side, side)), np.diag([zoom, zoom, 1.0]) @ K
        box = None
        if roi:
            ys, xs = np.nonzero(item["mask"])
            box = np.array([xs.min(), ys.min(), np.ptp(xs) + 1, np.ptp(ys) + 1]) * zoom
        try:
            pose = est.estimate(img, K, roi=box)
        except ValueError:
            worst.append(np.inf)
            continue
        errs = scene_errors(pose, item, ds.mesh.vertices, ds.keypoints_3d)
        worst.append(errs["reprojected_keypoint_px_max"])
    return np.asarray(worst)


def test_held_out_scenes(est):
    worst = _worst_errors(est, SwabDataset(24, seed=909_090))
    assert np.mean(worst < 5.0) >= 0.9, worst
    assert np.median(worst) < 2.0, worst


def test_another_focal_length_is_rescaled_to_the_training_one(est):
    """A native-scale network sees the object at the size it was trained at, whatever the lens:
    the image seen through a 0.8x or 1.4x focal length is resized back (``rescale``, the
    default). As is, the swab model then gets 33 % / 50 % of these scenes within 5 px (median
    6.4 and 5.1 px); rescaled 92 % / 100 % (1.9, 1.8 px), as at its own focal length."""
    ds = SwabDataset(12, seed=919_191)
    as_is = PoseEstimator.pretrained("swab", rescale=False)
    for zoom in (0.8, 1.4):
        ours, theirs = _worst_errors(est, ds, zoom=zoom), _worst_errors(as_is, ds, zoom=zoom)
        assert np.mean(ours < 5.0) >= 0.8 and np.median(ours) < 2.5, (zoom, ours)
        assert np.median(theirs) > np.median(ours) + 1.0, (zoom, theirs, ours)
    boxed = _worst_errors(est, ds, zoom=1.4, roi=True)  # a window around a detection
    assert np.mean(boxed < 5.0) >= 0.8 and np.median(boxed) < 2.5, boxed
    with pytest.raises(TypeError, match="rescale"):
        PoseEstimator.pretrained("swab", rescale="yes")


def test_a_rescaled_lens_is_not_called_unlike_training():
    """Through a 1.6x lens (the image and K scaled with it) the network sees, with ``rescale``,
    the view at the training focal length and size: no warning. Without it the view is unlike
    the training views on both counts, and it says so."""
    import cv2

    from kdfvote.pipeline import UnlikeTrainingWarning

    item = SwabDataset(1, seed=929_292)[0]
    img = cv2.resize(item["image"], (410, 410))
    K = np.diag([1.6, 1.6, 1.0]) @ item["K"]
    for rescale, want in ((True, []), (False, ["focal length", "410 x 410"])):
        est = PoseEstimator.pretrained("swab", rescale=rescale)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                est.estimate(img, K)
            except ValueError:
                pass  # a refused pose is not what this checks
        said = " ".join(str(w.message) for w in caught if w.category is UnlikeTrainingWarning)
        said = said.split("): its pose")[0]  # the view's reasons, not a pose's depth warning
        assert all(w in said for w in want) and (want or "training views" not in said), said


def test_keypoints_moved_onto_the_mask_axis_cut_the_error(est):
    """The vote lands a keypoint on the swab's axis on one of two mirror images either side of
    it; the axis pose moves the keypoints onto the mask's symmetry axis first (the default).
    On held-out scenes that cuts the 2D projection error by 40-55 % (1.31 against 2.28 px
    median on these, 0.93 against 2.02 px on 100 others)."""
    unfolded = PoseEstimator.pretrained("swab", onto_axis=False)
    ds = SwabDataset(12, seed=909_090)
    errs = {"folded": [], "unfolded": []}
    for item in ds:
        for name, e in (("folded", est), ("unfolded", unfolded)):
            pose = e.estimate(item["image"], item["K"])
            errs[name].append(scene_errors(pose, item, ds.mesh.vertices, ds.keypoints_3d))
    proj = {k: np.array([e["proj_px"] for e in v]) for k, v in errs.items()}
    assert np.median(proj["folded"]) < 0.65 * np.median(proj["unfolded"]), proj
    assert np.mean(proj["folded"] < 2.0) >= 0.75 > np.mean(proj["unfolded"] < 2.0), proj
    # the keypoints the pose reports are the ones it used: on the axis, near the truth
    kp = np.array([e["keypoint_px_median"] for e in errs["folded"]])
    assert np.median(kp) < 2.0 < np.median([e["keypoint_px_median"] for e in errs["unfolded"]])


def test_it_has_not_learned_the_black(est):
    """Issue 18: the resnet18 model that shipped before had learned the toy's black background
    (0 % of held-out scenes within 5 px over mid-grey). This one was trained over flat colours,
    procedural clutter and photographs; over grey and a saturated colour it poses held-out scenes
    as well as over black (on these 12: 100 %, 1.99 and 1.28 px; black 92 %, 1.98 px)."""
    ds = SwabDataset(12, seed=919_191)
    for name, back in (("grey", (128, 128, 128)), ("colour", (200, 40, 160))):
        w = _worst_errors(est, ds, back)
        assert np.mean(w < 5.0) >= 0.9 and np.median(w) < 2.0, (name, w)


def test_the_direction_twin_has_the_same_recipe(est):
    """``swab-direction`` (Table I's direction column) is the swab model's network with direction
    fields, from the same command and steps."""
    twin = PoseEstimator.pretrained("swab-direction")
    assert twin.field == "direction" and twin.solver == "axis"
    a, b = est.model.checkpoint_meta, twin.model.checkpoint_meta
    assert a["trained"]["steps"] == b["trained"]["steps"] == 8100
    keep = ("backbone", "batch_size", "lr", "input_size", "crop", "backgrounds", "seed")
    assert {k: a["config"][k] for k in keep} == {k: b["config"][k] for k in keep}
    ds = SwabDataset(1, seed=31_337)
    item = ds[0]
    pose = twin.estimate(item["image"], item["K"])
    errs = scene_errors(pose, item, ds.mesh.vertices, ds.keypoints_3d)
    assert errs["proj_px"] < 5.0, errs


def test_demo_writes_pictures(tmp_path, capsys):
    res = run_swab_demo(2, seed=123_457, out=tmp_path, progress=False)
    assert len(res["pictures"]) == 2
    import cv2

    pic = cv2.imread(res["pictures"][0])
    assert pic is not None and pic.shape[1] > 4 * pic.shape[0]  # five panels side by side
    assert " mean " in res["report"] and "wrote 2 pictures" in res["report"]
    assert len(res["scenes"]) == 2
    assert capsys.readouterr().out == ""  # library code prints nothing; `kdfvote demo` prints it


def test_float32_by_default_bf16_on_request(est, monkeypatch):
    item = SwabDataset(1, seed=55_555)[0]
    seen = []
    predict = est.model.predict_fields

    def spy(images, r=None, *, bf16=None):
        seen.append(bf16)
        return predict(images, r=r, bf16=bf16)

    monkeypatch.setattr(est.model, "predict_fields", spy)
    a = PoseEstimator(est.model, runtime="torch").estimate(item["image"], item["K"])
    assert seen == [False]  # the pipeline default: float32 (the vote amplifies bf16's noise)
    b = PoseEstimator(est.model, bf16=True).estimate(item["image"], item["K"])
    assert seen == [False, True]
    assert np.isfinite(a.t).all() and np.isfinite(b.t).all()


def test_onnxruntime_by_default_same_pose_as_torch(est):
    """The default CPU runtime (onnxruntime, float32) keeps the torch pipeline's accuracy: t
    within 1e-2 mm and voted keypoints within 0.1 px (issue 12), on held-out scenes."""
    require("onnxruntime")
    torch_est = PoseEstimator(est.model, runtime="torch")
    assert est.runtime == "auto" and est.model is torch_est.model
    for item in SwabDataset(3, seed=777_001):
        a = est.estimate(item["image"], item["K"])
        b = torch_est.estimate(item["image"], item["K"])
        np.testing.assert_allclose(a.t, b.t, atol=1e-2)
        np.testing.assert_allclose(a.keypoints_2d, b.keypoints_2d, atol=0.1)
    assert type(est.network).__name__ == "OnnxKDFNet"
    assert torch_est.network is est.model


def test_runtime_is_checked(est):
    with pytest.raises(ValueError, match="runtime"):
        PoseEstimator(est.model, runtime="tensorrt")


def test_the_shipped_onnx_file_gives_the_torch_keypoints(est):
    """Issue 20: each shipped model has a torch-free form, ``<name>.onnx`` beside its ``.pt``,
    whose keypoints are the torch path's within 0.1 px (3e-4 px measured on 40 scenes)."""
    require("onnxruntime")
    from kdfvote.export import OnnxKDFNet

    onnx_est = PoseEstimator.pretrained("swab", runtime="onnxruntime")
    assert isinstance(onnx_est.model, OnnxKDFNet)  # no torch network behind it
    assert onnx_est.vote_kwargs == est.vote_kwargs  # the tuned vote settings travel along
    assert Path(pretrained_path("swab", "onnx")).stat().st_size < 10e6
    torch_est = PoseEstimator(est.model, runtime="torch")
    for item in SwabDataset(4, seed=606_060):
        a = torch_est.estimate(item["image"], item["K"])
        b = onnx_est.estimate(item["image"], item["K"])
        np.testing.assert_allclose(b.keypoints_2d, a.keypoints_2d, atol=0.1)
        np.testing.assert_allclose(b.t, a.t, atol=0.1)
    # "auto" with torch installed: the torch model, run through the shipped file (no export)
    assert est._onnx_file == pretrained_path("swab", "onnx")
    assert PoseEstimator.from_checkpoint(pretrained_path("swab", "onnx")).field == "distance"


NO_POSE = "no object pixel|keypoints were found|behind the camera"  # the estimate's refusals
FAR = "pose: the object is at z"  # the depth warning


def _outcome(est, image, K) -> tuple[str, object, list[str]]:
    """("refused", error, warnings) or ("pose", Pose, warnings): an estimate with every warning
    it gave, however often said before."""
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        try:
            got: tuple[str, object] = ("pose", est.estimate(image, K))
        except ValueError as e:
            assert re.search(NO_POSE, str(e)), e
            got = ("refused", e)
    return (*got, [str(w.message) for w in said])


def test_confidence_separates_good_poses_from_bad_inputs(est):
    """Pose.confidence is high on held-out scenes; images without the object give no silent pose
    (nearly: 2 of 40 noise images here).

    A blank image has no object pixel at all. Uniform noise: the Lite0 model, trained over
    clutter, finds a small swab-like blob in it and votes it consistently (confidence 0.5-1.0).
    The axis fit then mostly puts the stick half behind the lens, or too few keypoints have
    support, which is refused (34 of these 40); or it points the stick at the camera from
    70-120 mm, far from the 300 mm of every training scene, which warns (4; as do 7 % of
    held-out scenes, seen nearly end-on, whose depth the axis fit leaves poorly fixed). Two
    get a pose at a plausible depth (287 and 404 mm, confidence 0.77 and 0.68)."""
    from kdfvote.pipeline import DEPTH_FACTOR

    with pytest.raises(ValueError, match="no object pixel"):
        est.estimate(np.full((256, 256, 3), 128, np.uint8), SwabDataset(1).K)
    rng = np.random.default_rng(17)
    seen = {"refused": 0, "warned": 0, "silent": 0}
    for _ in range(40):
        noise = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
        kind, _, said = _outcome(est, noise, SwabDataset(1).K)
        seen["warned" if any(FAR in m for m in said) else kind.replace("pose", "silent")] += 1
    assert seen["refused"] >= 30 and seen["warned"] >= 1 and seen["silent"] <= 3, seen
    warned = 0
    for it in SwabDataset(12, seed=707):  # held-out scenes: a depth warning only when far off
        kind, pose, said = _outcome(est, it["image"], it["K"])
        assert kind == "pose" and pose.confidence > 0.5, pose
        far = not 300 / DEPTH_FACTOR <= pose.t[2] <= 300 * DEPTH_FACTOR
        assert any(FAR in m for m in said) == far, (pose.t, said)
        warned += far
    assert warned <= 2


def test_an_image_unlike_the_training_views_warns(est):
    """Issue 20: a 768 x 256 strip given to the 256^2 swab model silently returned t = 2.3 m.
    Now the view warns, once per size and camera, and the estimate is refused (the fit puts the
    stick behind the camera) or doubtful: a confidence under 0.5 or a depth far from training."""
    import cv2

    item = SwabDataset(1, seed=808)[0]
    strip = cv2.resize(item["image"], (768, 256))
    K = item["K"].copy()
    K[0, 2] = 383.5
    fresh = PoseEstimator(est.model, runtime="torch")
    for first in (True, False):
        kind, pose, said = _outcome(fresh, strip, K)
        assert any("768 x 256" in m for m in said) == first, said  # said once
        assert kind == "refused" or pose.confidence < 0.5 or any(FAR in m for m in said)
    kind, _, said = _outcome(fresh, item["image"], item["K"])
    assert kind == "pose" and not any("unlike" in m for m in said), said  # the training views
    K_far = item["K"].copy()
    K_far[0, 0] = K_far[1, 1] = 2000.0
    assert any("focal length" in m for m in _outcome(fresh, item["image"], K_far)[2])


def test_no_progress_bar_text_among_the_report_lines(tmp_path, capsys):
    """Issue 20: the tqdm bar and the report landed on one line. Where stderr is not a terminal
    (here, captured) no bar is drawn, and the report is whole lines on stdout."""
    from kdfvote.cli import main

    assert main(["demo", "--n", "1", "--out", str(tmp_path / "d")]) == 0
    out, err = capsys.readouterr()
    assert "\r" not in err and "demo:" not in err and "it/s" not in err, err
    lines = out.splitlines()
    assert lines[0].startswith("1 held-out swab scenes") and lines[-1].startswith(
        "wrote 1 pictures"
    )


NO_TORCH = """
import sys
from importlib.abc import MetaPathFinder

class Block(MetaPathFinder):  # as if torch (and the onnx exporter) were not installed
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("torch", "torchvision", "onnx"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, Block())
import kdfvote.checkpoint, kdfvote.export, kdfvote.weights, kdfvote.cli.predict
from kdfvote.data.toy import SwabDataset
from kdfvote.pipeline import PoseEstimator
from kdfvote.weights import pretrained_path

item = SwabDataset(1, seed=4321)[0]
for est in (PoseEstimator.pretrained("swab"),
            PoseEstimator.from_checkpoint(pretrained_path("swab", "onnx"))):
    pose = est.estimate(item["image"], item["K"])
    assert type(est.network).__name__ == "OnnxKDFNet" and pose.confidence > 0.5
try:
    PoseEstimator.from_checkpoint(pretrained_path("swab"))
except ImportError as e:
    assert "torch is not installed" in str(e) and "--onnx" in str(e), e
else:
    raise AssertionError("a .pt loaded without torch")
assert not any(m.partition(".")[0] == "torch" for m in sys.modules), "torch was imported"
print("ok")
"""


def test_the_shipped_model_runs_without_torch():
    """Issue 20: the [onnx] path imports torch nowhere (pipeline, export, weights, checkpoint,
    the CLI); ``tests/test_wheel.py`` does the same from a fresh venv without torch."""
    import subprocess
    import sys

    require("onnxruntime")
    r = subprocess.run(
        [sys.executable, "-c", NO_TORCH], capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]
