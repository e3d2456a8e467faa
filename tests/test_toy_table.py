"""The paper's Table I through the package's own chain (small sizes: the CI run)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import require

require("cv2")

from kdfvote.cli import main  # noqa: E402
from kdfvote.evaluation.toy_table import (  # noqa: E402
    ToySettings,
    format_table,
    noisy_fields,
    toy_table,
)


def test_noise_moves_circles_and_lines_by_the_same_amount():
    kp = np.array([[20.0, 10.0]])
    rng = np.random.default_rng(0)
    d, v = noisy_fields(kp, 32, 40, rng, sigma=0.5, outliers=0.0, sigma_rel=0.0)
    ys, xs = np.mgrid[0:32, 0:40]
    true = np.hypot(kp[0, 0] - xs, kp[0, 1] - ys)
    radial = d[0] - true  # how far each circle moved at the keypoint
    # how far each line passes from the keypoint: |cross(v, k - p)|
    perp = v[0, 0] * (kp[0, 1] - ys) - v[0, 1] * (kp[0, 0] - xs)
    far = true > 3
    assert np.std(radial[far]) == pytest.approx(0.5, rel=0.1)
    assert np.std(perp[far]) == pytest.approx(0.5, rel=0.1)
    # a turn by atan(n / D) puts the line n D / sqrt(D^2 + n^2) ~ n from the keypoint
    expect = np.abs(radial) * true / np.hypot(true, radial)
    np.testing.assert_allclose(np.abs(perp[far]), expect[far], atol=1e-4)


def test_noise_arguments_are_checked():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="outliers"):
        noisy_fields(np.zeros((1, 2)), 8, 8, rng, sigma=0.1, outliers=1.5)
    with pytest.raises(ValueError, match="sigma"):
        noisy_fields(np.zeros((1, 2)), 8, 8, rng, sigma=-1, outliers=0.0)


def test_distance_beats_direction_under_keypoint_occlusion():
    r = toy_table(ToySettings(n=16, seed=99), progress=False)
    assert r["distance"]["mask"] >= 0.9 and r["distance"]["occluded"] >= 0.9
    assert r["direction"]["occluded"] < r["distance"]["occluded"]
    for p in ("1", "2", "5"):
        for m in ("distance", "direction", "direction_tight"):
            assert r["at_px"][p][m]["mask"] <= r["at_px"]["5"][m]["mask"] + 1e-12


def test_exact_fields_are_perfect_for_distances():
    r = toy_table(ToySettings(n=4, seed=5, sigma=0.0, sigma_rel=0.0, outliers=0.0), progress=False)
    assert r["distance"] == {"mask": 1.0, "occluded": 1.0}
    assert r["median_px"]["distance"]["occluded"] < 0.05


def test_onto_axis_can_be_left_out():
    """``onto_axis=False`` poses from the voted keypoints themselves: on exact fields they are
    the true ones, so the error vanishes, while the mask's axis (under perspective a little off
    the projected axis) moves them slightly."""
    exact = {"n": 4, "seed": 5, "sigma": 0.0, "sigma_rel": 0.0, "outliers": 0.0}
    voted = toy_table(ToySettings(**exact, onto_axis=False), progress=False)
    moved = toy_table(ToySettings(**exact), progress=False)
    assert voted["settings"]["onto_axis"] is False and moved["settings"]["onto_axis"] is True
    assert voted["median_px"]["distance"]["mask"] < 0.01
    assert voted["median_px"]["distance"]["mask"] < moved["median_px"]["distance"]["mask"]
    assert "no onto_axis" in format_table(voted) and "no onto_axis" not in format_table(moved)


def test_cli_writes_the_json(tmp_path, capsys):
    out = tmp_path / "toy.json"
    assert main(["toy-table", "--n", "3", "--seed", "11", "--json", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "GT mask + keypoint occlusions" in text and "95.6" in text  # beside the paper's
    data = json.loads(out.read_text())
    assert set(data["distance"]) == {"mask", "occluded"}
    assert 0.0 <= data["direction"]["occluded"] <= 1.0
    assert data["settings"]["n"] == 3 and data["settings"]["fields"] == "noisy"
    assert data["settings"]["onto_axis"] is True
    argv = ["toy-table", "--n", "1", "--seed", "11", "--no-onto-axis", "--json", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    assert json.loads(out.read_text())["settings"]["onto_axis"] is False


def test_trained_needs_checkpoints():
    with pytest.raises(ValueError, match="distance_ckpt"):
        toy_table(ToySettings(fields="trained", n=1), progress=False)


def test_noisy_uses_the_papers_threshold_and_the_weighted_pose():
    r = toy_table(ToySettings(n=2, seed=77), progress=False)
    assert r["settings"]["threshold"] == 0.4 and r["settings"]["distance_refine"] == "distance"
    assert r["settings"]["weighted"] is True


def test_trained_uses_the_networks_vote_settings(tmp_path):
    """--fields trained votes as PoseEstimator does: the threshold and limit tuned for the
    network (its meta["vote"]), log-distance refinement, the covariance-weighted axis pose."""
    require("torch")
    from kdfvote.model import KDFNet, load_model
    from kdfvote.weights import pretrained_path, save_weights

    distance = str(pretrained_path("swab"))
    meta = dict(load_model(distance).checkpoint_meta)
    tuned = meta["vote"]
    meta["config"] = {**meta["config"], "field": "direction"}
    meta.pop("vote")
    direction = tmp_path / "direction.pt"  # an untrained direction network: settings only
    save_weights(direction, KDFNet(4, field="direction"), meta)
    r = toy_table(
        ToySettings(
            fields="trained", n=1, seed=77, distance_ckpt=distance, direction_ckpt=str(direction)
        ),
        progress=False,
    )
    st = r["settings"]
    assert st["threshold"] == tuned["threshold"] and st["max_distance"] == tuned["max_distance"]
    assert st["distance_refine"] == "log" and st["weighted"] is True
    assert r["at_px"]["5"]["distance"]["mask"] == 1.0  # the shipped model on an easy scene


@pytest.mark.parametrize("bad", [32.0, 32.5, None, 1 + 0j, True])
def test_integer_arguments_are_integers(bad):
    rng = np.random.default_rng(0)
    with pytest.raises(TypeError, match="height"):
        noisy_fields(np.zeros((2, 2)), bad, 32, rng, sigma=0.1, outliers=0.0)
    with pytest.raises(TypeError, match="width"):
        noisy_fields(np.zeros((2, 2)), 32, bad, rng, sigma=0.1, outliers=0.0)
    for field in ("n", "size", "n_voters", "n_triplets", "vote_seed"):
        with pytest.raises(TypeError, match=field):
            toy_table(ToySettings(**{field: bad}), progress=False)
