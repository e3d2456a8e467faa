"""Poses of objects whose keypoints lie on one line: a re-export of :mod:`kdfvote.geometry.axial`,
which holds the axis solver (the public name ``kdfvote.axial`` is kept)."""

from .geometry.axial import (
    COLLINEAR_RTOL,
    axis_of,
    canonical_roll,
    is_collinear,
    solve_axis_pose,
)

__all__ = ["COLLINEAR_RTOL", "axis_of", "canonical_roll", "is_collinear", "solve_axis_pose"]
