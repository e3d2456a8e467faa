"""Headless CPU rendering of triangle meshes: RGB, depth and instance masks.

A small z-buffer rasterizer in the Rust core (``kdfvote_core::render``) does the work, parallel
over images and bands of rows, with the GIL released: no OpenGL, OSMesa or EGL, nothing beyond
``pip install``.

Conventions (DESIGN.md): a model point ``X`` goes to ``R @ X + t`` (model units, BOP: mm) and
projects to ``K @ (R X + t)``; the centre of pixel ``[row i, col j]`` is ``(x=j, y=i)``, and a
pixel is covered when its centre lies inside a projected triangle. ``K``'s last row must be
``(0, 0, 1)``.

- ``depth`` is the camera-frame z of the visible surface (perspective-correct), 0 = background.
- ``instance`` is 0 for background and ``k + 1`` where the k-th mesh of the image is visible.
- Triangles with a vertex closer than ``near`` (camera z) are dropped whole (no clipping).
- Backface culling is off by default (scanned meshes have inconsistent winding); shading is
  two-sided Lambert, ``colour * (ambient + (1 - ambient) * max(0, n . light))``, with ``light``
  the direction towards the light in camera coordinates (default: from the camera, (0, 0, -1)),
  smooth (area-weighted vertex) normals, and the mesh's vertex colours, an instance colour, or a
  uniform grey. ``specular > 0`` adds a white Blinn-Phong highlight,
  ``specular * max(0, n . h)^shininess`` with ``h`` halfway between the light and the camera, as
  glossy plastic and metal show it (default 0: Lambert alone).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from .._checks import check_intrinsics, is_int  # the one K check, shared with PnP
from ..geometry.projection import project as project_points  # the one projection, old name
from .mesh import Mesh, as_mesh

__all__ = ["RenderResult", "project_points", "render", "render_batch"]

DEFAULT_LIGHT = (0.0, 0.0, -1.0)
DEFAULT_COLOR = (0.7, 0.7, 0.7)


@dataclass(frozen=True)
class RenderResult:
    """One rendered image.

    Attributes:
        rgb: (H, W, 3) uint8, black background.
        depth: (H, W) float32 camera z in model units (mm for BOP), 0 = background.
        instance: (H, W) int32, 0 = background, k + 1 = the image's k-th mesh.
    """

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray

    def mask(self, k: int) -> np.ndarray:
        """(H, W) bool: where the image's k-th mesh is visible."""
        return self.instance == k + 1

    @property
    def foreground(self) -> np.ndarray:
        """(H, W) bool: where any mesh is visible."""
        return self.instance > 0


def _f64(x: Any, arg: str, dtype: Any = np.float64) -> np.ndarray:
    """``np.asarray(x, dtype)`` with numpy's conversion errors naming the argument."""
    try:
        return np.asarray(x, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as e:
        raise TypeError(f"{arg}: expected an array of real numbers ({e})") from None


def _pose_34(pose: Any, arg: str) -> np.ndarray:
    """One pose as a (3, 4) [R | t] array from (R, t), (3, 4) or (4, 4)."""
    if isinstance(pose, (tuple, list)) and len(pose) == 2:
        R = _f64(pose[0], arg)
        t = _f64(pose[1], arg).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"{arg}: expected (R (3, 3), t (3,)), got {R.shape} and {t.shape}")
        return np.hstack([R, t[:, None]])
    P = _f64(pose, arg)
    if P.shape in ((3, 4), (4, 4)):
        return P[:3]
    raise ValueError(f"{arg}: expected (R, t), a (3, 4) or a (4, 4) pose, got shape {P.shape}")


def _is_single_pose(poses: Any) -> bool:
    if isinstance(poses, (tuple, list)) and len(poses) == 2:
        try:
            return np.asarray(poses[0]).shape == (3, 3)
        except ValueError:
            return False
    return isinstance(poses, np.ndarray) and poses.shape in ((3, 4), (4, 4))


def _poses(poses: Any, n: int, arg: str = "poses") -> np.ndarray:
    """(n, 3, 4) from a single pose (n == 1), a sequence of poses or an (n, 3|4, 4) array."""
    if _is_single_pose(poses):
        out = _pose_34(poses, arg)[None]
    elif isinstance(poses, np.ndarray) and poses.ndim == 3:
        if poses.shape[1:] not in ((3, 4), (4, 4)):
            raise ValueError(f"{arg}: expected (M, 3, 4) or (M, 4, 4), got {poses.shape}")
        out = _f64(poses, arg)[:, :3]
    else:
        try:
            listed = [_pose_34(p, f"{arg}[{i}]") for i, p in enumerate(poses)]
        except TypeError as e:
            if str(e).startswith(arg):
                raise
            raise ValueError(f"{arg}: expected a sequence of poses, got {type(poses)}") from e
        out = np.stack(listed) if listed else np.zeros((0, 3, 4))
    if len(out) != n:
        raise ValueError(f"{arg}: expected {n} poses (one per mesh), got {len(out)}")
    return out


def _colors(colors: Any, n: int, arg: str = "colors") -> np.ndarray:
    """(n, 3) float32 per-instance colours, NaN rows = the mesh's own colours."""
    out = np.full((n, 3), np.nan, np.float32)
    if colors is None:
        return out
    arr = _f64(colors, arg, dtype=object if _ragged(colors) else np.float32)
    if arr.ndim == 0:
        raise ValueError(f"{arg}: expected {n} RGB colours, got {colors!r}")
    if arr.dtype != object and arr.shape == (3,) and n == 1:
        arr = arr[None]
    if len(arr) != n:
        raise ValueError(f"{arg}: expected {n} colours (one per mesh, None = own), got {len(arr)}")
    for i, c in enumerate(arr):
        if c is None:
            continue
        c = _f64(c, f"{arg}[{i}]", np.float32).reshape(-1)
        if c.shape != (3,):
            raise ValueError(f"{arg}[{i}]: expected RGB in [0, 1] (3,), got shape {c.shape}")
        out[i] = c
    return out


def _ragged(colors: Any) -> bool:
    return isinstance(colors, (list, tuple)) and any(c is None for c in colors)


def _intrinsics(K: Any, n: int) -> np.ndarray:
    K = _f64(K, "K")
    if K.shape == (3, 3):
        K = np.broadcast_to(check_intrinsics(K, "K"), (n, 3, 3))
    elif K.shape == (n, 3, 3):
        for i in range(n):
            check_intrinsics(K[i], f"K[{i}]")
    else:
        raise ValueError(f"K: expected (3, 3) or ({n}, 3, 3), got {K.shape}")
    return np.ascontiguousarray(K)


def _size(v: Any, arg: str) -> int:
    if not is_int(v) or v <= 0:
        raise ValueError(f"{arg}: expected a positive int, got {v!r}")
    return int(v)


def _flag(v: Any, arg: str) -> bool:
    if not isinstance(v, (bool, np.bool_)):  # bool('no') is True: refuse rather than guess
        raise TypeError(f"{arg}: expected a bool, got {v!r}")
    return bool(v)


def _threads(v: Any) -> int | None:
    if v is None:
        return None
    if not is_int(v) or not 1 <= v < 2**63:
        raise ValueError(f"num_threads: expected None or an integer >= 1, got {v!r}")
    return int(v)


def _params(light, ambient, near, default_color, specular, shininess) -> dict:
    light = _f64(light, "light").reshape(-1)
    if light.shape != (3,):
        raise ValueError(f"light: expected a direction (3,), got shape {light.shape}")
    dc = _f64(default_color, "default_color", np.float32).reshape(-1)
    if dc.shape != (3,):
        raise ValueError(f"default_color: expected RGB (3,), got shape {dc.shape}")
    named = (("ambient", ambient), ("near", near), ("specular", specular), ("shininess", shininess))
    for name, v in named:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.number)):
            raise TypeError(f"{name}: expected a number, got {v!r}")
    return {
        "light": [float(v) for v in light],
        "ambient": float(ambient),
        "specular": float(specular),
        "shininess": float(shininess),
        "near": float(near),
        "default_color": [float(v) for v in dc],
    }


def render_batch(
    meshes: Mesh | Sequence[Mesh],
    poses: Sequence[Any],
    K: Any,
    width: int,
    height: int,
    *,
    mesh_ids: Sequence[Sequence[int]] | None = None,
    colors: Sequence[Any] | None = None,
    light: Sequence[float] = DEFAULT_LIGHT,
    ambient: float = 0.3,
    near: float = 10.0,
    cull_backfaces: bool = False,
    default_color: Sequence[float] = DEFAULT_COLOR,
    specular: float = 0.0,
    shininess: float = 32.0,
    num_threads: int | None = None,
) -> list[RenderResult]:
    """Render N images in one call, in parallel in Rust.

    Args:
        meshes: the M meshes the images draw from (:class:`Mesh`, ``(vertices, faces)`` or
            trimesh objects).
        poses: N entries, one per image; entry n holds one pose per mesh it draws, each pose
            ``(R, t)`` or a (3, 4)/(4, 4) matrix, model to camera (or an (M_n, 3|4, 4) array).
        K: (3, 3) for every image or (N, 3, 3).
        width, height: image size in pixels.
        mesh_ids: N sequences of indices into ``meshes`` (which meshes image n draws, in the
            order of its poses); None = every image draws all meshes in order.
        colors: None, or N entries of per-instance colours as in :func:`render`.
        light, ambient, near, cull_backfaces, default_color, specular, shininess: see
            :func:`render`.
        num_threads: rayon threads (None = default).

    Returns:
        N :class:`RenderResult` (views into one batch array each).
    """
    if _is_one_mesh(meshes):
        mesh_list = [as_mesh(meshes)]
    else:
        mesh_list = [as_mesh(m) for m in meshes]  # type: ignore[union-attr]
    w, h = _size(width, "width"), _size(height, "height")
    n = len(poses)
    if mesh_ids is None:
        mesh_ids = [range(len(mesh_list))] * n
    elif len(mesh_ids) != n:
        raise ValueError(f"mesh_ids: expected {n} entries (one per image), got {len(mesh_ids)}")
    if colors is not None and len(colors) != n:
        raise ValueError(f"colors: expected {n} entries (one per image), got {len(colors)}")
    ids, P, C, counts = [], [], [], []
    for i in range(n):
        mi = [int(j) for j in mesh_ids[i]]
        for j in mi:
            if not 0 <= j < len(mesh_list):
                raise ValueError(f"mesh_ids[{i}]: index {j} out of range for {len(mesh_list)}")
        ids.extend(mi)
        P.append(_poses(poses[i], len(mi), f"poses[{i}]"))
        C.append(_colors(None if colors is None else colors[i], len(mi), f"colors[{i}]"))
        counts.append(len(mi))
    rgb, depth, inst = _core.rasterize(
        [m.vertices for m in mesh_list],
        [m.faces for m in mesh_list],
        [m.colors for m in mesh_list],
        np.asarray(ids, dtype=np.int64),
        np.ascontiguousarray(np.concatenate(P) if P else np.zeros((0, 3, 4))),
        np.ascontiguousarray(np.concatenate(C) if C else np.zeros((0, 3), np.float32)),
        np.asarray(counts, dtype=np.int64),
        _intrinsics(K, n),
        w,
        h,
        cull_backfaces=_flag(cull_backfaces, "cull_backfaces"),
        num_threads=_threads(num_threads),
        **_params(light, ambient, near, default_color, specular, shininess),
    )
    return [RenderResult(rgb[i], depth[i], inst[i]) for i in range(n)]


def _is_one_mesh(meshes: Any) -> bool:
    if isinstance(meshes, Mesh) or (hasattr(meshes, "vertices") and hasattr(meshes, "faces")):
        return True
    return (
        isinstance(meshes, tuple)
        and len(meshes) in (2, 3)
        and isinstance(meshes[0], np.ndarray)
        and meshes[0].ndim == 2
    )


def render(
    meshes: Mesh | Sequence[Mesh],
    poses: Any,
    K: Any,
    width: int,
    height: int,
    *,
    light: Sequence[float] = DEFAULT_LIGHT,
    ambient: float = 0.3,
    colors: Any = None,
    near: float = 10.0,
    cull_backfaces: bool = False,
    default_color: Sequence[float] = DEFAULT_COLOR,
    specular: float = 0.0,
    shininess: float = 32.0,
    num_threads: int | None = None,
) -> RenderResult:
    """Render one image of M meshes with a z-buffer.

    Args:
        meshes: one mesh or M meshes (:class:`Mesh`, ``(vertices, faces[, colors])``, trimesh).
        poses: one pose per mesh: ``(R, t)`` or (3, 4)/(4, 4), model to camera; a single pose
            when there is one mesh; or an (M, 3|4, 4) array.
        K: (3, 3) intrinsics, last row (0, 0, 1).
        width, height: image size in pixels.
        light: direction towards the light, camera frame; default from the camera.
        ambient: ambient fraction in [0, 1].
        colors: None (each mesh's vertex colours, else ``default_color``) or M entries, each an
            RGB in [0, 1] or None (own colours); one RGB for a single mesh.
        near: triangles with a vertex at camera z < near are dropped.
        cull_backfaces: drop faces whose (counter-clockwise) front looks away from the camera.
        default_color: RGB of meshes without colours.
        specular: strength of a white Blinn-Phong highlight in [0, 1] (0 = matte).
        shininess: its exponent (> 0); larger is a smaller, sharper highlight.
        num_threads: rayon threads (None = default).

    Returns:
        :class:`RenderResult` with ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32,
        ``instance`` (H, W) int32 (0 = background, k + 1 = mesh k).

    Raises:
        ValueError: naming the argument at fault (shapes, sizes, indices, non-finite values).
    """
    one = _is_one_mesh(meshes)
    n = 1 if one else len(meshes)  # type: ignore[arg-type]
    return render_batch(
        meshes,
        [_poses(poses, n)],
        K,
        width,
        height,
        colors=None if colors is None else [colors],
        light=light,
        ambient=ambient,
        near=near,
        cull_backfaces=cull_backfaces,
        default_color=default_color,
        specular=specular,
        shininess=shininess,
        num_threads=num_threads,
    )[0]
