"""kdfvote.evaluate on the real LM-O sample, with stand-in estimators of known quality."""

from __future__ import annotations

import numpy as np

from conftest import require, require_data

require("cv2")
require("scipy")
require("trimesh")

from kdfvote.data.bop import BOPDataset  # noqa: E402
from kdfvote.evaluate import evaluate  # noqa: E402
from kdfvote.pipeline import Pose  # noqa: E402
from kdfvote.report import build_report  # noqa: E402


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


def _prime(oracle, ds, n):
    # Index the GT by the instance's box, which the evaluator passes as the roi.
    for i in range(n):
        it = ds[i]
        roi = it.get("bbox_visib", it["bbox"])
        oracle.poses[tuple(np.round(roi, 3))] = (it["R"], it["t"])


class TestEvaluate:
    def test_perfect_wrong_and_failing_estimators(self):
        root = require_data("lmo")
        ds = BOPDataset(root, obj_ids=[1, 5])
        good, far = _Oracle(ds), _Oracle(ds, shift=50.0)
        _prime(good, ds, 4)
        far.poses = good.poses
        recs = evaluate({1: good, 5: good}, ds, limit=2, progress=False)
        assert len(recs) == 4 and all(r["add_s"] and r["proj"] for r in recs)
        assert {r["obj_id"] for r in recs} == {1, 5}
        recs = evaluate({1: far, 5: far}, ds, limit=2, progress=False)
        assert not any(r["add_s"] for r in recs)  # 50 mm is beyond 10 % of ape's and can's size
        recs = evaluate({1: _Failing()}, ds, limit=1, progress=False)
        assert recs[0]["add_s"] is False and "empty mask" in recs[0]["error"]
        rep = build_report(recs, objects=[1])
        assert rep is not None
