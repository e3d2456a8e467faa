"""``dataset="mesh"``: a training run's :class:`~kdfvote.data.object_crops.ObjectCrops` from its
config (``kdfvote train --mesh obj.ply [--mesh other.ply ...]``).

- Meshes: PLY or OBJ, scaled to millimetres (``mesh_unit``; "auto" reads a PLY/OBJ comment such
  as ``comment unit m``, else takes metres when the largest mesh is under 5 units across).
- Keypoints: PVNet's and the paper's, 8 farthest points on the surface + the box centre
  (``fps_keypoints``).
- Symmetries: BOP's ``symmetries_discrete`` from a ``models_info.json`` beside the meshes, when
  there is one (the objects then get one canonical pose per appearance).
- Ids: from ``obj_000005.ply``-style names, else 1, 2, ... (or ``obj_ids``).
- Camera: ``camera`` (fx, fy, cx, cy) and ``image_size``, default LINEMOD's 640 x 480.
- Distance: ``distance``, default where the largest object spans 15-50 % of the image's shorter
  side.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from .config import TrainConfig

__all__ = ["UNITS", "mesh_source", "mesh_unit_scale", "read_meshes"]

log = logging.getLogger(__name__)

#: Millimetres per unit.
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
_UNIT_COMMENT = re.compile(rb"^\s*(?:comment|#)\s*units?\s*[:=]?\s*(mm|cm|m)\b", re.I | re.M)


def mesh_unit_scale(path: str | Path, extent: float, unit: str = "auto") -> float:
    """Millimetres per unit of the mesh at ``path`` whose largest extent is ``extent`` units."""
    if unit != "auto":
        if unit not in UNITS:
            raise ValueError(f"mesh_unit: expected one of auto, {', '.join(UNITS)}, got {unit!r}")
        return UNITS[unit]
    with open(path, "rb") as f:
        head = f.read(4096)
    m = _UNIT_COMMENT.search(head)
    if m:
        return UNITS[m.group(1).decode().lower()]
    if extent < 5.0:
        log.info("%s: %.3g units across, read as metres (set mesh_unit to override)", path, extent)
        return 1000.0
    return 1.0


def _ids(paths: list[Path], given: list[int] | None) -> list[int]:
    if given is not None:
        return [int(i) for i in given]
    found = [re.search(r"(\d+)$", p.stem) for p in paths]
    ids = [int(m.group(1)) for m in found if m]
    if len(ids) == len(paths) and len(set(ids)) == len(ids):
        return ids
    return list(range(1, len(paths) + 1))


def _symmetries(paths: list[Path], ids: list[int]) -> dict[int, list[np.ndarray]]:
    info_path = paths[0].parent / "models_info.json"
    if not info_path.is_file():
        return {}
    info = json.loads(info_path.read_text())
    out: dict[int, list[np.ndarray]] = {}
    for i in ids:
        entry = info.get(str(i), {})
        syms = [
            np.asarray(s, dtype=np.float64).reshape(4, 4)
            for s in entry.get("symmetries_discrete", [])
        ]
        if syms:
            out[i] = syms
    return out


def read_meshes(config: TrainConfig) -> tuple[dict[int, Any], dict[int, list[np.ndarray]]]:
    """``{obj_id: Mesh}`` in millimetres and ``{obj_id: symmetries}`` of the config's meshes."""
    from ..data.mesh import Mesh, load_mesh

    paths = [Path(p) for p in config.meshes or []]
    ids = _ids(paths, config.obj_ids)
    if len(set(ids)) != len(ids):
        raise ValueError(f"obj_ids: expected distinct ids, got {ids}")
    meshes = {}
    for i, p in zip(ids, paths, strict=True):
        m = load_mesh(p)
        v = np.asarray(m.vertices, dtype=np.float64)
        scale = mesh_unit_scale(p, float(np.ptp(v, axis=0).max()), config.mesh_unit)
        meshes[i] = m if scale == 1.0 else Mesh(v * scale, m.faces, m.colors)
    return meshes, _symmetries(paths, ids)


def mesh_source(config: TrainConfig):
    """The config's :class:`~kdfvote.data.object_crops.ObjectCrops`."""
    from ..data.object_crops import ObjectCrops
    from ..data.synth import LINEMOD_K
    from ..keypoints import pvnet_keypoints

    meshes, symmetries = read_meshes(config)
    kps = {i: pvnet_keypoints(m.vertices, n_fps=config.fps_keypoints) for i, m in meshes.items()}
    if config.camera is None:
        K = LINEMOD_K.copy()
    else:
        fx, fy, cx, cy = (float(v) for v in config.camera)
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    w, h = (int(v) for v in (config.image_size or (640, 480)))
    if config.distance is None:
        diameter = max(m.diameter for m in meshes.values())
        f = float(K[0, 0])
        distance = (f * diameter / (0.5 * min(w, h)), f * diameter / (0.15 * min(w, h)))
    else:
        distance = (float(config.distance[0]), float(config.distance[1]))
    return ObjectCrops(
        meshes,
        kps,
        config.dataset_size,
        size=config.input_size,
        K=K,
        image_size=(w, h),
        distance=distance,
        backgrounds=config.backgrounds,
        symmetries=symmetries,
        min_elevation_deg=float(config.min_elevation_deg),
        inplane_deg=float(config.inplane_deg),
        occluders=(int(config.occluders[0]), int(config.occluders[1])),
        distractors=(int(config.distractors[0]), int(config.distractors[1])),
        min_visib=float(config.min_visib),
        specular=(float(config.specular[0]), float(config.specular[1])),
        seed=config.seed,
    )
