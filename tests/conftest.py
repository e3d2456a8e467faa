"""Shared test helpers.

Tests that need an optional dependency (torch, OpenCV, SciPy, trimesh) or the real data in
``../shared/data`` skip when it is missing on a user's machine. CI sets KDFVOTE_REQUIRE_ALL=1 and
then a missing dependency or data folder is a failure, never a skip.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from types import ModuleType

import pytest

REQUIRE_ALL = os.environ.get("KDFVOTE_REQUIRE_ALL", "") == "1"

REPO = Path(__file__).resolve().parents[1]
#: The real LM-O / TOD samples; override with KDFVOTE_DATA.
DATA = Path(os.environ.get("KDFVOTE_DATA", REPO.parent / "shared" / "data"))


def require(module: str) -> ModuleType:
    """Import ``module``; skip the test without it, unless CI demands everything."""
    if REQUIRE_ALL:
        return importlib.import_module(module)
    return pytest.importorskip(module)


def require_data(*parts: str) -> Path:
    """Path to a file or folder under the shared data; skip (or fail in CI) if it is missing."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        if REQUIRE_ALL:
            raise FileNotFoundError(f"test data missing: {path} (set KDFVOTE_DATA)")
        pytest.skip(f"test data missing: {path}")
    return path


def correspondences(K, seed: int = 1):
    """Eight 3D points in a 100 mm cube, their exact projections with ``K`` (3, 3), and the pose
    (R = I, t = (10, -5, 600) mm): PnP and pose tests' shared scene."""
    import numpy as np

    from kdfvote.geometry import project

    rng = np.random.default_rng(seed)
    obj = rng.uniform(-50, 50, (8, 3))
    R, t = np.eye(3), np.array([10.0, -5.0, 600.0])
    return obj, project(obj, K, R, t), R, t


def pytest_report_header(config):  # noqa: D103
    del config
    return f"kdfvote: KDFVOTE_REQUIRE_ALL={int(REQUIRE_ALL)} data={DATA}"


def _fail_skip(rep) -> None:
    if REQUIRE_ALL and rep.skipped and not hasattr(rep, "wasxfail"):
        rep.outcome = "failed"
        rep.longrepr = f"skipped under KDFVOTE_REQUIRE_ALL=1 (CI allows no skips): {rep.longrepr}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """In CI any skip (pytest.skip, importorskip, skipif) is reported as a failure."""
    del item, call
    outcome = yield
    _fail_skip(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    """The same for a whole module skipped at import time."""
    del collector
    outcome = yield
    _fail_skip(outcome.get_result())
