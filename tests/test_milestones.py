"""The training milestones in ``tools/milestones/``: weights to go on from, not shipped.

The EfficientNet-Lite0 swab networks (distance and direction fields, the same recipe and steps,
trained over varied backgrounds: docs/training.md, "The EfficientNet-Lite0 swab networks") load as
such, and the distance network has not learned the toy's black: over mid-grey it poses held-out
scenes (the shipped resnet18 model, trained over black: 0 % within 5 px over grey). Black, 9 % of
its training backgrounds, is its weaker case (on these 12 scenes: 100 % within 5 px over grey,
median 2.2 px; 67 %, 4.1 px over black).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import require

require("torch")
require("cv2")

from kdfvote.cli.demo_swab import scene_errors  # noqa: E402
from kdfvote.data.toy import SwabDataset  # noqa: E402
from kdfvote.model import load_model  # noqa: E402
from kdfvote.pipeline import PoseEstimator  # noqa: E402

MILESTONES = Path(__file__).resolve().parents[1] / "tools" / "milestones"


@pytest.fixture(scope="module")
def nets():
    return {f: load_model(MILESTONES / f"swab-lite0-{f}.pt") for f in ("distance", "direction")}


def test_the_two_networks_differ_only_in_their_fields(nets):
    for field, net in nets.items():
        assert net.backbone_name == "efficientnet-lite0" and net.field == field
    a, b = (n.checkpoint_meta for n in nets.values())
    assert a["trained"]["steps"] == b["trained"]["steps"] == 2500
    keep = ("backbone", "batch_size", "lr", "input_size", "crop", "backgrounds", "seed")
    assert {k: a["config"][k] for k in keep} == {k: b["config"][k] for k in keep}


def test_it_has_not_learned_the_black(nets):
    est = PoseEstimator(nets["distance"], runtime="torch")
    ds = SwabDataset(12, seed=919_191)
    worst: dict[str, list[float]] = {"black": [], "grey": []}
    for item in ds:
        for name, back in (("black", 0), ("grey", 128)):
            img = np.where(item["mask"][..., None], item["image"], np.uint8(back))
            try:
                pose = est.estimate(img, item["K"])
            except ValueError:
                worst[name].append(np.inf)
                continue
            errs = scene_errors(pose, item, ds.mesh.vertices, ds.keypoints_3d)
            worst[name].append(errs["reprojected_keypoint_px_max"])
    grey, black = np.asarray(worst["grey"]), np.asarray(worst["black"])
    assert np.mean(grey < 5.0) >= 0.9 and np.median(grey) < 3.0, grey
    assert np.mean(black < 5.0) >= 0.5 and np.median(black) < 5.0, black
