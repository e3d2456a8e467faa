"""Triangle meshes: a small container and a loader (PLY ASCII/binary with colours, OBJ, ...)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

__all__ = ["Mesh", "as_mesh", "load_mesh"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in model units (BOP: millimetres).

    Attributes:
        vertices: (V, 3) float64 (given as real numbers: not complex, not objects).
        faces: (F, 3) int64 vertex indices. Given as integers; a float array is taken only when
            every value is a whole number (some readers return float indices), so 1.7 is never
            truncated to 1; bool, complex, object and string arrays are refused.
        colors: (V, 3) float32 RGB in [0, 1], or None.

    Raises:
        TypeError: an array of the wrong kind (faces with fractional or non-integer values,
            complex vertices, ...).
        ValueError: wrong shapes, non-finite vertices, indices out of range.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = _real_array(self.vertices, "vertices", "(V, 3) real numbers", np.float64)
        f = _face_indices(self.faces)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces: expected shape (F, 3), got {f.shape}")
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
            raise ValueError(f"vertices: expected finite coordinates, vertex {bad} is {v[bad]}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(
                f"faces: expected indices in [0, {len(v)}), got [{f.min()}, {f.max()}]"
            )
        c = self.colors
        if c is not None:
            c = _real_array(c, "colors", "(V, 3) RGB values", np.float32)
            if c.shape != v.shape:
                raise ValueError(f"colors: expected shape {v.shape}, got {c.shape}")
        for a in (v, f, c):
            if a is not None:
                a.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "colors", c)

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two vertices (on the convex hull when SciPy is present)."""
        v = self.vertices
        try:
            from scipy.spatial import ConvexHull

            v = v[ConvexHull(v).vertices]
        except Exception:  # noqa: BLE001 - degenerate hull or no SciPy: use all vertices
            if len(v) > 4000:
                v = v[np.random.default_rng(0).choice(len(v), 4000, replace=False)]
        d = 0.0
        for i in range(0, len(v), 512):
            diff = v[i : i + 512, None, :] - v[None, :, :]
            d = max(d, float(np.sqrt((diff**2).sum(-1)).max()))
        return d

    def __repr__(self) -> str:
        col = "colors" if self.colors is not None else "no colors"
        return f"Mesh({len(self.vertices)} vertices, {len(self.faces)} faces, {col})"


def _real_array(x, name: str, what: str, dtype) -> np.ndarray:
    """``x`` as a C-contiguous real array of ``dtype``: complex (its imaginary part would be
    dropped), object (None would become NaN) and string arrays are a TypeError."""
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError, OverflowError) as e:
        raise TypeError(f"{name}: expected {what} ({e})") from None
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name}: expected {what}, got an array of dtype {arr.dtype}")
    try:
        return np.ascontiguousarray(arr, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as e:
        raise TypeError(f"{name}: expected {what} ({e})") from None


def _face_indices(x) -> np.ndarray:
    """Face indices as int64: integers, or floats that are whole numbers (never truncated)."""
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError, OverflowError) as e:
        raise TypeError(f"faces: expected (F, 3) integer indices ({e})") from None
    if arr.dtype.kind in "iu":
        if arr.size and arr.dtype.kind == "u" and arr.max() > np.iinfo(np.int64).max:
            raise ValueError(f"faces: index {arr.max()} does not fit int64")
        return np.ascontiguousarray(arr, dtype=np.int64)
    if arr.dtype.kind == "f":
        whole = np.isfinite(arr) & (arr == np.round(arr)) & (np.abs(arr) < 2.0**53)
        if not np.all(whole):
            bad = arr[~whole].ravel()[0]
            raise TypeError(
                f"faces: expected integer vertex indices, got {bad!r} in a {arr.dtype} array "
                "(float indices are taken only when whole numbers)"
            )
        return np.ascontiguousarray(arr, dtype=np.int64)
    raise TypeError(f"faces: expected (F, 3) integer indices, got an array of dtype {arr.dtype}")


def as_mesh(obj) -> Mesh:
    """A :class:`Mesh` from a Mesh, a ``(vertices, faces[, colors])`` tuple or a trimesh."""
    if isinstance(obj, Mesh):
        return obj
    if isinstance(obj, (tuple, list)) and len(obj) in (2, 3):
        return Mesh(*obj)
    if hasattr(obj, "vertices") and hasattr(obj, "faces"):
        return _from_trimesh(obj)
    raise TypeError(
        f"meshes: expected Mesh, (vertices, faces[, colors]) or a trimesh, got {type(obj)}"
    )


def _from_trimesh(tm) -> Mesh:
    colors = None
    visual = getattr(tm, "visual", None)
    if visual is not None:
        kind = getattr(visual, "kind", None)
        if kind == "texture":
            try:
                visual = visual.to_color()
                kind = visual.kind
            except Exception:  # noqa: BLE001 - no usable texture: no colours
                kind = None
        if kind == "vertex":
            vc = np.asarray(visual.vertex_colors)
            if vc.shape[0] == len(tm.vertices):
                colors = vc[:, :3].astype(np.float32) / 255.0
        elif kind == "face":
            # spread face colours onto vertices (last face wins): good enough for shading
            fc = np.asarray(visual.face_colors)[:, :3].astype(np.float32) / 255.0
            colors = np.zeros((len(tm.vertices), 3), np.float32)
            colors[np.asarray(tm.faces).reshape(-1)] = np.repeat(fc, 3, axis=0)
    return Mesh(np.asarray(tm.vertices), np.asarray(tm.faces), colors)


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Load a triangle mesh with trimesh, keeping vertex order and vertex colours.

    Vertices are not merged or reordered (``process=False``), so indices match the file.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file cannot be parsed as a triangle mesh (the message names the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    try:
        import trimesh
    except ImportError as e:  # pragma: no cover
        raise ImportError("load_mesh needs trimesh: pip install 'kdfvote[geometry]'") from e
    try:
        tm = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # noqa: BLE001 - trimesh raises many kinds
        raise ValueError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from e
    if not isinstance(tm, trimesh.Trimesh) or len(tm.vertices) == 0:
        raise ValueError(f"{path}: no triangle mesh in file")
    if path.suffix.lower() == ".ply":
        _check_ply_counts(path, len(tm.vertices), len(tm.faces))
    try:
        return _from_trimesh(tm)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e


def _ply_header_counts(path: Path) -> dict[str, int]:
    """``element NAME COUNT`` lines of a PLY header (read up to ``end_header``, at most 64 KiB)."""
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    for line in head[: end if end >= 0 else len(head)].splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == b"element":
            try:
                counts[parts[1].decode("ascii", "replace")] = int(parts[2])
            except ValueError:
                raise ValueError(f"{path}: bad PLY header line {line!r}") from None
    return counts


def _check_ply_counts(path: Path, n_vertices: int, n_faces: int) -> None:
    """A PLY file cut short (or padded) loads with fewer elements than its header declares."""
    counts = _ply_header_counts(path)
    if "vertex" in counts and counts["vertex"] != n_vertices:
        raise ValueError(
            f"{path}: the header declares {counts['vertex']} vertices, the file holds "
            f"{n_vertices} (truncated or corrupt)"
        )
    # polygons with more than 3 corners become several triangles: fewer is what is wrong
    if "face" in counts and n_faces < counts["face"]:
        raise ValueError(
            f"{path}: the header declares {counts['face']} faces, the file holds {n_faces} "
            "(truncated or corrupt)"
        )
