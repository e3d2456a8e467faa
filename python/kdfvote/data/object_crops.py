"""Training crops rendered from meshes alone: several objects, real photographs behind them.

:class:`ObjectCrops` is how kdfvote trains a network for real objects without a single real
training image (``kdfvote train --mesh``, the shipped LM-O model). Item ``i`` shows object
``obj_ids[i % O]`` (so every batch mixes the objects evenly):

1. **Pose**, from stated ranges, never from a test set's annotations: the camera looks at the
   model origin from the upper hemisphere of the model frame (elevation ``min_elevation_deg``
   to 90),
   with an in-plane turn of up to ``inplane_deg``, at a depth uniform in ``distance`` (model
   units), the origin projecting anywhere within ``jitter`` of the centre of the full
   ``image_size`` camera image. An object with discrete symmetries gets the symmetric copy of its
   pose closest to the identity, so that one appearance always has one set of keypoints.
2. **Crop**: the window that :func:`kdfvote.data.augment.crop_around` would cut around the
   object's projected box (side ``max(w, h)`` times a scale in ``scale_range``, centre shifted by
   up to ``crop_jitter``), rendered directly at ``size`` x ``size`` through the crop's camera
   ``K' = A K``: a sharp render at the network's resolution, at a tenth of a full frame's cost.
   With ``box="visible"`` (the default) a partly hidden object's crop is then cut the same way
   around the box of its visible pixels, as a detector (or ``bbox_visib``) boxes it at test time,
   and the same scene rendered again through it.
3. **Clutter**: 0-2 other meshes in front of the object (occluders, 0.7-0.95 of its depth, aimed
   near it), 0-3 beside and behind it (distractors), each in its own colours or a random flat
   colour, and sometimes a random shape painted over everything (an occluder of no class): of a
   flat colour or, half of the time with photographs, of a window of one (a textured thing in
   front).
4. **Light and camera**: a random light direction and ambient level, a white highlight of a
   strength drawn from ``specular`` (Blinn-Phong, exponent log-uniform in 8-128; off by default)
   as glossy plastic and metal show one, a colour gain per object,
   then the window composited over a background (:func:`kdfvote.data.backgrounds.
   random_background`: real photographs from ``backgrounds``, else procedural clutter) and
   :func:`kdfvote.data.augment.photometric` by the training set.

Items: ``image`` (size, size, 3) uint8, ``mask`` (size, size) bool (the object's visible pixels),
``amodal`` (size, size) bool (its whole silhouette, the hidden parts included),
``seg`` (size, size) int64 (0 background, ``o + 1`` object ``o``'s visible pixels, any object),
``keypoints_2d`` (K, 2) in the crop, ``K`` (the crop's camera), ``R``, ``t``, ``obj_id``,
``obj_index``, ``bbox`` (x, y, w, h of ``mask``), ``visib_fract``, ``crop`` (the (2, 3) affine from
the full image to the crop), ``index``. Item ``i`` depends only on ``(seed, i)``;
:meth:`ObjectCrops.draw` gives epoch ``e``'s item ``i``, a new scene each epoch (training draws
through it: a few thousand fixed poses are learnt by heart, see docs/training.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._checks import _check_int, is_int
from ..geometry import project, random_rotation
from .backgrounds import PhotoBackgrounds, random_background
from .mesh import Mesh
from .render import render_batch
from .synth import LINEMOD_K, sample_pose

__all__ = ["ObjectCrops", "canonical_rotation", "cluster_vertices"]


def cluster_vertices(mesh: Mesh, cells: int = 48) -> Mesh:
    """A coarser copy of ``mesh`` for rendering small crops: vertices merged per cell of a grid
    ``cells`` cells across the mesh's largest extent (positions and colours averaged), faces
    that collapse dropped.

    Scanned meshes carry far more faces than a 128 px crop can show (LM-O's can: 45 666), and
    the rasterizer's cost grows with the faces; at 48 cells the can keeps about a fifth of its
    faces and its silhouette in a 128 px crop (mask IoU 0.99 against the full mesh).
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    lo = v.min(axis=0)
    step = max(float((v.max(axis=0) - lo).max()) / cells, 1e-12)
    keys = np.floor((v - lo) / step).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    n = len(counts)
    verts = np.zeros((n, 3))
    np.add.at(verts, inverse, v)
    verts /= counts[:, None]
    colors = None
    if mesh.colors is not None:
        colors = np.zeros((n, 3))
        np.add.at(colors, inverse, np.asarray(mesh.colors, dtype=np.float64))
        colors = (colors / counts[:, None]).astype(np.float32)
    f = inverse[np.asarray(mesh.faces)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = np.unique(f[keep], axis=0)
    return Mesh(verts.astype(np.float32), f.astype(np.int64), colors)


def canonical_rotation(R: np.ndarray, symmetries: Sequence[np.ndarray]) -> np.ndarray:
    """The rotation among ``R @ S`` (S the symmetries' rotations, identity included) with the
    largest trace: the symmetric copy of the pose closest to the identity.

    A (4, 4) symmetry's translation is ignored: for BOP's discrete symmetries it is the small
    offset that keeps the model in place, and the keypoints' projection follows the rotation.
    """
    best, best_tr = R, float(np.trace(R))
    for S in symmetries:
        Rs = R @ np.asarray(S, dtype=np.float64)[:3, :3]
        tr = float(np.trace(Rs))
        if tr > best_tr + 1e-9:
            best, best_tr = Rs, tr
    return best


def _pair(v: Any, arg: str, *, integer: bool = False, positive: bool = False) -> tuple:
    try:
        lo, hi = v
    except (TypeError, ValueError):
        raise ValueError(f"{arg}: expected (min, max), got {v!r}") from None
    if integer:
        lo, hi = _check_int(arg, lo, 0), _check_int(arg, hi, 0)
    else:
        lo, hi = float(lo), float(hi)
    bad = not (lo <= hi) or (positive and lo <= 0) or (not positive and lo < 0)
    if bad or not (math.isfinite(lo) and math.isfinite(hi)):
        floor = "0 <" if positive else "0 <="
        raise ValueError(f"{arg}: expected {floor} min <= max, got {v!r}")
    return lo, hi


class ObjectCrops:
    """Rendered training crops of several meshes (see the module docstring).

    Args:
        meshes: ``{obj_id: Mesh}`` in one unit (BOP: millimetres).
        keypoints_3d: ``{obj_id: (K, 3)}`` model points, the same K for every object.
        n: number of items.
        size: side of the square crops (the network's input).
        K: (3, 3) intrinsics of the full camera image (default :data:`LINEMOD_K`).
        image_size: (W, H) of the full camera image.
        distance: (min, max) depth of the model origin, in the meshes' unit.
        backgrounds: a folder of photographs (or a :class:`PhotoBackgrounds`); None: procedural.
        symmetries: ``{obj_id: [(4, 4) or (3, 3), ...]}`` discrete symmetries (BOP's
            ``symmetries_discrete``).
        occluders, distractors: (min, max) counts of other meshes in front / around.
        min_elevation_deg: lowest camera elevation above the model's x-y plane (up to 90).
        inplane_deg, jitter: see :func:`kdfvote.data.synth.sample_pose`.
        scale_range, crop_jitter: the crop's enlargement of the box and its centre's shift.
        min_visib: resample a scene where less of the object than this is visible.
        specular: (min, max) strength of the scene's highlight in [0, 1], drawn with its exponent
            for every scene when max > 0, from a stream of its own: a seed's scenes are the same
            with highlights or without (the default (0, 0), Lambert alone).
        box: what the crop is cut around: "visible", the box of the object's visible pixels
            (what a detector reports, and BOP's ``bbox_visib`` that ``kdfvote eval --boxes gt``
            uses; the scene is rendered again through the tighter crop), or "object", the
            projected box of the whole model.
        seed: item ``i`` uses ``np.random.default_rng([seed, i])`` (epoch ``e > 0`` of
            :meth:`draw`: ``[seed, i, e]``).
    """

    def __init__(
        self,
        meshes: Mapping[int, Mesh],
        keypoints_3d: Mapping[int, Any],
        n: int,
        *,
        size: int = 128,
        K: Any = None,
        image_size: tuple[int, int] = (640, 480),
        distance: tuple[float, float] = (500.0, 1300.0),
        backgrounds: str | PhotoBackgrounds | None = None,
        symmetries: Mapping[int, Sequence[Any]] | None = None,
        occluders: tuple[int, int] = (0, 2),
        distractors: tuple[int, int] = (0, 3),
        min_elevation_deg: float = 0.0,
        inplane_deg: float = 180.0,
        jitter: float = 0.35,
        scale_range: tuple[float, float] = (1.1, 1.5),
        crop_jitter: float = 0.15,
        min_visib: float = 0.3,
        specular: tuple[float, float] = (0.0, 0.0),
        box: str = "visible",
        seed: int = 0,
    ) -> None:
        if not isinstance(meshes, Mapping) or not meshes:
            raise ValueError("meshes: expected a non-empty mapping {obj_id: Mesh}")
        self.obj_ids = sorted(int(i) for i in meshes)
        self.meshes = {int(i): m for i, m in meshes.items()}
        if sorted(int(i) for i in keypoints_3d) != self.obj_ids:
            raise ValueError(f"keypoints_3d: expected one (K, 3) array for each of {self.obj_ids}")
        kps = {int(i): np.asarray(v, dtype=np.float64) for i, v in keypoints_3d.items()}
        shapes = {v.shape for v in kps.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2 or next(iter(shapes))[1] != 3:
            raise ValueError(f"keypoints_3d: expected (K, 3) arrays of one K, got {shapes}")
        if not all(np.isfinite(v).all() for v in kps.values()):
            raise ValueError("keypoints_3d: expected finite coordinates")
        self._kp = kps
        self.n = _check_int("n", n, 0)
        self.size = _check_int("size", size, 16)
        self.K = np.array(LINEMOD_K if K is None else K, dtype=np.float64)
        if self.K.shape != (3, 3) or not np.isfinite(self.K).all():
            raise ValueError(f"K: expected a finite (3, 3) matrix, got shape {self.K.shape}")
        w, h = (_check_int("image_size", v, 1) for v in image_size)
        self.image_size = (w, h)
        self.distance = _pair(distance, "distance", positive=True)
        self.occluders = _pair(occluders, "occluders", integer=True)
        self.distractors = _pair(distractors, "distractors", integer=True)
        self.min_elevation_deg = float(min_elevation_deg)
        if not -90.0 <= self.min_elevation_deg <= 90.0:
            raise ValueError(
                f"min_elevation_deg: expected a value in [-90, 90], got {min_elevation_deg!r}"
            )
        self.scale_range = _pair(scale_range, "scale_range", positive=True)
        self.inplane_deg, self.jitter = float(inplane_deg), float(jitter)
        self.crop_jitter, self.min_visib = float(crop_jitter), float(min_visib)
        self.specular = _pair(specular, "specular")
        if self.specular[1] > 1.0:
            raise ValueError(f"specular: expected 0 <= min <= max <= 1, got {specular!r}")
        if box not in ("visible", "object"):
            raise ValueError(f"box: expected 'visible' or 'object', got {box!r}")
        self.box = box
        self.seed = _check_int("seed", seed, 0)
        if isinstance(backgrounds, PhotoBackgrounds) or backgrounds is None:
            self.photos = backgrounds
        else:
            self.photos = PhotoBackgrounds(backgrounds)
        self.symmetries = {int(k): list(v) for k, v in (symmetries or {}).items()}
        # a few hundred vertices give the projected box to a pixel
        self._box_points = {
            i: m.vertices[:: max(1, len(m.vertices) // 400)].astype(np.float64)
            for i, m in self.meshes.items()
        }
        self._mesh_list = [cluster_vertices(self.meshes[i]) for i in self.obj_ids]

    # ---------------------------------------------------------------------------- the dataset
    @property
    def keypoints_3d(self) -> np.ndarray:
        """(O, K, 3): every object's keypoints, in :attr:`obj_ids` order."""
        return np.stack([self._kp[i] for i in self.obj_ids])

    @property
    def object_name(self) -> str:
        return "+".join(f"obj_{i:06d}" for i in self.obj_ids)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.draw(index)

    def draw(self, index: int, epoch: int = 0) -> dict[str, Any]:
        """Item ``index`` of epoch ``epoch``: epoch 0 is ``self[index]``, every later epoch renders
        a new scene in its place (an epoch is ``n`` renders, never the same ``n`` again)."""
        if not is_int(index):
            raise TypeError(f"index: expected an integer, got {type(index).__name__}")
        e = _check_int("epoch", epoch, 0)
        i = int(index)
        if i < 0:
            i += self.n
        if not 0 <= i < self.n:
            raise IndexError(f"index: {index} out of range for {self.n} items")
        key = [self.seed, i] if e == 0 else [self.seed, i, e]
        # the highlights draw from a stream of their own: a scene is the same with them or without
        shine = np.random.default_rng([*key, 2**32]) if self.specular[1] > 0 else None
        return self._item(i, np.random.default_rng(key), shine)

    # --------------------------------------------------------------------------------- scenes
    def _pose(self, rng: np.random.Generator, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
        R, t = sample_pose(
            rng,
            self.K,
            self.image_size,
            self.distance,
            min_elevation_deg=self.min_elevation_deg,
            inplane_deg=self.inplane_deg,
            jitter=self.jitter,
        )
        if obj_id in self.symmetries:
            R = canonical_rotation(R, self.symmetries[obj_id])
        return R, t

    def _crop(self, rng: np.random.Generator, obj_id: int, R: np.ndarray, t: np.ndarray):
        """The (2, 3) affine full image -> crop, as crop_around draws it around the object's
        projected box, and the draw (scale, shift) for :func:`_crop_around`."""
        uv = project(self._box_points[obj_id], self.K, R, t)
        (x0, y0), (x1, y1) = uv.min(axis=0), uv.max(axis=0)
        draw = (
            float(rng.uniform(*self.scale_range)),
            rng.uniform(-self.crop_jitter, self.crop_jitter, 2),
        )
        return _crop_around((x0, y0, x1, y1), draw, self.size), draw

    def _others(self, rng, o: int, t, Kc) -> tuple[list, list[int], list]:
        """Occluders in front of the object and distractors around it: poses, mesh indices,
        colours (None = the mesh's own)."""
        poses, ids, colors = [], [], []
        others = [j for j in range(len(self.obj_ids)) if j != o] or [o]
        centre = Kc @ t
        centre = centre[:2] / centre[2]
        n_occ = int(rng.integers(self.occluders[0], self.occluders[1] + 1))
        n_dis = int(rng.integers(self.distractors[0], self.distractors[1] + 1))
        for k in range(n_occ + n_dis):
            occluder = k < n_occ
            z = t[2] * (rng.uniform(0.7, 0.95) if occluder else rng.uniform(0.95, 1.4))
            spread = 0.45 if occluder else 0.7
            uv = centre + rng.normal(0, spread, 2) * self.size
            ray = np.linalg.solve(Kc, np.array([*uv, 1.0]))
            poses.append((random_rotation(rng), ray * (z / ray[2])))
            ids.append(int(others[int(rng.integers(len(others)))]))
            flat = rng.random() < 0.4
            colors.append(tuple(float(c) for c in rng.uniform(0.05, 1.0, 3)) if flat else None)
        return poses, ids, colors

    def _scene(self, rng, o: int, t, Kc, clutter: bool, shine=None) -> dict[str, Any]:
        """What is drawn around the object: the others (camera-frame poses) and the light."""
        poses, ids, colors = self._others(rng, o, t, Kc) if clutter else ([], [], [])
        el = math.radians(rng.uniform(15, 90))
        az = rng.uniform(0, 2 * math.pi)
        light = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el))
        scene = {"poses": poses, "ids": ids, "colors": colors, "light": light,
                 "ambient": float(rng.uniform(0.15, 0.6)),
                 "specular": 0.0, "shininess": 32.0}  # fmt: skip
        if shine is not None:
            scene["specular"] = float(shine.uniform(*self.specular))
            scene["shininess"] = float(np.exp(shine.uniform(math.log(8.0), math.log(128.0))))
        return scene

    def _render(self, o: int, R, t, A, scene: dict[str, Any]):
        """The scene and the object alone through the crop ``A``'s camera."""
        Kc = np.vstack([A, [0.0, 0.0, 1.0]]) @ self.K
        ids = [o, *scene["ids"]]
        both, alone = render_batch(
            self._mesh_list,
            [[(R, t), *scene["poses"]], [(R, t)]],
            Kc,
            self.size,
            self.size,
            mesh_ids=[ids, [o]],
            colors=[[None, *scene["colors"]], [None]],
            light=scene["light"],
            ambient=scene["ambient"],
            specular=scene["specular"],
            shininess=scene["shininess"],
            num_threads=1,
        )
        return Kc, both, alone, ids

    def _item(self, i: int, rng: np.random.Generator, shine=None) -> dict[str, Any]:
        o = i % len(self.obj_ids)
        obj_id = self.obj_ids[o]
        for attempt in range(10):
            R, t = self._pose(rng, obj_id)
            A, draw = self._crop(rng, obj_id, R, t)
            Kc = np.vstack([A, [0.0, 0.0, 1.0]]) @ self.K
            # the last tries without clutter, so that the object is seen
            setting = self._scene(rng, o, t, Kc, clutter=attempt < 5, shine=shine)
            Kc, scene, alone, classes = self._render(o, R, t, A, setting)
            n_all = int(alone.mask(0).sum())
            frac = scene.mask(0).sum() / n_all if n_all else 0.0
            if n_all and frac >= self.min_visib:
                break
        if self.box == "visible" and frac < 1.0:
            # a detector boxes what it sees: cut the crop around the visible part, same scene
            seen, whole = _visible_box(scene.mask(0), A), _visible_box(alone.mask(0), A)
            if seen is not None and whole is not None and not np.allclose(seen, whole, atol=0.5):
                A = _crop_around(seen, draw, self.size)
                Kc, scene, alone, classes = self._render(o, R, t, A, setting)
        seg = np.zeros((self.size, self.size), np.int64)
        rgb = scene.rgb.astype(np.float32)
        for k, c in enumerate(classes):  # instance k + 1 is mesh classes[k]
            m = scene.instance == k + 1
            seg[m] = c + 1
            gain = rng.uniform(0.7, 1.3) * rng.uniform(0.9, 1.1, 3)
            rgb[m] *= gain.astype(np.float32)
        image = np.where(
            scene.foreground[..., None],
            np.clip(rgb, 0, 255).astype(np.uint8),
            random_background(rng, self.size, self.size, self.photos),
        )
        mask = scene.mask(0).copy()
        if rng.random() < 0.3:
            image, covered = _paint_shape(rng, image, self.photos)
            mask &= ~covered
            seg[covered] = 0
        ys, xs = np.nonzero(mask)
        bbox = (
            np.array([xs.min(), ys.min(), np.ptp(xs), np.ptp(ys)], float)
            if len(xs)
            else np.array([-1.0, -1.0, 0.0, 0.0])
        )
        return {
            "image": image,
            "mask": mask,
            "amodal": alone.mask(0),
            "seg": seg,
            "keypoints_2d": project(self._kp[obj_id], Kc, R, t),
            "K": Kc,
            "R": R,
            "t": t,
            "obj_id": obj_id,
            "obj_index": o,
            "bbox": bbox,
            "visib_fract": float(frac),
            "crop": A,
            "index": i,
        }

    def __repr__(self) -> str:
        bg = "procedural" if self.photos is None else f"{len(self.photos)} photos"
        return (
            f"ObjectCrops(obj_ids={self.obj_ids}, n={self.n}, size={self.size}, "
            f"distance={self.distance}, backgrounds={bg}, box={self.box!r}, seed={self.seed})"
        )


def _crop_around(box, draw, size: int) -> np.ndarray:
    """The (2, 3) affine full image -> ``size`` crop around ``box`` (x0, y0, x1, y1) for one draw
    (scale, (dx, dy)): :func:`kdfvote.data.augment.crop_around`'s window."""
    x0, y0, x1, y1 = (float(v) for v in box)
    scale, (dx, dy) = draw
    side = max(x1 - x0, y1 - y0, 1.0) * scale
    cx, cy = (x0 + x1) / 2 + dx * side, (y0 + y1) / 2 + dy * side
    f = size / side
    return np.array([[f, 0.0, (size - 1) / 2 - f * cx], [0.0, f, (size - 1) / 2 - f * cy]])


def _visible_box(mask: np.ndarray, A: np.ndarray) -> tuple[float, ...] | None:
    """The box (x0, y0, x1, y1) in the full image of a crop's visible pixels (None: none seen)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    f, ox, oy = float(A[0, 0]), float(A[0, 2]), float(A[1, 2])
    x0, y0, x1, y1 = xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5  # pixel edges
    return ((x0 - ox) / f, (y0 - oy) / f, (x1 - ox) / f, (y1 - oy) / f)


def _paint_shape(
    rng: np.random.Generator, image: np.ndarray, photos: PhotoBackgrounds | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A random polygon or ellipse over the image, of a flat colour or, half of the time with
    ``photos``, of a window of a photograph (something in front that has no class and has a
    texture, as LM-O's benchvise); returns the image and its coverage."""
    import cv2

    h, w = image.shape[:2]
    cover = np.zeros((h, w), np.uint8)
    c = (int(rng.integers(w)), int(rng.integers(h)))
    if rng.random() < 0.5:
        axes = (int(rng.integers(w // 10, w // 3)), int(rng.integers(h // 10, h // 3)))
        cv2.ellipse(cover, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    else:
        r = min(w, h) // 4
        pts = np.array(c) + rng.integers(-r, r + 1, size=(int(rng.integers(3, 7)), 2))
        cv2.fillPoly(cover, [pts.astype(np.int32)], 1)
    covered = cover.astype(bool)
    out = image.copy()
    if photos is not None and rng.random() < 0.5:
        out[covered] = photos.sample(rng, w, h)[covered]
    else:
        out[covered] = rng.integers(0, 256, 3).astype(np.uint8)
    return out, covered
