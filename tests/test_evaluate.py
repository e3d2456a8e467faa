"""kdfvote.evaluation.run on the real LM-O sample: stand-in estimators of known quality,
ground-truth fields through the whole chain, BOP results CSV by bop_toolkit's rules, detections,
sharding."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from conftest import REPO, require, require_data

require("cv2")
require("scipy")
require("trimesh")
require("tqdm")

from kdfvote.data.bop import BOPDataset  # noqa: E402
from kdfvote.evaluation.bop_files import (  # noqa: E402
    BOP_CSV_HEADER,
    check_bop_csv,
    load_detections,
    merge_bop_csv,
    read_bop_csv,
    write_bop_csv,
)
from kdfvote.evaluation.report import build_report  # noqa: E402
from kdfvote.evaluation.run import evaluate, summarize  # noqa: E402
from kdfvote.pipeline import Pose  # noqa: E402


class _Oracle:
    """Returns the annotated pose, perturbed by ``shift`` mm along x."""

    def __init__(self, ds, shift=0.0):
        self.ds, self.shift = ds, shift
        self.poses = {}

    def estimate(self, image, K, *, roi=None):
        R, t = self.poses[tuple(np.round(roi, 3))]
        return Pose(R, t + [self.shift, 0, 0], np.zeros((9, 2)), np.ones(9), None, np.ones(9, bool))


class _Failing:
    def estimate(self, image, K, *, roi=None):
        raise ValueError("image: the network found no object pixel (empty mask)")


class _ByImage:
    """The GT pose of the first ``n`` items' objects, found by the image's pixels; notes the
    rois it is given."""

    def __init__(self, ds, n):
        self.rois, self.gt = [], []
        for i in range(n):
            it = ds[i]
            self.gt.append((it["image"][::40, ::40].copy(), it["R"], it["t"]))

    def estimate(self, image, K, *, roi=None):
        self.rois.append(None if roi is None else tuple(np.asarray(roi, float)))
        _, R, t = next(g for g in self.gt if np.array_equal(g[0], image[::40, ::40]))
        return Pose(R, t, np.zeros((9, 2)), np.full(9, 0.5), None, np.ones(9, bool))


def _prime(oracle, ds, n):
    # Index the GT by the instance's box, which the evaluator passes as the roi.
    for i in range(n):
        it = ds[i]
        roi = it.get("bbox_visib", it["bbox"])
        oracle.poses[tuple(np.round(roi, 3))] = (it["R"], it["t"])


def _bop_toolkit_load(path):
    """bop_toolkit's ``inout.load_bop_results`` + ``check_bop_results``, re-typed from its rules:
    the header line is skipped, every other line has 7 comma-separated fields, R 9 and t 3
    space-separated numbers, and one image has one time (within 1 ms)."""
    results, times = [], {}
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if n == 1 and "scene_id,im_id,obj_id,score,R,t,time" in line:
                continue
            e = line.split(",")
            assert len(e) == 7, f"line {n}: {len(e)} fields"
            res = {
                "scene_id": int(e[0]),
                "im_id": int(e[1]),
                "obj_id": int(e[2]),
                "score": float(e[3]),
                "R": np.array(list(map(float, e[4].split()))).reshape(3, 3),
                "t": np.array(list(map(float, e[5].split()))).reshape(3, 1),
                "time": float(e[6]),
            }
            key = f"{res['scene_id']:06d}_{res['im_id']:06d}"
            assert abs(times.setdefault(key, res["time"]) - res["time"]) <= 0.001
            results.append(res)
    return results


def _row(scene, im, obj, time_s, shift=0.0):
    return {
        "scene_id": scene,
        "im_id": im,
        "obj_id": obj,
        "score": 0.75,
        "R": np.eye(3),
        "t": np.array([1.5 + shift, -2.0, 1000.0]),
        "time": time_s,
    }


class TestBopCsv:
    def test_round_trip_by_bop_toolkit_rules(self, tmp_path):
        rows = [_row(2, 3, 1, 0.25), _row(2, 3, 5, 0.25), _row(2, 17, 1, 0.5)]
        rows[0]["R"] = np.arange(9.0).reshape(3, 3) / 10
        path = write_bop_csv(tmp_path / "r.csv", rows)
        lines = path.read_text().splitlines()
        assert lines[0] == BOP_CSV_HEADER and len(lines) == 4
        assert lines[1].split(",")[4] == "0.0 0.1 0.2 0.3 0.4 0.5 0.6 0.7 0.8"  # row-major
        theirs = _bop_toolkit_load(path)
        ours = read_bop_csv(path)
        assert len(theirs) == len(ours) == 3
        for a, b, r in zip(theirs, ours, rows, strict=True):
            np.testing.assert_array_equal(a["R"], r["R"])
            np.testing.assert_array_equal(b["t"], r["t"])
            assert a["time"] == b["time"] == r["time"] and a["obj_id"] == b["obj_id"]
        assert check_bop_csv(path) == (True, "OK")

    def test_check_rejects_what_bop_toolkit_rejects(self, tmp_path):
        bad_time = tmp_path / "t.csv"
        bad_time.write_text(
            BOP_CSV_HEADER + "\n2,3,1,1.0,1 0 0 0 1 0 0 0 1,0 0 1,0.5\n"
            "2,3,5,1.0,1 0 0 0 1 0 0 0 1,0 0 1,0.7\n"
        )
        ok, msg = check_bop_csv(bad_time)
        assert not ok and "running time" in msg
        six = tmp_path / "six.csv"
        six.write_text(BOP_CSV_HEADER + "\n2,3,1,1.0,1 0 0 0 1 0 0 0 1,0 0 1\n")
        ok, msg = check_bop_csv(six)
        assert not ok and "7 comma-separated" in msg and "line 2" in msg
        short_r = tmp_path / "r.csv"
        short_r.write_text(BOP_CSV_HEADER + "\n2,3,1,1.0,1 0 0 0 1 0 0 0,0 0 1,0.5\n")
        assert not check_bop_csv(short_r)[0]

    def test_write_refuses_two_times_for_one_image_and_writes_nothing(self, tmp_path):
        with pytest.raises(ValueError, match="one time per image"):
            write_bop_csv(tmp_path / "x.csv", [_row(2, 3, 1, 0.1), _row(2, 3, 5, 0.2)])
        bad = _row(2, 3, 1, 0.1)
        bad["t"] = np.array([np.nan, 0, 1])
        with pytest.raises(ValueError, match=r"estimates\[0\]"):
            write_bop_csv(tmp_path / "x.csv", [bad])
        assert list(tmp_path.iterdir()) == []

    def test_merge_shards(self, tmp_path):
        a = write_bop_csv(tmp_path / "a.csv", [_row(2, 17, 1, 0.5), _row(2, 3, 5, 0.25)])
        b = write_bop_csv(tmp_path / "b.csv", [_row(2, 3, 1, 0.25)])
        out = merge_bop_csv([a, b], tmp_path / "all.csv")
        rows = read_bop_csv(out)
        assert [(r["im_id"], r["obj_id"]) for r in rows] == [(3, 1), (3, 5), (17, 1)]
        assert check_bop_csv(out)[0]


class TestDetections:
    def test_best_per_image_and_object_or_all(self, tmp_path):
        dets = [
            {
                "scene_id": 2,
                "image_id": 3,
                "category_id": 1,
                "bbox": [10, 20, 30, 40],
                "score": 0.4,
                "time": 0.1,
            },
            {
                "scene_id": 2,
                "image_id": 3,
                "category_id": 1,
                "bbox": [11, 21, 31, 41],
                "score": 0.9,
                "time": 0.1,
            },
            {
                "scene_id": 2,
                "image_id": 3,
                "category_id": 5,
                "bbox": [0, 0, 5, 5],
                "score": 0.2,
                "time": 0.1,
            },
        ]
        path = tmp_path / "d.json"
        path.write_text(json.dumps(dets))
        best = load_detections(path)
        assert set(best) == {(2, 3, 1), (2, 3, 5)} and len(best[(2, 3, 1)]) == 1
        np.testing.assert_array_equal(best[(2, 3, 1)][0]["bbox"], [11, 21, 31, 41])
        every = load_detections(path, best_only=False)
        assert [d["score"] for d in every[(2, 3, 1)]] == [0.9, 0.4]

    def test_bad_entries_name_themselves(self, tmp_path):
        path = tmp_path / "d.json"
        path.write_text(
            json.dumps(
                [{"scene_id": 2, "image_id": 3, "category_id": 1, "bbox": [1, 2, 3], "score": 1.0}]
            )
        )
        with pytest.raises(ValueError, match="entry 0: bbox"):
            load_detections(path)
        path.write_text(json.dumps({"not": "a list"}))
        with pytest.raises(ValueError, match="JSON list"):
            load_detections(path)


class TestEvaluate:
    def test_perfect_wrong_and_failing_estimators(self):
        root = require_data("lmo")
        ds = BOPDataset(root, obj_ids=[1, 5], masks=False)
        good, far = _Oracle(ds), _Oracle(ds, shift=50.0)
        _prime(good, ds, 4)
        far.poses = good.poses
        right = evaluate({1: good, 5: good}, ds, limit=2, progress=False)
        assert len(right) == 4 and all(r["add_s"] and r["proj"] for r in right)
        assert {r["obj_id"] for r in right} == {1, 5}
        wrong = evaluate({1: far, 5: far}, ds, limit=2, progress=False)
        assert not any(r["add_s"] for r in wrong)  # 50 mm is beyond 10 % of ape's and can's size
        failed = evaluate({1: _Failing()}, ds, limit=1, progress=False)
        assert failed[0]["add_s"] is False and "empty mask" in failed[0]["error"]
        # The report counts a failure as a wrong estimate: ape has 2 right, 2 wrong and 1 failed.
        rep = build_report(right + wrong + failed, objects=[1, 5])
        ape, can = rep["rows"]
        assert (ape["obj_id"], ape["name"], ape["n"]) == (1, "ape", 5)
        assert (ape["add_s_correct"], ape["add_s_n"], ape["add_s"]) == (2, 5, 40.0)
        assert (can["obj_id"], can["n"], can["add_s_correct"], can["add_s"]) == (5, 4, 2, 50.0)
        assert rep["average"]["n"] == 9 and rep["average"]["add_s"] == 45.0

    def test_gt_fields_give_the_gt_pose_on_real_frames(self):
        root = require_data("lmo")
        ds = BOPDataset(root, obj_ids=[1, 8, 10], targets="test_targets_bop19.json")
        rows = []
        recs = evaluate(None, ds, fields="gt", limit=2, progress=False, estimates=rows)
        assert len(recs) == 6 and {r["obj_id"] for r in recs} == {1, 8, 10}
        assert all(r["add_s"] and r["proj"] and "error" not in r for r in recs)
        assert max(r["proj_px"] for r in recs) < 0.5
        assert max(abs(r["depth_error"]) for r in recs) < 0.005
        for r, row in zip(recs, rows, strict=True):  # the estimate's depth over the annotation's
            gt = next(i for i in ds if (i["im_id"], i["obj_id"]) == (r["im_id"], r["obj_id"]))
            assert r["depth_error"] == pytest.approx(row["t"][2] / gt["t"][2] - 1, abs=1e-9)
        assert len(rows) == 6 and all(0 < r["score"] <= 1 for r in rows)
        by_image = {}
        for r in rows:  # one time per image, the sum of its estimates' vote + PnP
            assert by_image.setdefault(r["im_id"], r["time"]) == r["time"] and r["time"] > 0
        noisy = evaluate(
            None, ds, fields="noisy", limit=2, progress=False, noise_sigma=3.0, noise_outliers=0.3
        )
        assert len(noisy) == 6
        assert np.mean([r["proj_px"] for r in noisy]) > np.mean([r["proj_px"] for r in recs])

    def test_shards_partition_the_frames(self):
        root = require_data("lmo")
        ds = BOPDataset(root, obj_ids=[1, 5], masks=False)
        good = _Oracle(ds)
        _prime(good, ds, len(ds))
        est = {1: good, 5: good}
        whole = evaluate(est, ds, limit=3, progress=False)
        parts = [evaluate(est, ds, limit=3, progress=False, rank=r, world_size=2) for r in (0, 1)]
        ims = [{(r["im_id"], r["obj_id"]) for r in p} for p in parts]
        assert not ims[0] & ims[1] and ims[0] | ims[1] == {(r["im_id"], r["obj_id"]) for r in whole}
        with pytest.raises(ValueError, match="rank"):
            evaluate(est, ds, rank=2, world_size=2)

    def test_detections_none_and_missing(self):
        root = require_data("lmo")
        ds = BOPDataset(root, obj_ids=[1], masks=False)
        est = _ByImage(ds, 2)
        items = [ds[i] for i in range(2)]
        dets = {
            (2, items[0]["im_id"], 1): [
                {"bbox": np.array([100.0, 110, 40, 50]), "score": 0.8, "time": 0.05}
            ]
        }
        rows = []
        recs = evaluate(
            {1: est},
            ds,
            limit=2,
            progress=False,
            boxes="detections",
            detections=dets,
            estimates=rows,
        )
        assert est.rois == [(100.0, 110.0, 40.0, 50.0)]  # the detection's box, once
        assert recs[0]["add_s"] and recs[0]["time"] >= 0.05  # detector time is in the image's
        assert recs[1]["add_s"] is False and "no detection" in recs[1]["error"]
        assert len(rows) == 1 and rows[0]["det_score"] == 0.8
        est.rois.clear()
        recs = evaluate({1: est}, ds, limit=2, progress=False, boxes="none")
        assert est.rois == [None, None] and all(r["add_s"] for r in recs)
        with pytest.raises(ValueError, match="detections"):
            evaluate({1: est}, ds, boxes="detections")

    def test_a_missing_image_is_a_record_not_a_lost_run(self):
        from pathlib import Path

        root = require_data("lmo")
        ds = BOPDataset(root, obj_ids=[1], masks=False)
        good = _Oracle(ds)
        _prime(good, ds, 2)
        first = ds.key(0)[1]
        real = ds.image_path
        ds.image_path = lambda s, i: Path("/nonexistent/x.png") if i == first else real(s, i)
        ds._frames.clear()  # priming cached the frame
        recs = evaluate({1: good}, ds, limit=2, progress=False)
        assert len(recs) == 2
        assert recs[0]["add_s"] is False and "image not found" in recs[0]["error"]
        assert recs[1]["add_s"] and "error" not in recs[1]

    def test_bad_settings(self):
        root = require_data("lmo")
        ds = BOPDataset(root, obj_ids=[1], masks=False)
        with pytest.raises(ValueError, match="fields"):
            evaluate(None, ds, fields="oracle")
        with pytest.raises(ValueError, match="estimators"):
            evaluate(None, ds, fields="model")
        with pytest.raises(ValueError, match="boxes"):
            evaluate({1: _Failing()}, ds, boxes="mine")

    def test_summary_schema(self):
        recs = [
            {"obj_id": 1, "add_s": True, "proj": False, "add_s_mm": 5.0, "depth_error": 0.1},
            {"obj_id": 1, "add_s": False, "proj": False, "add_s_mm": None, "error": "x"},
            {"obj_id": 5, "add_s": True, "proj": True, "add_s_mm": 0.0, "depth_error": -0.02},
            {"obj_id": 5, "add_s": True, "proj": True, "add_s_mm": 0.0, "depth_error": 0.04},
            {"obj_id": 5, "add_s": True, "proj": True, "add_s_mm": 0.0, "depth_error": 0.02},
        ]
        s = summarize(recs, settings={"fields": "gt"})
        assert s["objects"]["1"] == {
            "add_s_accuracy": 50.0,
            "proj_accuracy": 0.0,
            "auc": pytest.approx(47.5),
            "depth_error": pytest.approx(10.0),  # the failed record has no pose
            "n": 2,
        }
        assert s["objects"]["5"]["depth_error"] == pytest.approx(2.0)  # the median, signed
        assert s["mean"]["depth_error"] == pytest.approx(6.0)
        assert s["mean"]["add_s_accuracy"] == 75.0 and s["mean"]["n"] == 5
        assert summarize(recs, objects=[1, 9])["objects"]["9"]["depth_error"] is None
        assert s["settings"] == {"fields": "gt"}


def test_cli_gt_fields_csv_json(tmp_path, capsys):
    from kdfvote.cli import main

    root = require_data("lmo")
    argv = [
        "eval",
        "--bop",
        str(root),
        "--targets",
        str(root / "test_targets_bop19.json"),
        "--fields",
        "gt",
        "--obj-ids",
        "1,5",
        "--limit",
        "2",
        "--csv",
        str(tmp_path / "r.csv"),
        "--json",
        str(tmp_path / "s.json"),
        "--out",
        str(tmp_path / "rep"),
        "--no-progress",
    ]
    assert main(argv) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    assert set(s) == {"objects", "mean", "settings"} and set(s["objects"]) == {"1", "5"}
    for v in s["objects"].values():
        assert set(v) == {"add_s_accuracy", "proj_accuracy", "auc", "depth_error", "n"}
        assert v["add_s_accuracy"] == 100.0 and v["n"] == 2 and abs(v["depth_error"]) < 0.5
    assert s["settings"]["fields"] == "gt"
    assert check_bop_csv(tmp_path / "r.csv") == (True, "OK")
    assert len(_bop_toolkit_load(tmp_path / "r.csv")) == 4
    md = (tmp_path / "rep.md").read_text()
    assert "ground-truth fields" in md and "boxes" in md
    assert "ape" in capsys.readouterr().out
    capsys.readouterr()
    assert main(["eval", "--bop", str(root), "--fields", "model"]) != 0  # needs checkpoints
    assert "checkpoint" in capsys.readouterr().err


def test_torchrun_shards_and_merges_the_csv(tmp_path):
    require("torch")
    root = require_data("lmo")
    common = [
        "--bop",
        str(root),
        "--targets",
        str(root / "test_targets_bop19.json"),
        "--fields",
        "gt",
        "--obj-ids",
        "1,9",
        "--limit",
        "3",
        "--no-progress",
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO / "python"), "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "kdfvote.cli",
        "eval",
        *common,
        "--csv",
        str(tmp_path / "two.csv"),
        "--out",
        str(tmp_path / "two"),
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    from kdfvote.cli import main

    assert (
        main(["eval", *common, "--csv", str(tmp_path / "one.csv"), "--out", str(tmp_path / "one")])
        == 0
    )
    two, one = read_bop_csv(tmp_path / "two.csv"), read_bop_csv(tmp_path / "one.csv")
    assert check_bop_csv(tmp_path / "two.csv")[0]
    key = [(r["im_id"], r["obj_id"]) for r in two]
    assert key == [(r["im_id"], r["obj_id"]) for r in one] and len(key) == 6
    for a, b in zip(two, one, strict=True):
        np.testing.assert_allclose(a["t"], b["t"], atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir() if "rank" in p.name) == []  # shards merged
    recs = json.loads((tmp_path / "two.records.json").read_text())
    assert len(recs) == 6 and all(r["add_s"] for r in recs)


def _swab_bop(root, n: int = 4, seed: int = 21):
    """A BOP dataset of ``n`` toy swab scenes (obj_id 1, the swab mesh as its model): what the
    shipped swab model was trained on, in the layout ``kdfvote eval`` reads."""
    import cv2

    from kdfvote.data.toy import SwabDataset

    toy = SwabDataset(n, seed=seed)
    mesh = toy.mesh
    (root / "models").mkdir(parents=True)
    lines = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(mesh.vertices)}",
        "property float x",
        "property float y",
        "property float z",
        f"element face {len(mesh.faces)}",
        "property list uchar int vertex_indices",
        "end_header",
        *(" ".join(f"{v:.9g}" for v in p) for p in mesh.vertices),
        *("3 " + " ".join(str(int(i)) for i in f) for f in mesh.faces),
    ]
    (root / "models" / "obj_000001.ply").write_text("\n".join(lines) + "\n")
    info = {"1": {"diameter": float(mesh.diameter)}}
    (root / "models" / "models_info.json").write_text(json.dumps(info))
    scene = root / "test" / "000001"
    (scene / "rgb").mkdir(parents=True)
    gt, cams = {}, {}
    for i, item in enumerate(toy):
        cv2.imwrite(str(scene / "rgb" / f"{i:06d}.png"), item["image"][..., ::-1])
        gt[str(i)] = [
            {"cam_R_m2c": item["R"].ravel().tolist(), "cam_t_m2c": item["t"].tolist(), "obj_id": 1}
        ]
        cams[str(i)] = {"cam_K": item["K"].ravel().tolist(), "depth_scale": 1.0}
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    (scene / "scene_camera.json").write_text(json.dumps(cams))
    return toy


def test_cli_pretrained_writes_the_pose_confidence_as_the_score(tmp_path):
    """``kdfvote eval --pretrained``: the CSV's score is each pose's Pose.confidence."""
    from kdfvote.cli import main
    from kdfvote.pipeline import PoseEstimator

    toy = _swab_bop(tmp_path / "bop")
    csv = tmp_path / "r.csv"
    argv = ["eval", "--pretrained", "swab=1", "--bop", str(tmp_path / "bop"), "--boxes", "none"]
    argv += ["--csv", str(csv), "--out", str(tmp_path / "rep"), "--no-progress"]
    assert main(argv) == 0
    rows = sorted(read_bop_csv(csv), key=lambda r: r["im_id"])
    assert [r["im_id"] for r in rows] == list(range(len(toy)))
    est = PoseEstimator.pretrained("swab")
    want = [est.estimate(item["image"], item["K"]).confidence for item in toy]
    scores = [r["score"] for r in rows]
    np.testing.assert_allclose(scores, want, rtol=1e-12)
    assert all(0.0 <= s <= 1.0 for s in scores) and len(set(scores)) > 1  # varies per pose


def test_gt_boxes_name_what_they_were(tmp_path):
    """``--boxes gt``: each record keeps its box's kind, and the report's title says it. LM-O's
    frames have ``scene_gt_info.json`` (bbox_visib); a dataset without it has the box of the
    projected model, and the title must not claim bbox_visib."""
    from kdfvote.cli import main
    from kdfvote.evaluation.run import gt_box

    root = require_data("lmo")
    ds = BOPDataset(root, obj_ids=[1], masks=False)
    good = _Oracle(ds)
    _prime(good, ds, 2)
    assert {r["box"] for r in evaluate({1: good}, ds, limit=2, progress=False)} == {"bbox_visib"}
    item = ds[0]
    assert gt_box(item)[1] == "bbox_visib" and item["bbox_source"] == "bbox_obj"
    no_visib = {k: v for k, v in item.items() if k != "bbox_visib"}
    assert gt_box(no_visib)[1] == "bbox_obj" and gt_box(no_visib)[0] is item["bbox"]

    _swab_bop(tmp_path / "bop", n=2)
    toy = BOPDataset(tmp_path / "bop", masks=False)
    assert toy[0]["bbox_source"] == "model" and "bbox_visib" not in toy[0]
    assert BOPDataset(tmp_path / "bop")[0]["bbox_source"] == "mask"
    argv = ["eval", "--pretrained", "swab=1", "--bop", str(tmp_path / "bop"), "--boxes", "gt"]
    assert main([*argv, "--out", str(tmp_path / "rep"), "--no-progress"]) == 0
    md = (tmp_path / "rep.md").read_text()
    assert "the projected model's box" in md and "bbox_visib" not in md
    records = json.loads((tmp_path / "rep.records.json").read_text())
    assert [r["box"] for r in records] == ["model", "model"]


def test_cli_pretrained_needs_an_object_id(tmp_path, capsys):
    from kdfvote.cli import main

    _swab_bop(tmp_path / "bop", n=1)
    assert main(["eval", "--pretrained", "swab", "--bop", str(tmp_path / "bop")]) == 2
    err = capsys.readouterr().err
    assert "--pretrained:" in err and "=OBJ_ID" in err  # a one-object model needs its id


def test_scores_are_the_pose_confidence(tmp_path):
    """evaluate(): a Pose's confidence is the CSV row's score; a hand-made Pose without one gets
    kdfvote.pipeline.pose_confidence of its inlier ratios and used keypoints."""
    from kdfvote.pipeline import pose_confidence

    ds = BOPDataset(require_data("lmo"), obj_ids=[1], masks=False)
    good = _Oracle(ds)
    _prime(good, ds, 3)
    confidences = iter([0.25, 0.75, float("nan")])
    plain = good.estimate

    def estimate(image, K, *, roi=None):
        pose = plain(image, K, roi=roi)
        return replace(pose, inlier_ratio=np.linspace(0.1, 0.9, 9), confidence=next(confidences))

    good.estimate = estimate
    rows: list = []
    recs = evaluate({1: good}, ds, limit=3, progress=False, estimates=rows)
    fallback = pose_confidence(np.linspace(0.1, 0.9, 9), np.ones(9, bool))
    assert [r["score"] for r in rows] == pytest.approx([0.25, 0.75, fallback])
    assert [r["score"] for r in recs] == pytest.approx([0.25, 0.75, fallback])

    def out_of_range(image, K, *, roi=None):
        return replace(plain(image, K, roi=roi), confidence=1.5)

    good.estimate = out_of_range
    with pytest.raises(ValueError, match=r"pose.confidence: expected a number in \[0, 1\]"):
        evaluate({1: good}, ds, limit=1, progress=False)


class TestIntegerArguments:
    """Ids and counts given as floats, complex numbers, None or object arrays are refused, not
    truncated (an obj_id of 1.7 was written as 1)."""

    BAD = [1.7, 2.0, 1 + 0j, None, True, np.array([1], object)]

    @pytest.mark.parametrize("bad", BAD)
    def test_write_bop_csv_ids(self, tmp_path, bad):
        row = {"scene_id": 1, "im_id": 2, "obj_id": 3, "R": np.eye(3), "t": np.zeros(3)}
        for key in ("scene_id", "im_id", "obj_id"):
            with pytest.raises(ValueError, match=rf"estimates\[0\]: {key}: expected an integer"):
                write_bop_csv(tmp_path / "r.csv", [{**row, key: bad}])
        assert not (tmp_path / "r.csv").exists()

    def test_write_bop_csv_complex_pose(self, tmp_path):
        row = {"scene_id": 1, "im_id": 2, "obj_id": 3, "R": np.eye(3) + 1j, "t": np.zeros(3)}
        with pytest.raises(ValueError, match="R must be a real numeric array"):
            write_bop_csv(tmp_path / "r.csv", [row])

    @pytest.mark.parametrize(
        "key, value", [("scene_id", 2.5), ("image_id", 3.0), ("category_id", None)]
    )
    def test_load_detections_ids(self, tmp_path, key, value):
        det = {"scene_id": 2, "image_id": 3, "category_id": 1, "bbox": [1, 2, 3, 4], "score": 0.5}
        path = tmp_path / "d.json"
        path.write_text(json.dumps([{**det, key: value}]))
        with pytest.raises(ValueError, match=f"entry 0: {key}: expected an integer"):
            load_detections(path)

    @pytest.mark.parametrize("key", ["score", "time"])
    def test_load_detections_non_finite(self, tmp_path, key):
        det = {"scene_id": 2, "image_id": 3, "category_id": 1, "bbox": [1, 2, 3, 4]}
        path = tmp_path / "d.json"
        path.write_text(json.dumps([{**det, key: float("nan")}]))
        with pytest.raises(ValueError, match=f"entry 0: {key} must be a finite number"):
            load_detections(path)

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"limit": 2.0}, "limit"),
            ({"num_workers": 1.5}, "num_workers"),
            ({"batch_frames": None}, "batch_frames"),
            ({"rank": 0.0}, "rank"),
            ({"world_size": 1 + 0j}, "world_size"),
            ({"seed": np.array([0], object)}, "seed"),
            ({"obj_ids": [1.7]}, "obj_ids"),
        ],
    )
    def test_evaluate_settings(self, kw, name):
        with pytest.raises(TypeError, match=name):
            evaluate({1: _Failing()}, [], progress=False, **kw)

    def test_report_objects(self):
        with pytest.raises(TypeError, match="objects"):
            build_report([{"obj_id": 1, "add_s": True}], objects=[1.5])


def test_cli_fits_the_depth_to_the_bop_models(tmp_path, capsys):
    """``kdfvote eval`` fits each pose's depth to the silhouette of the dataset's own model
    (``--silhouette``, the default): the same rotation, the translation along the same ray;
    ``--no-silhouette`` keeps the keypoint pose. A missing model is a usage error naming it."""
    from kdfvote.cli import main

    bop = tmp_path / "bop"
    _swab_bop(bop, n=2)
    argv = ["eval", "--pretrained", "swab=1", "--bop", str(bop), "--boxes", "gt", "--no-progress"]
    runs = {}
    for flag in ("--silhouette", "--no-silhouette"):
        stem, js = tmp_path / flag.strip("-"), tmp_path / f"{flag.strip('-')}.json"
        assert main([*argv, flag, "--out", str(stem), "--json", str(js)]) == 0
        assert json.loads(js.read_text())["settings"]["silhouette"] is (flag == "--silhouette")
        runs[flag] = json.loads(stem.with_suffix(".records.json").read_text())
    for fit, plain in zip(runs["--silhouette"], runs["--no-silhouette"], strict=True):
        np.testing.assert_allclose(fit["R"], plain["R"])
        t, u = np.asarray(fit["t"]), np.asarray(plain["t"])
        np.testing.assert_allclose(t / t[2], u / u[2], atol=1e-9)
    assert any(f["t"] != p["t"] for f, p in zip(*runs.values(), strict=True))
    (bop / "models" / "obj_000001.ply").unlink()
    assert main([*argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--silhouette" in err and "obj_000001.ply" in err and "--no-silhouette" in err


def test_cli_silhouette_fit_moves_the_whole_pose(tmp_path, capsys):
    """``--silhouette-fit pose`` fits the whole pose to the silhouette (another rotation than
    the depth fit's, recorded in the settings); without a silhouette to fit
    (``--no-silhouette``) it is a usage error naming both flags."""
    from kdfvote.cli import main

    root = require_data("lmo")
    argv = ["eval", "--pretrained", "lmo=1", "--bop", str(root), "--obj-ids", "1", "--limit", "2",
            "--boxes", "gt", "--views", "1", "--no-progress"]  # fmt: skip
    runs = {}
    for fit in ("depth", "pose"):
        stem, js = tmp_path / fit, tmp_path / f"{fit}.json"
        assert main([*argv, "--silhouette-fit", fit, "--out", str(stem), "--json", str(js)]) == 0
        assert json.loads(js.read_text())["settings"]["silhouette_fit"] == fit
        runs[fit] = json.loads(stem.with_suffix(".records.json").read_text())
    assert any(
        not np.allclose(a["R"], b["R"]) for a, b in zip(runs["depth"], runs["pose"], strict=True)
    )
    bad = [*argv, "--no-silhouette", "--silhouette-fit", "pose", "--out", str(tmp_path / "x")]
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert "--silhouette-fit" in err and "--silhouette" in err
    assert not list(tmp_path.glob("x*"))


def test_cli_views_reach_the_estimators(tmp_path, capsys):
    """``--views N`` makes each estimate read N crops (recorded in the settings); the default
    is the model's. A count the estimator refuses is a usage error naming the flag: too many,
    or several for a network that reads native-scale windows (the swab model)."""
    from kdfvote.cli import main

    root = require_data("lmo")
    argv = ["eval", "--pretrained", "lmo=1", "--bop", str(root), "--obj-ids", "1", "--limit", "2",
            "--boxes", "gt", "--no-silhouette", "--no-progress"]  # fmt: skip
    runs = {}
    for views in (None, 3):
        stem, js = tmp_path / f"v{views}", tmp_path / f"v{views}.json"
        flags = [] if views is None else ["--views", str(views)]
        assert main([*argv, *flags, "--out", str(stem), "--json", str(js)]) == 0
        assert json.loads(js.read_text())["settings"]["views"] == views
        runs[views] = json.loads(stem.with_suffix(".records.json").read_text())
    assert any(a["t"] != b["t"] for a, b in zip(runs[None], runs[3], strict=True))
    assert main([*argv, "--views", "10", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--views" in err and "[1, 9]" in err
    _swab_bop(tmp_path / "bop", n=1)
    swab = ["eval", "--pretrained", "swab=1", "--bop", str(tmp_path / "bop"), "--views", "2"]
    assert main([*swab, "--out", str(tmp_path / "y")]) == 2
    assert "--views" in capsys.readouterr().err
