"""The kdfvote command: every subcommand runs end to end on tiny settings."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from kdfvote.cli import main

from conftest import require, require_data

torch = require("torch")


def test_demo_fields_only(capsys):
    assert main(["demo", "--fields-only", "--size", "64", "--keypoints", "3"]) == 0
    out = capsys.readouterr().out
    assert "median error" in out


def test_bench_quick(capsys):
    assert main(["bench", "--keypoints", "2", "--triplets", "8"]) == 0
    assert "NumPy reference" in capsys.readouterr().out


def test_unknown_command_exits(capsys):
    assert main(["nope"]) == 2  # a usage error: one line, status 2
    assert capsys.readouterr().err.startswith("kdfvote: error:")


@pytest.fixture(scope="module")
def lmo_checkpoint(tmp_path_factory):
    """A two-step 'training' on synthetic renders of LM-O's ape: a real checkpoint, untrained."""
    root = require_data("lmo")
    out = tmp_path_factory.mktemp("run")
    argv = [
        "train",
        "--dataset",
        "bop",
        "--data-root",
        str(root),
        "--obj-id",
        "1",
        "--n",
        "4",
        "--input-size",
        "64",
        "--batch-size",
        "2",
        "--steps",
        "2",
        "--workers",
        "0",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(argv) == 0
    ckpt = out / "checkpoint.pt"
    assert ckpt.exists() and (out / "metrics.jsonl").exists()
    return ckpt


def test_eval_writes_the_report(lmo_checkpoint, tmp_path, capsys):
    root = require_data("lmo")
    stem = tmp_path / "eval" / "lmo"
    argv = ["eval", f"1={lmo_checkpoint}", "--bop", str(root), "--limit", "2", "--out", str(stem)]
    assert main(argv) == 0
    rep = json.loads(stem.with_suffix(".json").read_text())
    recs = json.loads(stem.with_suffix(".records.json").read_text())
    assert len(recs) == 2 and all(r["obj_id"] == 1 for r in recs)
    assert "ape" in stem.with_suffix(".md").read_text()
    # An untrained network: its accuracy is not the point; the report must count its records.
    (row,) = rep["rows"]
    assert (row["obj_id"], row["name"], row["n"]) == (1, "ape", 2)
    for m in ("add_s", "proj"):
        correct = sum(bool(r[m]) for r in recs)
        assert (row[f"{m}_correct"], row[f"{m}_n"], row[m]) == (correct, 2, 50.0 * correct)
        assert rep["average"][m] == row[m]
    assert rep["average"]["n"] == 2 and "network fields" in rep["title"]
    assert "ape" in capsys.readouterr().out


def test_predict_writes_poses(lmo_checkpoint, tmp_path, monkeypatch):
    from kdfvote.model import Prediction
    from kdfvote.pipeline import PoseEstimator

    root = require_data("lmo")
    img = sorted((root / "test" / "000002" / "rgb").glob("*.png"))[0]
    gt = json.loads((root / "test" / "000002" / "scene_gt.json").read_text())
    (inst,) = [g for g in gt[str(int(img.stem))] if g["obj_id"] == 1]
    R_gt = np.reshape(inst["cam_R_m2c"], (3, 3))
    t_gt = np.asarray(inst["cam_t_m2c"], float)

    def gt_fields(self, image, K, *, roi=None):
        # The untrained network's fields replaced by the exact ones of the annotated pose, in
        # the view the estimator prepared: the vote, PnP and the writing run for real.
        item = self._prepare(image, K, roi)
        h, w = item["image"].shape[:2]
        cam = item["K"] @ (self.keypoints_3d @ R_gt.T + t_gt).T
        kp = (cam[:2] / cam[2]).T
        ys, xs = np.mgrid[0:h, 0:w]
        dist = np.hypot(xs[None] - kp[:, :1, None], ys[None] - kp[:, 1:, None])
        mask = np.ones((1, h, w), np.float32)
        return Prediction(dist[None].astype(np.float32), mask, None), item

    monkeypatch.setattr(PoseEstimator, "predict", gt_fields)
    out = tmp_path / "pred"
    k = "572.4114,573.57043,325.2611,242.04899"
    # the untrained network would find nothing by itself: the annotated box, as a detector's
    info = json.loads((root / "test" / "000002" / "scene_gt_info.json").read_text())
    box = info[str(int(img.stem))][gt[str(int(img.stem))].index(inst)]["bbox_visib"]
    roi = ",".join(str(v) for v in box)
    argv = ["predict", str(lmo_checkpoint), str(img), "--K", k, "--roi", roi, "--out", str(out)]
    assert main(argv) == 0
    poses = json.loads((out / "poses.json").read_text())
    assert set(poses) == {str(img)}
    entry = poses[str(img)]
    assert "error" not in entry and entry["solver"] == "pnp"
    np.testing.assert_allclose(entry["R"], R_gt, atol=1e-3)
    np.testing.assert_allclose(entry["t"], t_gt, atol=0.5)  # mm
    assert entry["roi"] == box and entry["time"] > 0 and 0 < entry["confidence"] <= 1
    assert cv2.imread(str(out / f"{img.stem}_pose.png")) is not None


def test_predict_checks_every_input_first_and_writes_nothing(lmo_checkpoint, tmp_path, capfd):
    """Issue 20: a missing image used to print OpenCV's warnings, then the error, and still
    write poses.json. Now every input is checked before the model loads: one line, nothing
    written, no OpenCV log lines."""
    root = require_data("lmo")
    img = _lmo_image(root)
    not_image = tmp_path / "notes.png"
    not_image.write_text("not a picture")
    out = tmp_path / "pred"
    k = "572.4114,573.57043,325.2611,242.04899"
    for bad in (tmp_path / "missing.png", not_image):
        argv = ["predict", str(lmo_checkpoint), str(img), str(bad), "--K", k, "--out", str(out)]
        assert main(argv) == 2  # a usage error
        err = capfd.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("kdfvote: error:"), err
        assert str(bad) in err[0] and "1 of 2 images cannot be read" in err[0]
        assert "imread" not in err[0] and not out.exists()
    argv = ["predict", str(tmp_path / "nope.pt"), str(img), "--K", k, "--out", str(out)]
    assert main(argv) == 2 and "no such file" in capfd.readouterr().err
    assert main(["predict", str(lmo_checkpoint), "--K", k]) == 2  # no input at all
    assert "give image files" in capfd.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.png"]


def _lmo_image(root, k=0):
    return sorted((root / "test" / "000002" / "rgb").glob("*.png"))[k]


def _lmo_box(root, img, obj_id: int) -> list[float]:
    """The ``bbox_visib`` of ``obj_id`` in an LM-O frame of scene 2."""
    gt = json.loads((root / "test" / "000002" / "scene_gt.json").read_text())[str(int(img.stem))]
    info = json.loads((root / "test" / "000002" / "scene_gt_info.json").read_text())
    return info[str(int(img.stem))][[g["obj_id"] for g in gt].index(obj_id)]["bbox_visib"]


def test_predict_shipped_lmo_finds_the_object(tmp_path, capsys):
    """The shipped eight-object model: --obj-id says which object to pose; without a box it
    scans the image, and poses.json says which box it found."""
    root = require_data("lmo")
    img = _lmo_image(root)  # frame 3: the duck (obj 9) in plain view
    k = "572.4114,573.57043,325.2611,242.04899"
    out = tmp_path / "pred"
    assert main(["predict", "lmo", str(img), "--K", k, "--out", str(out)]) == 2
    assert "--obj-id" in capsys.readouterr().err and not out.exists()
    assert main(["predict", "lmo", str(img), "--K", k, "--obj-id", "9", "--out", str(out)]) == 0
    entry = json.loads((out / "poses.json").read_text())[str(img)]
    (x, y, w, h), (bx, by, bw, bh) = entry["found"]["box"], _lmo_box(root, img, 9)
    ix = max(0.0, min(x + w, bx + bw) - max(x, bx))
    iy = max(0.0, min(y + h, by + bh) - max(y, by))
    assert ix * iy / (w * h + bw * bh - ix * iy) > 0.5
    assert entry["roi"] is None and 0.5 < entry["found"]["score"] <= 1


def test_predict_a_file_of_several_objects_needs_obj_id(tmp_path, capsys):
    """A model file (not a shipped name) of several objects: --obj-id picks the one to pose, as
    for the shipped name; without one, or with an id it does not pose, a usage error naming
    --obj-id and its objects, and nothing written."""
    import shutil

    from kdfvote.weights import pretrained_path

    root = require_data("lmo")
    img = _lmo_image(root)
    mine = tmp_path / "eight.onnx"  # a user's own eight-object export
    shutil.copyfile(pretrained_path("lmo", "onnx"), mine)
    k = "572.4114,573.57043,325.2611,242.04899"
    out = tmp_path / "pred"
    for extra in ([], ["--obj-id", "3"]):
        assert main(["predict", str(mine), str(img), "--K", k, "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert "--obj-id" in err and "[1, 5, 6, 8, 9, 10, 11, 12]" in err and not out.exists()
    argv = ["predict", str(mine), str(img), "--K", k, "--out", str(out), "--obj-id", "9"]
    box = _lmo_box(root, img, 9)
    assert main([*argv, "--roi", ",".join(map(str, box))]) == 0
    entry = json.loads((out / "poses.json").read_text())[str(img)]
    assert entry["roi"] == [float(v) for v in box] and "found" not in entry
    assert np.all(np.isfinite(entry["t"]))


def test_predict_roi_and_csv(lmo_checkpoint, tmp_path, capsys):
    from kdfvote.evaluation.bop_files import check_bop_csv, read_bop_csv

    root = require_data("lmo")
    img = _lmo_image(root)
    out, csv = tmp_path / "pred", tmp_path / "pred.csv"
    k = "572.4114,573.57043,325.2611,242.04899"
    argv = [
        "predict",
        str(lmo_checkpoint),
        str(img),
        "--K",
        k,
        "--out",
        str(out),
        "--roi",
        "200,100,80,90",
        "--csv",
        str(csv),
    ]
    assert main(argv) == 0
    (entry,) = json.loads((out / "poses.json").read_text()).values()
    assert entry["roi"] == [200.0, 100.0, 80.0, 90.0]
    assert check_bop_csv(csv) == (True, "OK")
    rows = read_bop_csv(csv)
    assert len(rows) == (0 if "error" in entry else 1)
    for r in rows:  # ids from the BOP path and the checkpoint's object (obj_000001)
        assert (r["scene_id"], r["im_id"], r["obj_id"]) == (2, int(img.stem), 1)
        np.testing.assert_allclose(r["t"], entry["t"])
    capsys.readouterr()
    assert main(["predict", str(lmo_checkpoint), str(img), "--K", k, "--roi", "1,2,3"]) != 0
    assert "--roi" in capsys.readouterr().err


def test_predict_detections(lmo_checkpoint, tmp_path):
    root = require_data("lmo")
    a, b = _lmo_image(root, 0), _lmo_image(root, 1)
    dets = tmp_path / "dets.json"
    dets.write_text(
        json.dumps(
            [
                {
                    "scene_id": 2,
                    "image_id": int(a.stem),
                    "category_id": 1,
                    "bbox": [300, 200, 50, 60],
                    "score": 0.3,
                    "time": 0.2,
                },
                {
                    "scene_id": 2,
                    "image_id": int(a.stem),
                    "category_id": 1,
                    "bbox": [310, 210, 40, 50],
                    "score": 0.9,
                    "time": 0.2,
                },
                {
                    "scene_id": 2,
                    "image_id": int(b.stem),
                    "category_id": 5,
                    "bbox": [0, 0, 9, 9],
                    "score": 0.9,
                    "time": 0.2,
                },
            ]
        )
    )
    out = tmp_path / "pred"
    argv = [
        "predict",
        str(lmo_checkpoint),
        str(a),
        str(b),
        "--K",
        "572.4114,573.57043,325.2611,242.04899",
        "--out",
        str(out),
        "--detections",
        str(dets),
    ]
    assert main(argv) == 0
    poses = json.loads((out / "poses.json").read_text())
    assert poses[str(a)]["roi"] == [310.0, 210.0, 40.0, 50.0]  # the best-scoring detection
    assert "no detection" in poses[str(b)]["error"]  # only another object was detected there
    if "error" not in poses[str(a)]:
        assert poses[str(a)]["time"] >= 0.2  # the detector's time is in the image's


def test_eval_model_fields_with_detections_and_workers(lmo_checkpoint, tmp_path):
    from kdfvote.evaluation.bop_files import check_bop_csv

    root = require_data("lmo")
    ims = [int(_lmo_image(root, k).stem) for k in range(2)]
    dets = tmp_path / "dets.json"
    dets.write_text(
        json.dumps(
            [
                {
                    "scene_id": 2,
                    "image_id": ims[0],
                    "category_id": 1,
                    "bbox": [300, 200, 50, 60],
                    "score": 0.9,
                    "time": 0.1,
                }
            ]
        )
    )
    stem = tmp_path / "ev"
    argv = [
        "eval",
        f"1={lmo_checkpoint}",
        "--bop",
        str(root),
        "--limit",
        "2",
        "--out",
        str(stem),
        "--detections",
        str(dets),
        "--workers",
        "1",
        "--csv",
        str(tmp_path / "r.csv"),
        "--json",
        str(tmp_path / "s.json"),
        "--no-progress",
    ]
    assert main(argv) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["settings"]["boxes"] == "detections" and s["objects"]["1"]["n"] == 2
    recs = json.loads((tmp_path / "ev.records.json").read_text())
    assert len(recs) == 2 and "no detection" in recs[1]["error"]  # the 2nd image has none
    assert "detections dets.json" in stem.with_suffix(".md").read_text()
    assert check_bop_csv(tmp_path / "r.csv")[0]


# --------------------------------------------- predict's errors (from test_hardening.py)
class FakeEstimator:
    keypoints_3d = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])

    def estimate(self, image, K, roi=None):
        from kdfvote.pipeline import Pose

        return Pose(
            np.eye(3), np.array([0, 0, 500.0]), np.zeros((4, 2)), np.ones(4), None, np.ones(4, bool)
        )


class TestPredictErrors:
    """Every input is checked before any work (issue 20): a usage error is one line, exit
    status 2, and nothing is written."""

    def _err(self, capsys) -> list[str]:
        return capsys.readouterr().err.strip().splitlines()

    def _image(self, tmp_path) -> str:
        cv2 = require("cv2")
        path = tmp_path / "x.png"
        cv2.imwrite(str(path), np.zeros((48, 64, 3), np.uint8))
        return str(path)

    def test_missing_checkpoint_is_one_line(self, tmp_path, capsys):
        img = self._image(tmp_path)
        out = tmp_path / "o"
        rc = main(
            ["predict", str(tmp_path / "none.pt"), img, "--K", "500,500,32,24", "--out", str(out)]
        )
        err = self._err(capsys)
        assert rc == 2 and len(err) == 1 and err[0].startswith("kdfvote: error:")
        assert "none.pt" in err[0] and "Traceback" not in err[0]
        assert not out.exists()

    def test_corrupt_checkpoint(self, tmp_path, capsys):
        require("torch")
        img = self._image(tmp_path)
        (tmp_path / "bad.pt").write_bytes(b"\x00" * 100)
        out = tmp_path / "o"
        rc = main(
            ["predict", str(tmp_path / "bad.pt"), img, "--K", "500,500,32,24", "--out", str(out)]
        )
        err = self._err(capsys)
        assert rc != 0 and "bad.pt" in err[-1] and "readable" in err[-1]
        assert not (out / "poses.json").exists()

    @pytest.mark.parametrize("k", ["{not json", "1,2,3", '{"cam_K": [1, 2]}', "0,500,320,240"])
    def test_bad_K_is_a_usage_error(self, tmp_path, capsys, k):
        img = self._image(tmp_path)
        if k.startswith("{"):
            (tmp_path / "k.json").write_text(k)
            k = str(tmp_path / "k.json")
        assert main(["predict", "swab", img, "--K", k, "--out", str(tmp_path / "o")]) == 2
        err = self._err(capsys)
        assert len(err) == 1 and err[0].startswith("kdfvote: error: --K")
        assert not (tmp_path / "o").exists()

    def test_a_bad_image_among_good_ones_writes_nothing(self, tmp_path, capsys):
        good = self._image(tmp_path)
        (tmp_path / "bad.png").write_bytes(b"not a png")
        out = tmp_path / "o"
        argv = ["predict", "swab", good, str(tmp_path / "bad.png"), str(tmp_path / "missing.png")]
        rc = main([*argv, "--K", "500,500,32,24", "--out", str(out)])
        err = self._err(capsys)
        assert rc == 2 and len(err) == 1 and "bad.png" in err[0]
        assert not (out / "poses.json").exists()


def test_predict_mesh_fits_the_depth(tmp_path):
    """``--mesh --silhouette-fit depth``: the outline drawn and the depth fitted to the
    silhouette (the pose says how well it matched); the rotation is the keypoint pose's."""
    root = require_data("lmo")
    img = _lmo_image(root)
    k = "572.4114,573.57043,325.2611,242.04899"
    roi = ",".join(map(str, _lmo_box(root, img, 9)))
    entries = {}
    mesh = ["--mesh", str(root / "models/obj_000009.ply"), "--silhouette-fit", "depth"]
    for name, extra in (("plain", []), ("mesh", mesh)):
        out = tmp_path / name
        argv = ["predict", "lmo", str(img), "--K", k, "--obj-id", "9", "--roi", roi]
        assert main([*argv, "--out", str(out), *extra]) == 0
        entries[name] = json.loads((out / "poses.json").read_text())[str(img)]
    assert entries["plain"]["silhouette_iou"] is None
    assert 0.3 < entries["mesh"]["silhouette_iou"] <= 1.0
    np.testing.assert_allclose(entries["mesh"]["R"], entries["plain"]["R"])
    t, u = np.asarray(entries["mesh"]["t"]), np.asarray(entries["plain"]["t"])
    np.testing.assert_allclose(t / t[2], u / u[2], atol=1e-9)


def test_predict_views_average_shifted_crops(tmp_path, capsys):
    """``--views N``: each pose from N crops of the box (another pose than one crop's); a count
    the estimator refuses is a usage error naming the flag, and nothing is written."""
    root = require_data("lmo")
    img = _lmo_image(root)
    k = "572.4114,573.57043,325.2611,242.04899"
    roi = ",".join(map(str, _lmo_box(root, img, 9)))
    argv = ["predict", "lmo", str(img), "--K", k, "--obj-id", "9", "--roi", roi]
    poses = {}
    for views in ("1", "5"):
        out = tmp_path / views
        assert main([*argv, "--views", views, "--out", str(out)]) == 0
        poses[views] = json.loads((out / "poses.json").read_text())[str(img)]
    assert not np.allclose(poses["1"]["keypoints_2d"], poses["5"]["keypoints_2d"])
    assert main([*argv, "--views", "10", "--out", str(tmp_path / "bad")]) == 2
    assert "--views" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_predict_silhouette_fit_needs_a_mesh(tmp_path, capsys):
    """``--silhouette-fit pose`` with ``--mesh`` fits the whole pose (another rotation than the
    depth fit's, a silhouette as good), as ``--mesh`` alone does with the shipped lmo model
    (its weights store the fit); without a mesh it is a usage error naming both flags, and
    nothing is written."""
    root = require_data("lmo")
    img = _lmo_image(root)
    k = "572.4114,573.57043,325.2611,242.04899"
    roi = ",".join(map(str, _lmo_box(root, img, 9)))
    mesh = ["--mesh", str(root / "models/obj_000009.ply")]
    argv = ["predict", "lmo", str(img), "--K", k, "--obj-id", "9", "--roi", roi, "--views", "1"]
    poses = {}
    for fit in ("depth", "pose", None):
        out = tmp_path / str(fit)
        flags = [] if fit is None else ["--silhouette-fit", fit]
        assert main([*argv, *mesh, *flags, "--out", str(out)]) == 0
        poses[fit] = json.loads((out / "poses.json").read_text())[str(img)]
    assert not np.allclose(poses["depth"]["R"], poses["pose"]["R"])
    assert poses[None]["R"] == poses["pose"]["R"] and poses[None]["t"] == poses["pose"]["t"]
    assert poses["pose"]["silhouette_iou"] >= poses["depth"]["silhouette_iou"]
    assert main([*argv, "--silhouette-fit", "pose", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "--silhouette-fit" in err and "--mesh" in err and not (tmp_path / "bad").exists()
