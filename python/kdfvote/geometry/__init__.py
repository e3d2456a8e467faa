"""Pose geometry: projection, PnP, the axis solver, stereo, rigid fits.

A pose is R (3, 3) and t (3,), model-to-camera (``x_cam = R @ x_model + t``), in the model's units.
Pixels are (x, y) = (column, row) as in OpenCV. Everything here works in float64; inputs of other
dtypes are converted once on entry. OpenCV is imported only by :func:`solve_pnp`.

Modules: :mod:`.projection` (``project(points, K, R, t)``, bop_toolkit's order; reprojection
errors), :mod:`.pnp` (``solve_pnp``, ``refine_pnp_weighted``), :mod:`.axial` (objects whose
keypoints lie on a symmetry axis), :mod:`.stereo` (triangulation, KeyPose's stereo pose),
:mod:`.rigid` (random rotations, Procrustes). Every public name is re-exported here, so
``kdfvote.geometry.<name>`` works for all of them; the argument checks live in
:mod:`kdfvote._checks`, shared with the vote and the metrics.
"""

from __future__ import annotations

from .._checks import check_intrinsics
from .pnp import MAX_PIXEL, MAX_RANSAC_ITERATIONS, refine_pnp_weighted, solve_pnp
from .projection import project, reprojection_errors
from .rigid import ROTATION_ATOL, check_rotations, procrustes, random_rotation
from .stereo import stereo_pose, triangulate_stereo

__all__ = [
    "MAX_PIXEL",
    "MAX_RANSAC_ITERATIONS",
    "ROTATION_ATOL",
    "check_intrinsics",
    "check_rotations",
    "procrustes",
    "project",
    "random_rotation",
    "refine_pnp_weighted",
    "reprojection_errors",
    "solve_pnp",
    "stereo_pose",
    "triangulate_stereo",
]
