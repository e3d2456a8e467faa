"""The training data: item dicts -> tensors, the epochs' batches, the loader's worker seeds.

- :class:`KDFTrainingSet` turns item dicts (image, mask, keypoints_2d, ...) into tensors: random
  object-centred crops and photometric augmentation (``kdfvote.data.augment``), the ground-truth
  field encoded as t = log(D / r) (or PVNet's unit vectors), the mask.
- :class:`EpochBatches` draws epoch e's order from ``SeedSequence(seed, spawn_key=(0, e))`` and,
  under DDP, gives each rank its contiguous slice of every global batch.
- :func:`make_source` builds a config's item dicts (the toy swab set or synthetic BOP renders).

Sample i of epoch e is augmented with ``default_rng(SeedSequence(seed, spawn_key=(1, e, i)))``,
whichever worker loads it, so a run's data do not depend on the number of workers.
"""

from __future__ import annotations

import importlib
import random
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from .. import kdf as _kdf
from ..model import FIELDS
from .config import TrainConfig


class Source(Protocol):
    """What the training set draws from: indexable scenes (the toy set, synthetic BOP renders).

    A source that also has ``draw(index, epoch)`` (``ObjectCrops``) is read through it: epoch e's
    item i, a fresh render each epoch."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> dict[str, Any]: ...


__all__ = ["EpochBatches", "KDFTrainingSet", "make_source", "worker_init"]


def _sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(1, epoch, index)))


class KDFTrainingSet(Dataset):
    """Item dicts -> training tensors.

    Args:
        source: a sequence of dicts with ``image`` (H, W, 3) uint8 RGB, ``mask`` (H, W) (nonzero =
            object) and ``keypoints_2d`` (K, 2) (x, y) pixels; optional ``K``, ``bbox``, ...
            (e.g. ``kdfvote.data.toy.SwabDataset``, ``kdfvote.data.synth.SynthDataset``).
        input_size: output side (int) or (H, W).
        r: r of the encoding; None gives ``kdf.radius_for_size(*input_size)``.
        augment: a random ``crop_around`` (object-centred, random scale and shift) and
            ``photometric`` jitter per sample. Without it an image of the input size is used as is,
            any other is centre-cropped around the object (``crop_around(item, size, None)``).
        seed: seeds the per-sample generators.
        photometric: ``kdfvote.data.augment.photometric`` settings (``PHOTOMETRIC_SETTINGS``
            names) for the jitter; None: its defaults.
        sensor_resolution: for items already cropped at the input size (``ObjectCrops``: a
            ``crop`` affine and an image of the input size), show each at the resolution its
            camera would have seen it, the jitter applied there
            (``kdfvote.data.augment.at_sensor_resolution``, augmenting or not). Other items are
            cut from a camera's own image, which has its resolution already.

    ``ds[i]`` (epoch ``ds.epoch``, default 0) or ``ds[(epoch, i)]`` is a dict: ``image`` (3, H, W)
    float32 in [0, 1], ``kdf`` (K, H, W) float32 encoded t, ``mask`` (H, W) float32 0/1,
    ``keypoints`` (K, 2) float32 (in the crop), ``index`` int. Sample (epoch, i) is the same
    whichever process loads it.
    """

    def __init__(
        self,
        source: Source,
        *,
        input_size: int | tuple[int, int] = 256,
        r: float | None = None,
        augment: bool = True,
        seed: int = 0,
        field: str = "distance",
        crop: str = "object",
        photometric: Mapping[str, Any] | None = None,
        sensor_resolution: bool = False,
    ) -> None:
        self._aug = importlib.import_module("kdfvote.data.augment")
        self.photometric = self._aug.check_photometric(photometric)
        if field not in FIELDS:
            raise ValueError(f"field: expected one of {sorted(FIELDS)}, got {field!r}")
        if crop not in ("object", "window"):
            raise ValueError(f"crop: expected 'object' or 'window', got {crop!r}")
        self.field, self.crop = field, crop
        self.source = source
        if isinstance(input_size, (int, np.integer)):
            input_size = (int(input_size), int(input_size))
        self.input_size = (int(input_size[0]), int(input_size[1]))
        if min(self.input_size) <= 0:
            raise ValueError(f"input_size: expected positive sizes, got {input_size}")
        self.r = _kdf.radius_for_size(*self.input_size) if r is None else float(r)
        self.augment = bool(augment)
        self.sensor_resolution = bool(sensor_resolution)
        self.seed = int(seed)
        self.epoch = 0

    @classmethod
    def from_config(cls, source: Source, config: TrainConfig) -> KDFTrainingSet:
        """The training set a :class:`TrainConfig` describes over ``source`` (what
        :func:`kdfvote.training.train` trains on)."""
        return cls(
            source,
            input_size=config.input_size,
            r=config.r,
            augment=config.augment,
            seed=config.seed,
            field=config.field,
            crop=config.crop,
            photometric=config.photometric,
            sensor_resolution=config.sensor_resolution,
        )

    def __len__(self) -> int:
        return len(self.source)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    @property
    def keypoints_3d(self) -> Any:
        return getattr(self.source, "keypoints_3d", None)

    @property
    def object_name(self) -> str | None:
        for name in ("object_name", "name"):
            v = getattr(self.source, name, None)
            if isinstance(v, str):
                return v
        return None

    def _jitter(self, rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
        """This sample's photometric jitter, to run where the image is at its camera's grain."""
        return lambda image: self._aug.photometric(image, rng, **self.photometric)

    def _out_size(self) -> int | tuple[int, int]:
        h, w = self.input_size
        return h if h == w else (w, h)  # crop_around takes an int or (W, H)

    def _cropped(self, item: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        """The item at the input size: cropped (randomly when augmenting) and colour-jittered."""
        h, w = self.input_size
        if "crop" in item and np.shape(item["image"])[:2] == (h, w):
            # already a crop at the input size (ObjectCrops renders through the crop's camera)
            jitter = self._jitter(rng) if self.augment else None
            if self.sensor_resolution:
                scale = self._aug.crop_scale(item["crop"])
                item["image"] = self._aug.at_sensor_resolution(item["image"], scale, jitter)
            elif jitter is not None:
                item["image"] = jitter(item["image"])
            return item
        box = item.get("bbox")
        if not np.any(item["mask"]) and (box is None or min(np.ravel(box)[2:4]) <= 0):
            # no object in view: crop around the whole image (the fields are still defined)
            ih, iw = np.shape(item["image"])[:2]
            item["bbox"] = np.array([0.0, 0.0, iw, ih])
        if self.augment and self.crop == "window":
            item = self._aug.random_window(item, self._out_size(), rng)
            item["image"] = self._aug.photometric(item["image"], rng, **self.photometric)
        elif self.augment:
            item = self._aug.crop_around(item, self._out_size(), rng)
            item["image"] = self._aug.photometric(item["image"], rng, **self.photometric)
        elif np.shape(item["image"])[:2] != (h, w):
            item = self._aug.crop_around(item, self._out_size(), None)
        return item

    def prepare(self, item: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        """Crop / augment one item dict and build its tensors (see the class docstring)."""
        h, w = self.input_size
        item = self._cropped(item, rng)
        image = np.asarray(item["image"])
        if image.shape != (h, w, 3) or image.dtype != np.uint8:
            raise ValueError(
                f"item['image']: expected ({h}, {w}, 3) uint8, got {image.shape} {image.dtype}"
            )
        kp = np.asarray(item["keypoints_2d"], dtype=np.float64)
        if self.field == "direction":
            from ..voting.direction import direction_field

            target = direction_field(kp, h, w).reshape(2 * len(kp), h, w)
        else:
            target = _kdf.encode(_kdf.field(kp, h, w), self.r)
        mask = np.asarray(item["mask"]) != 0
        out: dict[str, Any] = {
            "image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float() / 255,
            "kdf": torch.from_numpy(target),
            "mask": torch.from_numpy(mask.astype(np.float32)),
            "keypoints": torch.from_numpy(kp.astype(np.float32)),
        }
        if "amodal" in item:  # the whole silhouette (ObjectCrops), for a network's amodal head
            amodal = np.asarray(item["amodal"]) != 0
            if amodal.shape != (h, w):
                raise ValueError(f"item['amodal']: expected ({h}, {w}), got {amodal.shape}")
            out["amodal"] = torch.from_numpy(amodal.astype(np.float32))
        if "seg" in item:  # several objects: which one, and the segmentation over the classes
            out["seg"] = torch.from_numpy(np.asarray(item["seg"], dtype=np.int64))
            out["obj_index"] = int(item["obj_index"])
        return out

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        epoch, index = key if isinstance(key, tuple) else (self.epoch, key)
        index = int(index)
        draw = getattr(self.source, "draw", None)
        item = self.source[index] if draw is None else draw(index, int(epoch))
        out = self.prepare(dict(item), _sample_rng(self.seed, int(epoch), index))
        out["index"] = index
        return out


class EpochBatches(Sampler):
    """Batches of (epoch, index) keys for one epoch, from batch ``start`` on (drop_last).

    With ``world_size > 1`` each global batch is cut into ``world_size`` contiguous equal slices
    and this sampler yields slice ``rank``: the ranks' slices concatenated are the batch.
    """

    def __init__(
        self,
        n: int,
        batch_size: int,
        seed: int,
        epoch: int,
        start: int = 0,
        *,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.epoch, self.start = epoch, start
        self.rank, self.world_size = rank, world_size

    def __len__(self) -> int:
        return max(0, self.n // self.batch_size - self.start)

    def __iter__(self):
        ss = np.random.SeedSequence(self.seed, spawn_key=(0, self.epoch))
        order = np.random.default_rng(ss).permutation(self.n)
        for b in range(self.start, self.n // self.batch_size):
            chunk = order[b * self.batch_size : (b + 1) * self.batch_size]
            if self.world_size > 1:
                per = self.batch_size // self.world_size
                chunk = chunk[self.rank * per : (self.rank + 1) * per]
            yield [(self.epoch, int(i)) for i in chunk]


def worker_init(worker_id: int) -> None:
    """Seed a worker's global RNGs from the loader's per-epoch seed (for third-party code)."""
    del worker_id
    info = torch.utils.data.get_worker_info()
    seed = (info.seed if info is not None else torch.initial_seed()) % 2**32
    np.random.seed(seed)  # noqa: NPY002 - the legacy global state is what third-party code uses
    random.seed(seed)
    torch.manual_seed(seed)


def make_source(config: TrainConfig) -> Source:
    if config.dataset == "toy":
        from ..data.toy import SwabDataset

        size = config.input_size if config.scene_size is None else config.scene_size
        swabs = SwabDataset(config.dataset_size, seed=config.seed, size=size)
        if config.backgrounds is None:
            return swabs
        from ..data.backgrounds import OverBackgrounds, PhotoBackgrounds

        return OverBackgrounds(swabs, PhotoBackgrounds(config.backgrounds), seed=config.seed)
    if config.dataset == "bop":
        if config.data_root is None or config.obj_id is None:
            raise ValueError("dataset 'bop': set data_root (--data-root) and obj_id (--obj-id)")
        from ..data.bop import BOPDataset
        from ..data.synth import SynthDataset
        from ..keypoints import pvnet_keypoints

        bop = BOPDataset(config.data_root, obj_ids=[int(config.obj_id)])
        # PVNet's / the paper's keypoints: FPS on the model points + the bounding-box centre
        kp3d = pvnet_keypoints(bop.model_points(config.obj_id), n_fps=config.fps_keypoints)
        # rendered at the dataset's resolution and intrinsics; KDFTrainingSet crops around the
        # object to input_size, as the pipeline crops around a detection at inference
        return SynthDataset(
            bop, config.obj_id, config.dataset_size, keypoints_3d=kp3d, seed=config.seed
        )
    if config.dataset == "mesh":
        from .mesh_source import mesh_source

        return mesh_source(config)
    raise ValueError(f"dataset: expected 'toy', 'bop' or 'mesh', got {config.dataset!r}")
