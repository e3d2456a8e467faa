"""Poses of objects whose keypoints lie on one line: a re-export of :mod:`kdfvote.geometry.axial`,
which holds the axis solver (the public name ``kdfvote.axial`` is kept)."""

from .geometry.axial import (
    COLLINEAR_RTOL,
    MIN_ELONGATION,
    axis_of,
    canonical_roll,
    is_collinear,
    mask_axis,
    onto_mask_axis,
    solve_axis_pose,
)

__all__ = [
    "COLLINEAR_RTOL",
    "MIN_ELONGATION",
    "axis_of",
    "canonical_roll",
    "is_collinear",
    "mask_axis",
    "onto_mask_axis",
    "solve_axis_pose",
]
