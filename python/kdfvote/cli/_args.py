"""What several commands' parsers share: the parser class and argument types."""

from __future__ import annotations

import argparse
from typing import Any

from .._usage import UsageError

__all__ = [
    "Parser",
    "add_no_progress",
    "add_silhouette_fit",
    "add_views",
    "positive_int",
    "with_silhouette_fit",
    "with_views",
]


class Parser(argparse.ArgumentParser):
    """argparse with its errors raised as :class:`UsageError` (printed as one line by
    :func:`kdfvote.cli.main`, exit status 2) instead of argparse's usage text and exit."""

    def error(self, message: str):
        command = self.prog.removeprefix("kdfvote").strip()
        raise UsageError(f"{command}: {message}" if command else message)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def add_no_progress(p: argparse.ArgumentParser) -> None:
    """``--no-progress``: no progress bar (``args.progress`` False); every long command has it."""
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")


def add_views(p: argparse.ArgumentParser, what: str = "") -> None:
    """``--views N`` (``args.views``, None: the model's): ``PoseEstimator(views=)``."""
    p.add_argument(
        "--views",
        type=positive_int,
        default=None,
        help=f"{what}crops of the object each estimate reads, their keypoints averaged (1-9; "
        "default: the model's; PoseEstimator views)",
    )


def with_views(est: Any, views: int | None) -> Any:
    """``est`` reading ``--views`` crops (None: as it is), or a usage error naming the flag."""
    if views is None:
        return est
    try:
        return est.with_views(views)
    except ValueError as e:
        raise UsageError(f"--views: {e}") from e


def add_silhouette_fit(p: argparse.ArgumentParser, what: str = "") -> None:
    """``--silhouette-fit depth|pose`` (``args.silhouette_fit``, None: the model's):
    ``PoseEstimator(silhouette_fit=)``."""
    from ..pipeline import SILHOUETTE_FITS

    p.add_argument(
        "--silhouette-fit",
        choices=SILHOUETTE_FITS,
        default=None,
        help=f"{what}what the silhouette fit moves: the depth only, or the whole pose (default: "
        "the model's; PoseEstimator silhouette_fit)",
    )


def with_silhouette_fit(est: Any, fit: str | None, needs: str) -> Any:
    """``est`` fitting ``--silhouette-fit`` (None: as it is); a usage error where it has no mesh
    to fit, naming ``needs``, the flag that gives one."""
    if fit is None:
        return est
    if getattr(est, "mesh", None) is None:
        raise UsageError(f"--silhouette-fit: fits the object's silhouette, which needs {needs}")
    return est.with_silhouette_fit(fit)
