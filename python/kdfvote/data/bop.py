"""A reader for BOP-format datasets (https://bop.felk.cvut.cz/datasets/), e.g. LM-O.

Layout read (``root``)::

    models/obj_XXXXXX.ply, models/models_info.json   (mm; vertex colours used for rendering)
    models_eval/obj_XXXXXX.ply                        (optional; used by ``model_points``)
    <split>/<scene_id:06d>/rgb/<im_id:06d>.png|jpg
    <split>/<scene_id:06d>/scene_gt.json, scene_camera.json, [scene_gt_info.json]
    <split>/<scene_id:06d>/[mask, mask_visib]/<im_id:06d>_<gt_id:06d>.png

One item per (frame, annotated instance). Masks come from ``mask/`` and ``mask_visib/`` when
present; otherwise they are rendered from the models: ``mask`` is the instance's full silhouette,
``mask_visib`` the part of it not hidden by the frame's other annotated objects (one z-buffer
render of all of them). Objects nobody annotated can also occlude in the real image, so rendered
visible masks are an approximation there.
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import _check_int, is_int
from .mesh import Mesh, load_mesh
from .render import render_batch

__all__ = ["BOPDataset", "load_json", "read_image"]


def load_json(path: Path) -> Any:
    """Parse a JSON file; errors name the file."""
    if not path.is_file():
        raise FileNotFoundError(f"BOP file not found: {path}")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: corrupt JSON ({e})") from e


def _json_table(path: Path, what: str) -> dict[int, Any]:
    """A JSON object keyed by integers (BOP's ``scene_gt.json`` & co.); errors name the file."""
    data = load_json(path)
    if not isinstance(data, dict):
        raise ValueError(
            f"{path}: expected a JSON object keyed by {what}, got a {type(data).__name__}"
        )
    out: dict[int, Any] = {}
    for k, v in data.items():
        try:
            out[int(k)] = v
        except ValueError:
            raise ValueError(f"{path}: key {k!r} is not an integer {what}") from None
    return out


def _numbers(value: Any, n: int, what: str) -> np.ndarray:
    """``n`` finite numbers as float64, or a ValueError saying ``what`` is wrong."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: expected {n} finite numbers, got {value!r}")
    return arr


def _ids(values: Any, arg: str) -> list[int]:
    """Integer ids (obj_ids, scene_ids); errors name the argument."""
    try:
        out = [v for v in values]
    except TypeError:
        raise TypeError(f"{arg}: expected a sequence of integer ids, got {values!r}") from None
    for v in out:
        if not is_int(v):
            raise TypeError(f"{arg}: expected integer ids, got {v!r}")
    return [int(v) for v in out]


def _frame_ids(scene_id: Any, im_id: Any) -> None:
    """Scene and image ids are integers (a float 2.0 would find scene 2, 2.5 nothing)."""
    _check_int("scene_id", scene_id, 0)
    _check_int("im_id", im_id, 0)


def read_image(path: Path, *, gray: bool = False) -> np.ndarray:
    """An RGB (H, W, 3) uint8 image, or (H, W) uint8 with ``gray``; errors name the file."""
    import cv2

    if not path.is_file():
        raise FileNotFoundError(f"image not found: {path}")
    im = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if im is None:
        raise ValueError(f"{path}: cannot decode image (corrupt or unsupported)")
    return im if gray else np.ascontiguousarray(im[..., ::-1])


def _bbox(mask: np.ndarray, offset=(0, 0)) -> np.ndarray:
    """BOP's (x, y, w, h) of a mask, w = x_max - x_min (bop_toolkit's calc_2d_bbox)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return np.array([-1.0, -1.0, 0.0, 0.0])
    x0, y0 = xs.min() - offset[0], ys.min() - offset[1]
    return np.array([x0, y0, xs.max() - xs.min(), ys.max() - ys.min()], dtype=np.float64)


class BOPDataset:
    """Items of a BOP split, one per annotated object instance in each frame.

    Args:
        root: the dataset folder (holding ``models/`` and the split folder).
        split: split folder name, e.g. ``"test"``, ``"train_pbr"``.
        obj_ids: keep only these object ids (None = all).
        scene_ids: keep only these scenes (None = all in the split folder).
        models: the folder of the meshes used for rendering and :meth:`mesh`.
        targets: a BOP targets file (e.g. ``"test_targets_bop19.json"``, relative to ``root``):
            keep only the targeted instances (per image and object the ``inst_count`` most
            visible ones) and, without ``scene_ids``, only the targeted scenes.
        masks: False skips mask rendering (items then carry ``mask``/``mask_visib`` only from
            mask files, and without ``scene_gt_info.json`` ``bbox`` is the box of the projected
            model vertices), for evaluation that needs none.
        frame_cache: rendered frames kept (masks are rendered once per frame).

    Items are dicts: ``image`` (H, W, 3) uint8 RGB, ``K`` (3, 3), ``R`` (3, 3), ``t`` (3,) mm,
    ``obj_id``, ``scene_id``, ``im_id``, ``gt_id`` (the instance's index in ``scene_gt``),
    ``mask`` and ``mask_visib`` (H, W) bool, ``bbox`` (x, y, w, h) float64 (BOP's ``bbox_obj``,
    from ``scene_gt_info.json`` or from a rendered silhouette; it may extend past the image), and
    from ``scene_gt_info.json`` when present ``bbox_visib`` and ``visib_fract``.

    Raises:
        FileNotFoundError / ValueError naming the missing or corrupt file.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str = "test",
        obj_ids: Iterable[int] | None = None,
        scene_ids: Iterable[int] | None = None,
        *,
        models: str = "models",
        targets: str | os.PathLike | None = None,
        masks: bool = True,
        frame_cache: int = 4,
    ) -> None:
        self.root = Path(root)
        self.split = split
        self.split_dir = self.root / split
        self.models_dir = self.root / models
        if not self.split_dir.is_dir():
            raise FileNotFoundError(f"BOP split folder not found: {self.split_dir}")
        if not self.models_dir.is_dir():
            raise FileNotFoundError(f"BOP models folder not found: {self.models_dir}")
        keep_obj = None if obj_ids is None else set(_ids(obj_ids, "obj_ids"))
        self.masks = bool(masks)
        self._frame_cache = _check_int("frame_cache", frame_cache, 1)
        wanted = self._read_targets(targets)
        self.scene_ids = self._scene_list(scene_ids, wanted)
        self._gt: dict[int, dict[int, list[dict]]] = {}
        self._cam: dict[int, dict[int, dict]] = {}
        self._info: dict[int, dict[int, list[dict]] | None] = {}
        self._index: list[tuple[int, int, int]] = []
        for s in self.scene_ids:
            self._read_scene(s, keep_obj, wanted)
        self._image_size = self._read_camera_size()
        self._meshes: dict[int, Mesh] = {}
        self._points: dict[int, np.ndarray] = {}
        self._models_info: dict[int, dict] | None = None
        self._frames: OrderedDict[tuple[int, int], dict] = OrderedDict()

    def _scene_list(self, scene_ids, wanted) -> list[int]:
        """The scenes read: ``scene_ids``, else the targets' scenes, else every scene folder."""
        if scene_ids is None and wanted is not None:
            return sorted({s for s, _, _ in wanted})
        if scene_ids is None:
            return sorted(int(p.name) for p in self.split_dir.iterdir() if p.name.isdigit())
        return sorted(_ids(scene_ids, "scene_ids"))

    def _read_scene(self, s: int, keep_obj: set[int] | None, wanted) -> None:
        """One scene's annotation files, checked, and its selected instances into the index."""
        d = self._scene_dir(s)
        if not d.is_dir():
            raise FileNotFoundError(f"BOP scene folder not found: {d}")
        gt = _json_table(d / "scene_gt.json", "image id")
        cam = _json_table(d / "scene_camera.json", "image id")
        info_path = d / "scene_gt_info.json"
        info = _json_table(info_path, "image id") if info_path.is_file() else None
        self._gt[s], self._cam[s], self._info[s] = gt, cam, info
        for im_id in sorted(gt):
            if im_id not in cam:
                raise ValueError(f"{d / 'scene_camera.json'}: no camera for image {im_id}")
            if not isinstance(cam[im_id], dict) or "cam_K" not in cam[im_id]:
                raise ValueError(f"{d / 'scene_camera.json'}: image {im_id} has no 'cam_K'")
            for path, table in ((d / "scene_gt.json", gt), (info_path, info)):
                if table is not None and im_id in table and not isinstance(table[im_id], list):
                    raise ValueError(
                        f"{path}: image {im_id}: expected a list of instances, got "
                        f"{type(table[im_id]).__name__}"
                    )
            keep = self._instances(d / "scene_gt.json", im_id, gt[im_id], keep_obj)
            if wanted is not None:
                keep = self._select_targets(wanted, s, im_id, keep)
            self._index.extend((s, im_id, g) for g in keep)

    @staticmethod
    def _instances(path: Path, im_id: int, anns: list, keep_obj: set[int] | None) -> list[int]:
        """The gt_ids of an image's instances of the kept objects; malformed ones name the file."""
        keep = []
        for gt_id, a in enumerate(anns):
            where = f"{path}: image {im_id} instance {gt_id}"
            if not isinstance(a, dict):
                raise ValueError(f"{where}: expected an object, got {a!r}")
            for key in ("cam_R_m2c", "cam_t_m2c", "obj_id"):
                if key not in a:
                    raise ValueError(f"{where} lacks {key!r}")
            if not is_int(a["obj_id"]):
                raise ValueError(f"{where}: obj_id must be an integer, got {a['obj_id']!r}")
            if keep_obj is None or int(a["obj_id"]) in keep_obj:
                keep.append(gt_id)
        return keep

    def _read_camera_size(self) -> tuple[int, int] | None:
        """(width, height) of the dataset's images from ``camera.json`` (BOP's camera file at the
        root), or None without one."""
        path = self.root / "camera.json"
        if not path.is_file():
            return None
        cam = load_json(path)
        if not isinstance(cam, dict) or "width" not in cam or "height" not in cam:
            return None
        w, h = cam["width"], cam["height"]
        if not (is_int(w) and is_int(h) and w > 0 and h > 0):
            raise ValueError(f"{path}: width and height must be integers > 0, got {w!r}, {h!r}")
        return int(w), int(h)

    def _read_targets(self, targets) -> dict[tuple[int, int, int], int] | None:
        if targets is None:
            return None
        path = Path(targets)
        if not path.is_absolute() and not path.is_file():
            path = self.root / path
        out: dict[tuple[int, int, int], int] = {}
        records = load_json(path)
        if not isinstance(records, list):
            raise ValueError(
                f"{path}: expected a JSON list of target records, got a {type(records).__name__}"
            )
        for t in records:
            try:
                key = (int(t["scene_id"]), int(t["im_id"]), int(t["obj_id"]))
                out[key] = out.get(key, 0) + int(t.get("inst_count", 1))
            except (KeyError, TypeError, ValueError, AttributeError) as e:
                raise ValueError(f"{path}: bad target record {t!r}") from e
        return out

    def _select_targets(self, wanted, scene_id: int, im_id: int, keep: list[int]) -> list[int]:
        """Per object, the ``inst_count`` targeted instances: the most visible ones (BOP'19
        targets are the instances that were at least 10 % visible)."""
        info = self._info[scene_id]
        gt = self._gt[scene_id][im_id]

        def visib(g: int) -> float:
            if info is not None and im_id in info and g < len(info[im_id]):
                return float(info[im_id][g].get("visib_fract", 1.0))
            return 1.0

        chosen = []
        for obj in sorted({int(gt[g]["obj_id"]) for g in keep}):
            n = wanted.get((scene_id, im_id, obj), 0)
            cands = [g for g in keep if int(gt[g]["obj_id"]) == obj]
            chosen += sorted(cands, key=lambda g: (-visib(g), g))[:n]
        return sorted(chosen)

    # ---- models ---------------------------------------------------------------------------

    def _scene_dir(self, scene_id: int) -> Path:
        return self.split_dir / f"{scene_id:06d}"

    @property
    def models_info(self) -> dict[int, dict]:
        """``models_info.json`` keyed by int obj_id: diameter (mm), extents, symmetries."""
        if self._models_info is None:
            path = self.models_dir / "models_info.json"
            if not path.is_file() and (self.root / "models_eval" / "models_info.json").is_file():
                path = self.root / "models_eval" / "models_info.json"
            self._models_info = _json_table(path, "object id")
        return self._models_info

    @property
    def obj_ids(self) -> list[int]:
        """Object ids present in the selected items."""
        return sorted({self.annotation(*k)["obj_id"] for k in self._index})

    def mesh(self, obj_id: int) -> Mesh:
        """The rendering mesh of ``obj_id`` (``models/obj_XXXXXX.ply``, mm), cached."""
        obj_id = _check_int("obj_id", obj_id, 0)
        if obj_id not in self._meshes:
            self._meshes[obj_id] = load_mesh(self.models_dir / f"obj_{obj_id:06d}.ply")
        return self._meshes[obj_id]

    def model_points(self, obj_id: int) -> np.ndarray:
        """(N, 3) float64 model vertices (mm) for metrics: from ``models_eval`` if present."""
        obj_id = _check_int("obj_id", obj_id, 0)
        if obj_id not in self._points:
            ev = self.root / "models_eval" / f"obj_{obj_id:06d}.ply"
            mesh = load_mesh(ev) if ev.is_file() else self.mesh(obj_id)
            self._points[obj_id] = mesh.vertices
        return self._points[obj_id]

    def _model_info(self, obj_id: int) -> dict:
        info = self.models_info.get(_check_int("obj_id", obj_id, 0))
        if not isinstance(info, dict):
            raise ValueError(
                f"{self.models_dir / 'models_info.json'}: no entry for object {obj_id}"
            )
        return info

    def diameter(self, obj_id: int) -> float:
        info = self._model_info(obj_id)
        d = _numbers(info.get("diameter"), 1, f"models_info.json: object {obj_id} diameter")[0]
        if d <= 0:
            raise ValueError(f"models_info.json: object {obj_id} diameter must be > 0, got {d}")
        return float(d)

    def symmetries(self, obj_id: int) -> list[np.ndarray]:
        """Discrete symmetries of ``obj_id`` as (4, 4) transforms (identity not included)."""
        info = self._model_info(obj_id)
        syms = info.get("symmetries_discrete") or []
        if not isinstance(syms, list):
            raise ValueError(
                f"models_info.json: object {obj_id} symmetries_discrete must be a list"
            )
        return [
            _numbers(s, 16, f"models_info.json: object {obj_id} symmetries_discrete[{i}]").reshape(
                4, 4
            )
            for i, s in enumerate(syms)
        ]

    # ---- items ----------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._index)

    def annotation(self, scene_id: int, im_id: int, gt_id: int) -> dict:
        """The annotated pose of one instance: ``obj_id``, ``R`` (3, 3), ``t`` (3,) (mm), read
        from ``scene_gt.json`` (errors name the file, image and instance)."""
        _frame_ids(scene_id, im_id)
        _check_int("gt_id", gt_id, 0)
        a = self._gt[scene_id][im_id][gt_id]
        where = f"{self._scene_dir(scene_id) / 'scene_gt.json'}: image {im_id} instance {gt_id}"
        return {
            "obj_id": int(a["obj_id"]),
            "R": _numbers(a["cam_R_m2c"], 9, f"{where} cam_R_m2c").reshape(3, 3),
            "t": _numbers(a["cam_t_m2c"], 3, f"{where} cam_t_m2c"),
        }

    def camera(self, scene_id: int, im_id: int) -> np.ndarray:
        """(3, 3) intrinsics of a frame."""
        from .._checks import check_intrinsics

        _frame_ids(scene_id, im_id)
        where = f"{self._scene_dir(scene_id) / 'scene_camera.json'}: image {im_id} cam_K"
        K = _numbers(self._cam[scene_id][im_id]["cam_K"], 9, where).reshape(3, 3)
        return check_intrinsics(K, where)

    def image_path(self, scene_id: int, im_id: int) -> Path:
        _frame_ids(scene_id, im_id)
        d = self._scene_dir(scene_id)
        for sub, ext in (("rgb", ".png"), ("rgb", ".jpg"), ("gray", ".tif"), ("gray", ".png")):
            p = d / sub / f"{im_id:06d}{ext}"
            if p.is_file():
                return p
        return d / "rgb" / f"{im_id:06d}.png"

    @property
    def frames(self) -> list[tuple[int, int]]:
        """The (scene_id, im_id) pairs of the selected items, in order."""
        return list(dict.fromkeys((s, i) for s, i, _ in self._index))

    def key(self, i: int) -> tuple[int, int, int]:
        """(scene_id, im_id, gt_id) of item ``i``."""
        if not is_int(i):
            raise TypeError(f"index: expected an int, got {type(i).__name__}")
        return self._index[i]

    def __getitem__(self, i: int) -> dict:
        if not is_int(i):
            raise TypeError(f"index: expected an int, got {type(i).__name__}")
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} items")
        scene_id, im_id, gt_id = self._index[int(i)]
        return self._item(scene_id, im_id, gt_id)

    def __iter__(self):
        for k in self._index:
            yield self._item(*k)

    def _item(self, scene_id: int, im_id: int, gt_id: int) -> dict:
        frame = self._frame(scene_id, im_id)
        a = self.annotation(scene_id, im_id, gt_id)
        d = self._scene_dir(scene_id)
        name = f"{im_id:06d}_{gt_id:06d}.png"
        masks = {}
        for key in ("mask", "mask_visib"):
            p = d / key / name
            if p.is_file():
                m = read_image(p, gray=True)
                if m.shape != frame["image"].shape[:2]:
                    raise ValueError(
                        f"{p}: mask is {m.shape}, its image "
                        f"{self.image_path(scene_id, im_id).name} is {frame['image'].shape[:2]}"
                    )
                masks[key] = m > 0
        if len(masks) < 2 and self.masks:
            rendered = self._rendered(scene_id, im_id)
            masks.setdefault("mask", rendered["mask"][gt_id])
            masks.setdefault("mask_visib", rendered["mask_visib"][gt_id])
        info = self._info[scene_id]
        extra: dict[str, Any] = {}
        if info is not None and im_id in info and gt_id < len(info[im_id]):
            gi = info[im_id][gt_id]
            where = f"{d / 'scene_gt_info.json'}: image {im_id} instance {gt_id}"
            if not isinstance(gi, dict) or "bbox_obj" not in gi:
                raise ValueError(f"{where}: expected an object with 'bbox_obj', got {gi!r}")
            bbox = _numbers(gi["bbox_obj"], 4, f"{where} bbox_obj")
            bbox_source = "bbox_obj"
            if "bbox_visib" in gi:
                extra["bbox_visib"] = _numbers(gi["bbox_visib"], 4, f"{where} bbox_visib")
                self._check_visible_box(extra["bbox_visib"], frame["image"].shape, where)
            if "visib_fract" in gi:
                extra["visib_fract"] = float(
                    _numbers(gi["visib_fract"], 1, f"{where} visib_fract")[0]
                )
        elif self.masks:
            bbox, bbox_source = self._rendered(scene_id, im_id)["bbox"][gt_id], "mask"
        else:
            bbox, bbox_source = self._projected_bbox(frame["K"], a), "model"
        return {
            "image": frame["image"],
            "K": frame["K"].copy(),
            "R": a["R"],
            "t": a["t"],
            "obj_id": a["obj_id"],
            "scene_id": scene_id,
            "im_id": im_id,
            "gt_id": gt_id,
            **masks,
            "bbox": bbox,
            "bbox_source": bbox_source,
            **extra,
        }

    def _check_visible_box(self, box: np.ndarray, shape: tuple[int, ...], where: str) -> None:
        """A visible box (x, y, w, h) lies inside the image it was annotated on (1 px slack);
        an invisible instance's box (w or h < 0) is not checked."""
        x, y, bw, bh = (float(v) for v in box)
        h, w = int(shape[0]), int(shape[1])
        if bw < 0 or bh < 0:
            return
        if not (x >= -1 and y >= -1 and x + bw <= w + 1 and y + bh <= h + 1):
            raise ValueError(
                f"{where} bbox_visib {box.tolist()} lies outside its {w}x{h} image (the image "
                "is not the one annotated: resized or cropped?)"
            )

    def _projected_bbox(self, K: np.ndarray, a: dict) -> np.ndarray:
        from ..geometry import project

        p = project(self.mesh(a["obj_id"]).vertices, K, a["R"], a["t"])
        lo, hi = np.floor(p.min(0) + 0.5), np.floor(p.max(0) + 0.5)
        return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])

    def _frame(self, scene_id: int, im_id: int) -> dict:
        key = (scene_id, im_id)
        if key in self._frames:
            self._frames.move_to_end(key)
            return self._frames[key]
        path = self.image_path(scene_id, im_id)
        image = read_image(path)
        image.setflags(write=False)
        K = self.camera(scene_id, im_id)
        self._check_image_size(path, image.shape[:2], K)
        frame = {"image": image, "K": K}
        self._frames[key] = frame
        while len(self._frames) > self._frame_cache:
            self._frames.popitem(last=False)
        return frame

    def _check_image_size(self, path: Path, shape: tuple[int, ...], K: np.ndarray) -> None:
        """The image agrees with the camera: the size ``camera.json`` gives, and a principal
        point inside the image (a resized or cropped image breaks both)."""
        h, w = int(shape[0]), int(shape[1])
        if self._image_size is not None and (w, h) != self._image_size:
            raise ValueError(
                f"{path}: image is {w}x{h}, {self.root / 'camera.json'} says "
                f"{self._image_size[0]}x{self._image_size[1]} (resized or cropped?)"
            )
        cx, cy = float(K[0, 2]), float(K[1, 2])
        if not (0 <= cx <= w and 0 <= cy <= h):
            raise ValueError(
                f"{path}: image is {w}x{h}, but its camera's principal point ({cx:g}, {cy:g}) "
                "lies outside it (scene_camera.json cam_K is for another image size)"
            )

    def _rendered(self, scene_id: int, im_id: int) -> dict:
        frame = self._frame(scene_id, im_id)
        if "mask" not in frame:
            h, w = frame["image"].shape[:2]
            frame.update(self.render_masks(scene_id, im_id, (w, h)))
        return frame

    def render_masks(self, scene_id: int, im_id: int, size: tuple[int, int]) -> dict:
        """Render a frame's annotated instances: full and visible masks, full-silhouette boxes.

        Returns a dict with ``mask`` and ``mask_visib`` (n, H, W) bool, ``bbox`` (n, 4) (x, y,
        w, h) of the full silhouettes (re-rendered on a canvas padded by the image size on each
        side when the image border cuts them, so a
        box may extend past the image, like BOP's ``bbox_obj``; ``w = x_max - x_min`` as in
        bop_toolkit), ``px_count_all`` (n,) pixels of those padded silhouettes, ``depth`` (H, W)
        float32 of the frame.
        """
        if not isinstance(size, (tuple, list)) or len(size) != 2:
            raise ValueError(f"size: expected (width, height), got {size!r}")
        w, h = _check_int("size[0] (width)", size[0], 1), _check_int("size[1] (height)", size[1], 1)
        anns = [self.annotation(scene_id, im_id, g) for g in range(len(self._gt[scene_id][im_id]))]
        obj_list = sorted({a["obj_id"] for a in anns})
        meshes = [self.mesh(o) for o in obj_list]
        ids = [obj_list.index(a["obj_id"]) for a in anns]
        poses = [(a["R"], a["t"]) for a in anns]
        K = self.camera(scene_id, im_id)
        Kp = K.copy()
        Kp[0, 2] += w
        Kp[1, 2] += h
        n = len(anns)
        # one parallel call: the full scene, then each instance alone
        frames = render_batch(
            meshes, [poses] + [[p] for p in poses], K, w, h, mesh_ids=[ids] + [[j] for j in ids]
        )
        scene, alone = frames[0], frames[1:]
        full = np.stack([r.mask(0) for r in alone]) if n else np.zeros((0, h, w), bool)
        visib = np.stack([scene.mask(k) for k in range(n)]) if n else np.zeros((0, h, w), bool)
        bbox = np.array([_bbox(m) for m in full]).reshape(n, 4)
        count = full.reshape(n, -1).sum(1).astype(np.int64)
        # silhouettes cut by the image border: again on a canvas padded by the image size
        cut = [
            k
            for k in range(n)
            if full[k].any()
            and (
                full[k][0].any() or full[k][-1].any() or full[k][:, 0].any() or full[k][:, -1].any()
            )
        ]
        if cut:
            Kp = K.copy()
            Kp[0, 2] += w
            Kp[1, 2] += h
            padded = render_batch(
                meshes,
                [[poses[k]] for k in cut],
                Kp,
                3 * w,
                3 * h,
                mesh_ids=[[ids[k]] for k in cut],
            )
            for k, r in zip(cut, padded, strict=True):
                bbox[k] = _bbox(r.mask(0), (w, h))
                count[k] = r.mask(0).sum()
        return {
            "mask": full,
            "mask_visib": visib,
            "bbox": bbox,
            "px_count_all": count,
            "depth": scene.depth,
        }

    def __getstate__(self) -> dict:
        # DataLoader workers get the index and meshes, not the frame cache (images, masks)
        state = self.__dict__.copy()
        state["_frames"] = OrderedDict()
        return state

    def __repr__(self) -> str:
        return (
            f"BOPDataset({str(self.root)!r}, split={self.split!r}, {len(self)} items, "
            f"scenes={self.scene_ids})"
        )
