"""``kdfvote predict MODEL --video IN --out OUT``: a short clip rendered from the toy set (no
downloads) goes through the shipped swab model frame by frame: every frame drawn, a pose per
frame in JSON and a BOP CSV, the frames per second printed; a folder of frames works the same;
a bad source fails before anything is written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import require

cv2 = require("cv2")
require("tqdm")

from kdfvote.cli import main  # noqa: E402
from kdfvote.data.toy import SwabDataset  # noqa: E402

N_FRAMES = 5


@pytest.fixture(scope="module")
def scenes():
    return SwabDataset(N_FRAMES, seed=616_161)


@pytest.fixture(scope="module")
def clip(scenes, tmp_path_factory):
    """The scenes as an .mp4 (OpenCV's mp4v) and as a folder of PNG frames."""
    folder = tmp_path_factory.mktemp("clip")
    path = folder / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (256, 256))
    frames = folder / "frames"
    frames.mkdir()
    for i, item in enumerate(scenes):
        bgr = cv2.cvtColor(item["image"], cv2.COLOR_RGB2BGR)
        writer.write(bgr)
        cv2.imwrite(str(frames / f"{i:03d}.png"), bgr)
    writer.release()
    return path, frames


def _K(scenes) -> str:
    K = scenes.K
    return f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"


def _frames(path) -> list[np.ndarray]:
    cap, out = cv2.VideoCapture(str(path)), []
    while True:
        ok, bgr = cap.read()
        if not ok:
            return out
        out.append(bgr)


def test_video_in_video_out(scenes, clip, tmp_path, capsys):
    from kdfvote.evaluation.bop_files import check_bop_csv, read_bop_csv

    video, _ = clip
    out, csv = tmp_path / "out" / "poses.mp4", tmp_path / "poses.csv"
    argv = ["predict", "swab", "--video", str(video), "--K", _K(scenes), "--out", str(out)]
    assert main([*argv, "--csv", str(csv), "--obj-id", "1", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"{N_FRAMES} frames, " in printed and " frames/s" in printed
    drawn = _frames(out)
    assert len(drawn) == N_FRAMES and drawn[0].shape == (256, 256, 3)
    src = _frames(video)
    for a, b in zip(src, drawn, strict=True):  # the pose is drawn on every frame
        assert np.abs(a.astype(int) - b.astype(int)).max() > 100
    doc = json.loads(out.with_name("poses.poses.json").read_text())
    assert doc["source"] == str(video) and len(doc["frames"]) == N_FRAMES
    depth = []
    for i, (frame, item) in enumerate(zip(doc["frames"], scenes, strict=True)):
        assert frame["frame"] == i and "error" not in frame, frame
        assert 0 < frame["confidence"] <= 1
        err = np.abs(np.asarray(frame["keypoints_2d"]) - item["keypoints_2d"]).max()
        assert err < 8.0, (i, err)  # video compression on top of the model's own error
        depth.append(abs(frame["t"][2] / item["t"][2] - 1))
    # a thin stick's depth is its weakest coordinate (the shipped model: 0.12 median on these)
    assert np.median(depth) < 0.2, depth
    assert check_bop_csv(csv) == (True, "OK")
    rows = read_bop_csv(csv)
    assert [r["im_id"] for r in rows] == list(range(N_FRAMES))
    np.testing.assert_allclose([r["score"] for r in rows], [f["confidence"] for f in doc["frames"]])
    assert sorted(p.name for p in out.parent.iterdir()) == ["poses.mp4", "poses.poses.json"]


def test_folder_of_frames_to_a_folder(scenes, clip, tmp_path, capsys):
    _, frames = clip
    out, poses = tmp_path / "drawn", tmp_path / "p.json"
    argv = ["predict", "swab", "--video", str(frames), "--K", _K(scenes), "--out", str(out)]
    assert main([*argv, "--poses", str(poses), "--max-frames", "3", "--no-progress"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["000000_000.png", "000001_001.png", "000002_002.png"]
    doc = json.loads(poses.read_text())
    assert [f["name"] for f in doc["frames"]] == ["000.png", "001.png", "002.png"]
    png = cv2.imread(str(out / names[0]))
    # lossless frames: the keypoints are the model's own (issue 8's bar: within 5 px)
    kp = np.asarray(doc["frames"][0]["keypoints_2d"])
    assert png.shape == (256, 256, 3) and np.abs(kp - scenes[0]["keypoints_2d"]).max() < 5
    assert "3 frames, " in capsys.readouterr().out


def test_a_bad_source_writes_nothing(scenes, clip, tmp_path, capsys):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00" * 100)
    empty = tmp_path / "empty"
    empty.mkdir()
    K = _K(scenes)
    for source in (junk, empty, tmp_path / "missing.mp4"):
        assert main(["predict", "swab", "--video", str(source), "--K", K]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith("kdfvote: error:") and str(source) in line
    assert main(["predict", "swab", "x.png", "--video", str(empty), "--K", K]) == 2
    assert "not both" in capsys.readouterr().err
    out = tmp_path / "o.gif"
    assert main(["predict", "swab", "--video", str(clip[1]), "--K", K, "--out", str(out)]) == 2
    assert "expected a video file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "junk.mp4"]


def test_an_image_unlike_the_training_views_is_one_warning_line(scenes, tmp_path, capsys):
    """The 768 x 256 strip of issue 20: a plain warning line on stderr (not Python's warning
    format), and an entry for it: the pose with its confidence, or the refusal. (The resnet18
    model gave it confidence < 0.5; the Lite0 model votes the stretched stick consistently and
    its axis fit puts the stick behind the camera, which is refused, exit status 1; or far
    from the training depth, which warns.)"""
    strip = tmp_path / "strip.png"
    cv2.imwrite(
        str(strip), cv2.resize(cv2.cvtColor(scenes[0]["image"], cv2.COLOR_RGB2BGR), (768, 256))
    )
    argv = [
        "predict",
        "swab",
        str(strip),
        "--K",
        "460,460,383.5,127.5",
        "--out",
        str(tmp_path / "p"),
    ]
    status = main([*argv, "--no-progress"])
    err = capsys.readouterr().err
    (line,) = [ln for ln in err.splitlines() if "training views" in ln]
    assert line.startswith("warning: image: unlike the network's training views"), line
    assert "768 x 256" in line
    assert "UserWarning" not in err and "warnings.warn" not in err
    (entry,) = json.loads((tmp_path / "p" / "poses.json").read_text()).values()
    if status == 0:  # then its depth, far from the training scenes', says so too
        assert 0 <= entry["confidence"] <= 1
        assert any(ln.startswith("warning: pose: the object is at z") for ln in err.splitlines())
    else:
        assert status == 1 and "behind the camera" in entry["error"], entry


def test_frames_without_a_box_say_what_the_scan_found(tmp_path):
    """A crop network (the shipped eight-object model) on real frames with no --roi: each frame
    is scanned, and its entry says which box was found, as ``predict IMAGE`` does."""
    import shutil

    from conftest import require_data

    root = require_data("lmo") / "test" / "000002"
    frames = tmp_path / "frames"
    frames.mkdir()
    imgs = sorted((root / "rgb").glob("*.png"))[:2]
    for img in imgs:
        shutil.copyfile(img, frames / img.name)
    k = "572.4114,573.57043,325.2611,242.04899"
    out, poses = tmp_path / "drawn", tmp_path / "p.json"
    argv = ["predict", "lmo", "--video", str(frames), "--K", k, "--obj-id", "9"]
    main([*argv, "--out", str(out), "--poses", str(poses), "--no-progress"])
    doc = json.loads(poses.read_text())
    gt = json.loads((root / "scene_gt.json").read_text())
    info = json.loads((root / "scene_gt_info.json").read_text())
    assert len(doc["frames"]) == len(imgs)
    for frame, img in zip(doc["frames"], imgs, strict=True):
        assert frame["name"] == img.name and frame["found"] is not None, frame
        i = [g["obj_id"] for g in gt[str(int(img.stem))]].index(9)
        bx, by, bw, bh = info[str(int(img.stem))][i]["bbox_visib"]
        x, y, w, h = frame["found"]["box"]
        ix = max(0.0, min(x + w, bx + bw) - max(x, bx))
        iy = max(0.0, min(y + h, by + bh) - max(y, by))
        assert ix * iy / (w * h + bw * bh - ix * iy) > 0.5, (frame["found"], img.name)
        assert 0.5 < frame["found"]["score"] <= 1
