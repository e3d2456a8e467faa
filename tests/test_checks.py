"""kdfvote._checks: the argument checks the vote, geometry, metrics and readers share."""

from __future__ import annotations

import re
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from kdfvote._checks import _check_int, is_int

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "kdfvote"


class TestIsInt:
    @pytest.mark.parametrize("v", [0, -3, 2**70, np.int8(1), np.uint64(2**64 - 1), np.int64(-1)])
    def test_integers(self, v):
        assert is_int(v)

    @pytest.mark.parametrize(
        "v",
        [
            True,
            np.bool_(False),
            1.0,
            np.float32(2),
            1 + 0j,
            None,
            "1",
            np.array(1),
            [1],
            Fraction(1),
        ],
    )
    def test_everything_else(self, v):
        assert not is_int(v)

    def test_check_int_uses_it(self):
        assert _check_int("n", np.int32(5), 1) == 5
        for bad in (True, 5.0, 5 + 0j, None, np.array([5])):
            with pytest.raises(TypeError, match="^n: expected an integer >= 1"):
                _check_int("n", bad, 1)
        with pytest.raises(ValueError, match="^n: expected an integer >= 1, got 0"):
            _check_int("n", 0, 1)


# `isinstance(v, bool) or not isinstance(v, (int, np.integer))` and its variants, written out
SPELLED_OUT = re.compile(
    r"isinstance\((\w[\w.\[\]\"']*), (?:bool|\(bool, np\.bool_\))\)\s*or\s*not\s+isinstance\("
    r"\s*\1,\s*(?:\(int, np\.integer\)|int|numbers\.Integral)\s*\)"
    r"|isinstance\((\w[\w.]*), \(int, np\.integer\)\) and not isinstance\(\2, \(?bool"
)


def test_one_integer_check():
    """Issue 19: every integer test in the package goes through ``_checks.is_int``."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "_checks.py":
            continue
        for m in SPELLED_OUT.finditer(path.read_text(encoding="utf-8")):
            found.append(f"{path.relative_to(PACKAGE)}: {m.group(0)}")
    assert found == []
    assert SPELLED_OUT.search("if isinstance(n, bool) or not isinstance(n, (int, np.integer)):")


def test_one_K_check_for_pnp_and_renderer():
    """``check_intrinsics`` is the one K check: PnP and the renderer refuse a scaled K or one
    with a nonzero below the diagonal with the same message (from test_hardening.py)."""
    from conftest import correspondences, require

    require("cv2")
    from kdfvote.data.render import render
    from kdfvote.geometry import solve_pnp

    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    obj, img, _, _ = correspondences(K)
    tri = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
    for bad in (2 * K, K + np.array([[0, 0, 0], [0, 0, 0], [0, 1e-3, 0]])):
        with pytest.raises(ValueError, match=r"K must be an intrinsic matrix \[\[fx"):
            solve_pnp(obj, img, bad)
        with pytest.raises(ValueError, match=r"K must be an intrinsic matrix \[\[fx"):
            render(tri, (np.eye(3), [0, 0, 100.0]), bad, 16, 16)
