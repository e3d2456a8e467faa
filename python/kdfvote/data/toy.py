"""The swab-stick toy set of KDFNet Sec. IV: a long thin object where direction voting fails.

A procedural nasopharyngeal swab (150 mm long: a 2.5 mm shaft and a 20 mm by 5 mm fibre tip),
four keypoints on its axis, the same translation in every image and rotations uniform on SO(3),
rendered on black with the Rust rasterizer. Each item also carries the ground-truth mask and the
"mask + keypoint occlusions" mask (small discs removed around the projected keypoints), the two
voter sets the paper compares.

Item ``i`` depends only on ``(seed, i)`` (its own ``np.random.default_rng([seed, i])``), not on
the order of access.
"""

from __future__ import annotations

from functools import cached_property
from typing import Literal

import numpy as np

from .._checks import is_int
from ..geometry import project, random_rotation
from ._batched import BatchRenderedDataset
from .mesh import Mesh
from .render import render_batch

__all__ = ["SWAB_KEYPOINTS", "SwabDataset", "random_rotation", "swab_mesh"]

#: Swab geometry (mm). The model frame has the swab's axis along +z, centred on the origin, the
#: fibre tip at +z.
SWAB_LENGTH = 150.0
SHAFT_RADIUS = 1.25
TIP_LENGTH = 20.0
TIP_RADIUS = 2.5
SHAFT_COLOR = (0.93, 0.93, 0.90)
TIP_COLOR = (0.93, 0.86, 0.68)

#: Four keypoints along the axis (mm): near the handle end, two on the shaft, in the tip.
SWAB_KEYPOINTS = np.array([[0, 0, -70.0], [0, 0, -25.0], [0, 0, 25.0], [0, 0, 66.0]])

#: Seeds of the standard splits (the paper: 30,000 training and 3,000 validation images).
SPLIT_SEEDS = {"train": 1000, "val": 2000}
SPLIT_SIZES = {"train": 30_000, "val": 3_000}


def _profile(n_shaft: int = 24, n_tip: int = 48) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(radius, z, is_tip) along the swab, from the handle pole to the tip pole."""
    z0, z1 = -SWAB_LENGTH / 2, SWAB_LENGTH / 2
    zt = z1 - TIP_LENGTH
    # rounded handle end: a quarter circle of the shaft radius
    a = np.linspace(0, np.pi / 2, 7)
    rs_parts = [SHAFT_RADIUS * np.sin(a)]
    zs_parts = [z0 + SHAFT_RADIUS * (1 - np.cos(a))]
    # shaft, with the break-point groove of real swabs ~80 mm from the tip end
    zs = np.linspace(z0 + SHAFT_RADIUS, zt, n_shaft)[1:]
    rs = np.full_like(zs, SHAFT_RADIUS)
    zg = z1 - 80.0
    rs -= 0.3 * np.exp(-(((zs - zg) / 0.6) ** 2))
    rs_parts.append(rs)
    zs_parts.append(zs)
    # fibre tip: swells to TIP_RADIUS within 4 mm, holds, closes with a rounded end
    s = np.linspace(0, 1, n_tip)[1:]
    zt_s = zt + s * TIP_LENGTH
    swell = np.clip((zt_s - zt) / 4.0, 0, 1)
    body = SHAFT_RADIUS + (TIP_RADIUS - SHAFT_RADIUS) * (3 * swell**2 - 2 * swell**3)
    end = np.sqrt(np.clip(1 - ((zt_s - (z1 - 5.0)) / 5.0) ** 2, 0, 1))
    rt = np.where(zt_s > z1 - 5.0, TIP_RADIUS * end, body)
    rs_parts.append(rt)
    zs_parts.append(zt_s)
    r, z = np.concatenate(rs_parts), np.concatenate(zs_parts)
    r[-1] = 0.0
    z[-1] = z1
    return r, z, z > zt + 0.5


def swab_mesh(segments: int = 24) -> Mesh:
    """The procedural swab as a closed surface of revolution with vertex colours (mm)."""
    r, z, tip = _profile()
    rng = np.random.default_rng(0)  # fixed: the fibre texture is part of the model
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    inner = np.arange(1, len(r) - 1)  # rings between the two poles
    rr = r[inner][:, None] * np.ones(segments)
    fibre = tip[inner][:, None] & (rr > SHAFT_RADIUS * 0.9)
    rr = np.where(fibre, rr * (1 + 0.06 * rng.standard_normal(rr.shape)), rr)
    ring = np.stack(
        [rr * np.cos(ang), rr * np.sin(ang), np.repeat(z[inner][:, None], segments, 1)], -1
    )
    verts = np.concatenate([[[0, 0, z[0]]], ring.reshape(-1, 3), [[0, 0, z[-1]]]])
    n_rings = len(inner)
    faces = []
    j = np.arange(segments)
    jn = (j + 1) % segments
    faces.append(np.stack([np.zeros(segments, int), 1 + jn, 1 + j], 1))  # handle pole fan
    for k in range(n_rings - 1):
        a, b = 1 + k * segments, 1 + (k + 1) * segments
        faces.append(np.stack([a + j, a + jn, b + jn], 1))
        faces.append(np.stack([a + j, b + jn, b + j], 1))
    last, top = 1 + (n_rings - 1) * segments, len(verts) - 1
    faces.append(np.stack([last + j, last + jn, np.full(segments, top)], 1))  # tip pole fan
    is_tip = np.concatenate([[False], np.repeat(tip[inner], segments), [True]])
    col = np.where(is_tip[:, None], TIP_COLOR, SHAFT_COLOR).astype(np.float32)
    shade = 1 + np.where(is_tip, 0.07, 0.015) * rng.standard_normal(len(verts))
    col = np.clip(col * shade[:, None], 0, 1).astype(np.float32)
    return Mesh(verts, np.concatenate(faces), col)


def occlude_at(mask: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """``mask`` with discs of ``radius`` px around each (x, y) point set to False."""
    h, w = mask.shape
    yy, xx = np.mgrid[0:h, 0:w]
    out = mask.astype(bool).copy()
    for x, y in np.asarray(points, dtype=np.float64):
        out &= (xx - x) ** 2 + (yy - y) ** 2 > radius**2
    return out


class SwabDataset(BatchRenderedDataset):
    """Rendered swab sticks: fixed translation, uniform random rotations, black background.

    Args:
        n: number of items.
        seed: item ``i`` is drawn from ``np.random.default_rng([seed, i])``.
        size: image width and height in pixels (the camera scales with it).
        distance: the fixed translation's z (mm); ``t = (0, 0, distance)``.
        occlusion_radius: radius (px) of the discs removed around the keypoints in
            ``mask_occluded``; default ``6 * size / 256``.

    Items are dicts: ``image`` (H, W, 3) uint8 RGB, ``mask`` and ``mask_occluded`` (H, W) bool,
    ``keypoints_2d`` (4, 2) float64 (x, y), ``K`` (3, 3), ``R`` (3, 3), ``t`` (3,) mm, ``bbox``
    (x, y, w, h) of the mask (BOP's convention, w = x_max - x_min), ``index``. ``keypoints_3d``
    (4, 3) and ``mesh`` are attributes.
    """

    iter_batch = 32

    def __init__(
        self,
        n: int,
        seed: int = 0,
        size: int = 256,
        *,
        distance: float = 300.0,
        occlusion_radius: float | None = None,
    ) -> None:
        if not is_int(n) or n < 0:
            raise ValueError(f"n: expected an int >= 0, got {n!r}")
        if not is_int(size) or size < 16:
            raise ValueError(f"size: expected an int >= 16, got {size!r}")
        if not distance > SWAB_LENGTH / 2 + 10:
            raise ValueError(f"distance: expected > {SWAB_LENGTH / 2 + 10} mm, got {distance!r}")
        self.n, self.seed, self.size = int(n), int(seed), int(size)
        self.distance = float(distance)
        # 460 px focal length at 256 px and 300 mm: the swab spans up to ~90% of the image
        f = 460.0 * self.size / 256 * self.distance / 300.0
        c = (self.size - 1) / 2.0
        self.K = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])
        self.t = np.array([0.0, 0.0, self.distance])
        self.occlusion_radius = (
            6.0 * self.size / 256 if occlusion_radius is None else float(occlusion_radius)
        )
        self.keypoints_3d = SWAB_KEYPOINTS.copy()
        self.light = (0.35, -0.55, -0.75)
        self.ambient = 0.35

    @classmethod
    def split(cls, name: Literal["train", "val"], n: int | None = None, **kwargs) -> SwabDataset:
        """The standard split ``"train"`` (30,000 items) or ``"val"`` (3,000), distinct seeds."""
        if name not in SPLIT_SEEDS:
            raise ValueError(f"name: expected 'train' or 'val', got {name!r}")
        return cls(SPLIT_SIZES[name] if n is None else n, seed=SPLIT_SEEDS[name], **kwargs)

    @cached_property
    def mesh(self) -> Mesh:
        return swab_mesh()

    def rotation(self, i: int) -> np.ndarray:
        """Item ``i``'s rotation (uniform on SO(3)), without rendering."""
        return random_rotation(np.random.default_rng([self.seed, self._index(i)]))

    def items(self, indices) -> list[dict]:
        """Several items rendered in one parallel call (same result as indexing one by one)."""
        idx = [self._index(i) for i in indices]
        Rs = [self.rotation(i) for i in idx]
        frames = render_batch(
            self.mesh,
            [[(R, self.t)] for R in Rs],
            self.K,
            self.size,
            self.size,
            light=self.light,
            ambient=self.ambient,
        )
        out = []
        for i, R, fr in zip(idx, Rs, frames, strict=True):
            kp = project(self.keypoints_3d, self.K, R, self.t)
            mask = fr.mask(0)
            ys, xs = np.nonzero(mask)
            bbox = (
                np.array(
                    [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1], float
                )
                if len(xs)
                else np.zeros(4)
            )
            out.append(
                {
                    "image": fr.rgb.copy(),
                    "mask": mask,
                    "mask_occluded": occlude_at(mask, kp, self.occlusion_radius),
                    "keypoints_2d": kp,
                    "K": self.K.copy(),
                    "R": R,
                    "t": self.t.copy(),
                    "bbox": bbox,
                    "index": i,
                }
            )
        return out

    def __repr__(self) -> str:
        return f"SwabDataset(n={self.n}, seed={self.seed}, size={self.size})"
