"""Synthetic training images for BOP objects: rendered models over procedural backgrounds.

This is how kdfvote trains for a real dataset such as LM-O without its training images: the
object's mesh at a random pose (distance in the dataset's range, a view from the upper hemisphere
of the model frame, a random in-plane rotation, roughly centred with jitter), lit from a random
direction, with other meshes in front of it as occluders, composited over a procedural background
(smooth noise, gradients, random shapes and colours). Items are the BOP reader's dicts plus
``keypoints_2d`` for the given ``keypoints_3d``.

Item ``i`` depends only on ``(seed, obj_id, i)`` (its own ``np.random.default_rng``).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._checks import is_int
from ..geometry import project, random_rotation
from ._batched import BatchRenderedDataset
from .mesh import Mesh
from .render import render_batch

__all__ = ["LINEMOD_K", "SynthDataset", "procedural_background", "sample_pose"]

#: The LINEMOD / LM-O camera, used when no K is given.
LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def _cv2():
    import cv2

    return cv2


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def sample_pose(
    rng: np.random.Generator,
    K: np.ndarray,
    size: tuple[int, int],
    distance: tuple[float, float],
    *,
    min_elevation_deg: float = 0.0,
    inplane_deg: float = 180.0,
    jitter: float = 0.1,
) -> tuple[np.ndarray, np.ndarray]:
    """A model-to-camera pose (R, t) viewing the model origin from its upper hemisphere.

    The camera sits in direction ``v`` (uniform on the cap of elevation >= ``min_elevation_deg``
    above the model's x-y plane) looking at the origin with the model's +z pointing up in the
    image, then turns by an in-plane angle uniform in ``[-inplane_deg, inplane_deg]``. The origin
    projects to the image centre shifted by up to ``jitter`` of the image size, at depth uniform
    in ``distance`` (mm).
    """
    w, h = size
    zmin = math.sin(math.radians(min_elevation_deg))
    vz = rng.uniform(zmin, 1.0)
    az = rng.uniform(0, 2 * math.pi)
    s = math.sqrt(max(0.0, 1 - vz * vz))
    v = np.array([s * math.cos(az), s * math.sin(az), vz])  # model origin -> camera
    zc = -v
    up = np.array([0.0, 0.0, 1.0]) if abs(vz) < 0.999 else np.array([0.0, 1.0, 0.0])
    xc = _unit(np.cross(zc, up))
    yc = np.cross(zc, xc)  # model +z maps to image "up" (-y)
    R = np.stack([xc, yc, zc])
    a = math.radians(rng.uniform(-inplane_deg, inplane_deg))
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    R = Rz @ R
    d = rng.uniform(*distance)
    u = (w - 1) / 2 + rng.uniform(-jitter, jitter) * w
    vv = (h - 1) / 2 + rng.uniform(-jitter, jitter) * h
    ray = np.linalg.solve(K, np.array([u, vv, 1.0]))
    t = ray * (d / ray[2])
    return R, t


def procedural_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A random (H, W, 3) uint8 RGB clutter image: noise, gradients, shapes, colours."""
    cv2 = _cv2()
    kind = rng.integers(3)
    if kind == 0:  # multi-octave smooth noise
        img = np.zeros((height, width, 3), np.float32)
        amp = 1.0
        for cells in (2, 5, 11, 23):
            small = rng.uniform(0, 1, (cells, cells, 3)).astype(np.float32)
            img += amp * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
            amp *= 0.55
        img -= img.min()
        img *= rng.uniform(150, 255) / max(float(img.max()), 1e-6)
    else:  # linear or radial gradient between two colours
        c0, c1 = rng.uniform(0, 255, 3), rng.uniform(0, 255, 3)
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        if kind == 1:
            a = rng.uniform(0, 2 * np.pi)
            g = np.cos(a) * xx / width + np.sin(a) * yy / height
        else:
            cx, cy = rng.uniform(0, width), rng.uniform(0, height)
            g = np.hypot(xx - cx, yy - cy) / max(width, height)
        g = (g - g.min()) / max(float(np.ptp(g)), 1e-6)
        img = c0 + g[..., None] * (c1 - c0)
    img = np.ascontiguousarray(img, dtype=np.float32)
    for _ in range(int(rng.integers(5, 30))):
        color = tuple(float(c) for c in rng.uniform(0, 255, 3))
        shape = rng.integers(4)
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        r = int(rng.integers(4, max(5, min(width, height) // 4)))
        if shape == 0:
            cv2.circle(img, (x, y), r, color, -1, cv2.LINE_AA)
        elif shape == 1:
            x2, y2 = x + int(rng.integers(-2 * r, 2 * r)), y + int(rng.integers(-2 * r, 2 * r))
            cv2.rectangle(img, (x, y), (x2, y2), color, -1)
        elif shape == 2:
            pts = np.array([x, y]) + rng.integers(-r, r + 1, size=(int(rng.integers(3, 7)), 2))
            cv2.fillPoly(img, [pts.astype(np.int32)], color, cv2.LINE_AA)
        else:
            x2, y2 = int(rng.integers(0, width)), int(rng.integers(0, height))
            cv2.line(img, (x, y), (x2, y2), color, int(rng.integers(1, 6)), cv2.LINE_AA)
    if rng.random() < 0.5:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(rng.uniform(2, 12))
    if rng.random() < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(0.5, 2.0)))
    return np.clip(img, 0, 255).astype(np.uint8)


def _model_ids(source: Any) -> list[int]:
    if isinstance(source, Mapping):
        return sorted(int(k) for k in source)
    d = source.models_dir
    ids = []
    for p in d.glob("obj_*.ply"):
        m = re.fullmatch(r"obj_(\d+)\.ply", p.name)
        if m:
            ids.append(int(m.group(1)))
    return sorted(ids)


class SynthDataset(BatchRenderedDataset):
    """Rendered training items for one BOP object.

    Args:
        source: a :class:`~kdfvote.data.bop.BOPDataset` or the root folder of one (meshes from
            its ``models/``; the distance range from its annotated ``t`` of ``obj_id`` and K from
            its first frame unless given), or a mapping ``{obj_id: Mesh}``.
        obj_id: the object to render.
        n: number of items.
        keypoints_3d: (K, 3) model points (mm) projected into ``keypoints_2d``; None = no key.
        seed: item ``i`` uses ``np.random.default_rng([seed, obj_id, i])``.
        width, height: image size.
        size: alternative to width/height: an int (square) or (W, H). When it is given and ``K``
            is not, K is the source's with the principal point moved to the new image centre.
        K: (3, 3) intrinsics (default: the BOP source's, else :data:`LINEMOD_K`).
        distance: (min, max) camera z of the model origin, mm (default: from the source's
            annotated translations of ``obj_id``, else required).
        occluders: (min, max) number of other meshes placed in front of the object.
        occluder_ids: meshes used as occluders (default: every other model of the source).
        min_elevation_deg, inplane_deg, jitter: see :func:`sample_pose`.
        min_visib: resample (deterministically) a pose whose visible fraction is below this.

    Items: ``image`` (H, W, 3) uint8, ``K``, ``R``, ``t`` (mm), ``obj_id``, ``scene_id`` (-1),
    ``im_id`` (= index), ``gt_id`` (0), ``mask``, ``mask_visib`` (H, W) bool, ``bbox`` (x, y, w,
    h) of ``mask`` (BOP convention), ``visib_fract``, ``keypoints_2d`` (K, 2) when
    ``keypoints_3d`` is given, ``index``.
    """

    def __init__(
        self,
        source: Any,
        obj_id: int,
        n: int,
        *,
        keypoints_3d: np.ndarray | None = None,
        seed: int = 0,
        width: int = 640,
        height: int = 480,
        size: int | tuple[int, int] | None = None,
        K: np.ndarray | None = None,
        distance: tuple[float, float] | None = None,
        occluders: tuple[int, int] = (0, 3),
        occluder_ids: Sequence[int] | None = None,
        min_elevation_deg: float = 0.0,
        inplane_deg: float = 180.0,
        jitter: float = 0.1,
        min_visib: float = 0.3,
    ) -> None:
        if isinstance(source, (str, os.PathLike)):
            from .bop import BOPDataset

            source = BOPDataset(source, obj_ids=[int(obj_id)])
        self.source = source
        self.obj_id = int(obj_id)
        if not is_int(n) or n < 0:
            raise ValueError(f"n: expected an int >= 0, got {n!r}")
        self.n, self.seed = int(n), int(seed)
        if size is not None:
            if isinstance(size, (int, np.integer)):
                width = height = int(size)
            else:
                width, height = (int(v) for v in size)
        self.width, self.height = int(width), int(height)
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"width, height: expected positive sizes, got {width}, {height}")
        ids = _model_ids(source)
        if self.obj_id not in ids:
            raise ValueError(f"obj_id: {obj_id} not among the source's models {ids}")
        self.keypoints_3d = None
        if keypoints_3d is not None:
            kp = np.asarray(keypoints_3d, dtype=np.float64)
            if kp.ndim != 2 or kp.shape[1] != 3:
                raise ValueError(f"keypoints_3d: expected shape (K, 3), got {kp.shape}")
            self.keypoints_3d = kp
        if K is None:
            K = self._source_K()
            if size is not None:
                K[0, 2], K[1, 2] = (self.width - 1) / 2, (self.height - 1) / 2
        self.K = np.asarray(K, dtype=np.float64)
        if self.K.shape != (3, 3):
            raise ValueError(f"K: expected shape (3, 3), got {self.K.shape}")
        if distance is None:
            distance = self._source_distance()
        lo, hi = (float(d) for d in distance)
        if not 0 < lo <= hi:
            raise ValueError(f"distance: expected 0 < min <= max (mm), got {distance!r}")
        self.distance = (lo, hi)
        o_lo, o_hi = (int(v) for v in occluders)
        if not 0 <= o_lo <= o_hi:
            raise ValueError(f"occluders: expected 0 <= min <= max, got {occluders!r}")
        self.occluders = (o_lo, o_hi)
        self.occluder_ids = (
            [i for i in ids if i != self.obj_id]
            if occluder_ids is None
            else [int(i) for i in occluder_ids]
        )
        for i in self.occluder_ids:
            if i not in ids:
                raise ValueError(f"occluder_ids: {i} not among the source's models {ids}")
        if o_hi > 0 and not self.occluder_ids:
            raise ValueError("occluder_ids: no other mesh to occlude with; set occluders=(0, 0)")
        self.pose_kwargs = {
            "min_elevation_deg": float(min_elevation_deg),
            "inplane_deg": float(inplane_deg),
            "jitter": float(jitter),
        }
        self.min_visib = float(min_visib)
        # meshes are indexed target first, then occluders
        self._mesh_ids = [self.obj_id, *self.occluder_ids]

    def _source_K(self) -> np.ndarray:
        if hasattr(self.source, "frames") and self.source.frames:
            return self.source.camera(*self.source.frames[0]).copy()
        return LINEMOD_K.copy()

    def _source_distance(self) -> tuple[float, float]:
        if not hasattr(self.source, "key"):
            raise ValueError("distance: required when the source is not a BOPDataset")
        z = [
            self.source.annotation(*self.source.key(i))["t"][2]
            for i in range(len(self.source))
            if self.source.annotation(*self.source.key(i))["obj_id"] == self.obj_id
        ]
        if not z:
            raise ValueError(f"distance: the source has no annotation of obj_id {self.obj_id}")
        return float(min(z)), float(max(z))

    def mesh(self, obj_id: int) -> Mesh:
        if isinstance(self.source, Mapping):
            return self.source[obj_id]
        return self.source.mesh(obj_id)

    def _scene(self, rng: np.random.Generator) -> dict:
        """Draw one scene: target pose, occluders, light."""
        size = (self.width, self.height)
        R, t = sample_pose(rng, self.K, size, self.distance, **self.pose_kwargs)
        n_occ = int(rng.integers(self.occluders[0], self.occluders[1] + 1))
        poses, ids = [(R, t)], [0]
        colors: list[tuple[float, ...] | None] = [None]
        centre = self.K @ t
        centre = centre[:2] / centre[2]
        for _ in range(n_occ):
            j = int(rng.integers(len(self.occluder_ids)))
            zo = t[2] * rng.uniform(0.55, 0.9)
            # aim near the target's projection, so that it overlaps part of it
            off = rng.normal(0, 0.12, 2) * min(size)
            ray = np.linalg.solve(self.K, np.array([*(centre + off), 1.0]))
            poses.append((random_rotation(rng), ray * (zo / ray[2])))
            ids.append(1 + j)
            own = rng.random() < 0.6
            colors.append(None if own else tuple(float(c) for c in rng.uniform(0.1, 1.0, 3)))
        el = math.radians(rng.uniform(20, 90))
        az = rng.uniform(0, 2 * math.pi)
        light = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el))
        return {
            "R": R,
            "t": t,
            "poses": poses,
            "ids": ids,
            "colors": colors,
            "light": light,
            "ambient": float(rng.uniform(0.2, 0.5)),
        }

    def items(self, indices) -> list[dict]:
        """Several items, each rendered (scene + object alone) in one parallel call."""
        idx = [self._index(i) for i in indices]
        out = []
        for i in idx:
            rng = np.random.default_rng([self.seed, self.obj_id, i])
            for attempt in range(20):
                sc = self._scene(rng)
                used = list(dict.fromkeys(sc["ids"]))  # only the meshes in this scene
                meshes = [self.mesh(self._mesh_ids[j]) for j in used]
                scene, alone = render_batch(
                    meshes,
                    [sc["poses"], [sc["poses"][0]]],
                    self.K,
                    self.width,
                    self.height,
                    mesh_ids=[[used.index(j) for j in sc["ids"]], [0]],
                    colors=[sc["colors"], [None]],
                    light=sc["light"],
                    ambient=sc["ambient"],
                )
                mask = alone.mask(0)
                visib = scene.mask(0)
                n_all = int(mask.sum())
                frac = visib.sum() / n_all if n_all else 0.0
                if n_all and (frac >= self.min_visib or attempt == 19):
                    break
            bg = procedural_background(rng, self.width, self.height)
            image = np.where(scene.foreground[..., None], scene.rgb, bg)
            ys, xs = np.nonzero(mask)
            bbox = (
                np.array([xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()], float)
                if len(xs)
                else np.array([-1.0, -1.0, 0.0, 0.0])
            )
            item = {
                "image": image,
                "K": self.K.copy(),
                "R": sc["R"],
                "t": sc["t"],
                "obj_id": self.obj_id,
                "scene_id": -1,
                "im_id": i,
                "gt_id": 0,
                "mask": mask,
                "mask_visib": visib,
                "bbox": bbox,
                "visib_fract": float(frac),
                "index": i,
            }
            if self.keypoints_3d is not None:
                item["keypoints_2d"] = project(self.keypoints_3d, self.K, sc["R"], sc["t"])
            out.append(item)
        return out

    def __repr__(self) -> str:
        return (
            f"SynthDataset(obj_id={self.obj_id}, n={self.n}, seed={self.seed}, "
            f"{self.width}x{self.height}, distance={self.distance})"
        )
