"""Backgrounds for renders: real photographs from a folder, procedural clutter as the fallback.

A network trained on renders over plain or procedural backgrounds learns their statistics and
fails on real clutter; compositing over real photographs (domain randomisation, as in BOP's PBR
training data and SSD-6D) closes most of that gap. :class:`PhotoBackgrounds` reads a user's folder
(COCO, SUN397, their own rooms, or the 160 licensed photographs in ``shared/data/backgrounds``)
and cuts random windows out of it: a random image, a random window of 30-100 % of its shorter side
with the output's aspect ratio, a random horizontal flip, resized to the output size.

Every draw depends only on the generator passed in, so items stay reproducible.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._batched import BatchRenderedDataset

__all__ = ["IMAGE_SUFFIXES", "OverBackgrounds", "PhotoBackgrounds", "random_background"]

#: The files :class:`PhotoBackgrounds` reads (case-insensitive).
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")


def _cv2():
    import cv2

    return cv2


class PhotoBackgrounds:
    """Random windows of the photographs in a folder (searched recursively).

    Args:
        folder: a folder holding images (``IMAGE_SUFFIXES``), at any depth.
        cache: keep decoded images in memory (160 photos of <= 640 px take ~100 MB).

    Raises:
        ValueError: ``folder`` is not a folder, or holds no readable image.
    """

    def __init__(self, folder: str | os.PathLike, *, cache: bool = True) -> None:
        root = Path(folder)
        if not root.is_dir():
            raise ValueError(f"backgrounds: {root} is not a folder")
        self.folder = root
        self.paths = sorted(p for p in root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise ValueError(f"backgrounds: {root} holds no image ({', '.join(IMAGE_SUFFIXES)})")
        self._cache: dict[int, np.ndarray] | None = {} if cache else None

    def __len__(self) -> int:
        return len(self.paths)

    def image(self, i: int) -> np.ndarray:
        """Photograph ``i`` as (H, W, 3) uint8 RGB."""
        if self._cache is not None and i in self._cache:
            return self._cache[i]
        cv2 = _cv2()
        bgr = cv2.imread(str(self.paths[i]), cv2.IMREAD_COLOR)
        if bgr is None or bgr.size == 0:
            raise ValueError(f"backgrounds: cannot read {self.paths[i]} as an image")
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        if self._cache is not None:
            self._cache[i] = rgb
        return rgb

    def sample(self, rng: np.random.Generator, width: int, height: int) -> np.ndarray:
        """A random (height, width, 3) uint8 RGB window of a random photograph."""
        img = self.image(int(rng.integers(len(self.paths))))
        ih, iw = img.shape[:2]
        frac = float(rng.uniform(0.3, 1.0))
        aspect = width / height
        ch = min(ih, iw / aspect) * frac
        cw = ch * aspect
        x0 = float(rng.uniform(0, iw - cw))
        y0 = float(rng.uniform(0, ih - ch))
        flip = bool(rng.random() < 0.5)
        f = width / cw
        A = np.array([[f, 0.0, -f * x0], [0.0, f, -f * y0]])
        if flip:
            A = np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0]]) @ np.vstack([A, [0, 0, 1]])
        cv2 = _cv2()
        return cv2.warpAffine(
            img, A, (width, height), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REFLECT
        )


def random_background(
    rng: np.random.Generator,
    width: int,
    height: int,
    photos: PhotoBackgrounds | None = None,
    *,
    procedural: float = 0.2,
    plain: float = 0.05,
) -> np.ndarray:
    """A (height, width, 3) uint8 RGB background.

    With probability ``plain`` one flat colour (black among them), else with probability
    ``procedural`` (or always without ``photos``) procedural clutter
    (:func:`kdfvote.data.synth.procedural_background`), else a window of a photograph.
    """
    u = float(rng.random())
    if u < plain:
        color = rng.integers(0, 256, 3) if rng.random() < 0.7 else np.zeros(3, np.int64)
        return np.broadcast_to(color.astype(np.uint8), (height, width, 3)).copy()
    if photos is None or u < plain + procedural:
        from .synth import procedural_background

        return procedural_background(rng, width, height)
    return photos.sample(rng, width, height)


class OverBackgrounds(BatchRenderedDataset):
    """A rendered dataset's items composited over varied backgrounds.

    Item ``i`` is ``dataset``'s item ``i`` with every pixel outside its ``mask`` replaced by
    :func:`random_background` (drawn from ``np.random.default_rng([seed, 0xB6, i])``): flat colours
    (black among them) with probability ``plain``, procedural clutter with ``procedural``, else a
    window of one of ``photos``. Meant for renders over black, such as
    :class:`kdfvote.data.toy.SwabDataset`, whose networks otherwise learn the black
    (``kdfvote train --dataset toy --backgrounds DIR``). Every other attribute is the wrapped
    dataset's.
    """

    def __init__(
        self,
        dataset: BatchRenderedDataset,
        photos: PhotoBackgrounds | None = None,
        *,
        seed: int = 0,
        plain: float = 0.3,
        procedural: float = 0.2,
    ) -> None:
        if not (0.0 <= plain <= 1.0 and 0.0 <= procedural <= 1.0 and plain + procedural <= 1.0):
            raise ValueError(
                f"plain, procedural: expected probabilities summing to <= 1, got {plain}, "
                f"{procedural}"
            )
        self.dataset, self.photos = dataset, photos
        self.seed, self.plain, self.procedural = int(seed), float(plain), float(procedural)
        self.n = len(dataset)

    def __getattr__(self, name: str):
        # only called for what this class lacks; "dataset" itself guards unpickling
        if name == "dataset" or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def items(self, indices) -> list[dict]:
        idx = [self._index(i) for i in indices]
        out = []
        for i, item in zip(idx, self.dataset.items(idx), strict=True):
            image = np.asarray(item["image"])
            h, w = image.shape[:2]
            rng = np.random.default_rng([self.seed, 0xB6, i])
            bg = random_background(
                rng, w, h, self.photos, procedural=self.procedural, plain=self.plain
            )
            mask = np.asarray(item["mask"], bool)[..., None]
            out.append({**item, "image": np.where(mask, image, bg)})
        return out

    def __repr__(self) -> str:
        return f"OverBackgrounds({self.dataset!r}, photos={self.photos is not None})"
