"""``tools/lmo_views.py``'s JSON: a setting with no estimate (NaN seconds, an infinite keypoint
error) is written as null, so the file is strict JSON that any reader loads."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from lmo_views import _strict  # noqa: E402


def test_non_finite_numbers_become_null_at_any_depth():
    out = {
        "5 pose": {"median_px": np.inf, "seconds": float("nan"), "add_s": 12.5},
        "depth_pct": [np.float64("nan"), -0.2, 0.4],
        "per_object": {"1": [float("-inf"), 1.0, 2.0]},
    }
    text = json.dumps(_strict(out), allow_nan=False)
    back = json.loads(text)
    assert back["5 pose"] == {"median_px": None, "seconds": None, "add_s": 12.5}
    assert back["depth_pct"] == [None, -0.2, 0.4]
    assert back["per_object"] == {"1": [None, 1.0, 2.0]}
