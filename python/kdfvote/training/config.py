"""The configuration of a training run: :class:`TrainConfig` and its validation.

:meth:`TrainConfig.validate` checks every field (types, ranges, choices, files that must exist)
before :func:`kdfvote.training.train` touches any file, so a bad setting fails before a run's
folder is written to. A config is stored in its checkpoints as a plain dict (``to_dict``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .._checks import is_int
from ..losses import DEFAULT_E
from ..model import BACKBONES, FIELDS

__all__ = ["CHECKPOINT_NAME", "LOG_NAME", "MACHINE_KEYS", "TrainConfig", "check_config"]

#: The run's checkpoint and JSONL metrics log, in ``TrainConfig.out_dir``.
CHECKPOINT_NAME = "checkpoint.pt"
LOG_NAME = "metrics.jsonl"

#: Settings of the machine rather than of the run: ``kdfvote train --resume`` does not take them
#: from the checkpoint.
MACHINE_KEYS = ("device", "num_workers", "progress", "num_threads", "overwrite")


@dataclass
class TrainConfig:
    """Every hyperparameter of a training run (stored in its checkpoints).

    Attributes:
        out_dir: folder for ``checkpoint.pt``, ``metrics.jsonl`` and ``config.json``.
        dataset: "toy" (``kdfvote.data.toy.SwabDataset``), "bop" (``kdfvote.data.synth``) or
            "mesh" (``kdfvote.data.object_crops.ObjectCrops``: renders of ``meshes`` over
            ``backgrounds``, one network for all of them); ignored when :func:`train` gets a
            ``source``.
        dataset_size: number of toy / synthetic images.
        data_root: BOP root folder (dataset "bop").
        obj_id: BOP object id (dataset "bop").
        fps_keypoints: dataset "bop": farthest-point-sampled keypoints on the model; K is this
            plus one (the bounding-box centre), 9 by default as in PVNet and the paper.
        scene_size: dataset "toy": side of the rendered scenes in pixels (None: ``input_size``).
        meshes: dataset "mesh": PLY or OBJ files, one object each.
        mesh_unit: dataset "mesh": the meshes' unit, "mm", "cm", "m" or "auto" (a PLY comment
            naming the unit, else metres when the largest mesh is under 5 units across, else mm);
            poses and distances are in millimetres.
        obj_ids: dataset "mesh": the objects' ids (default: the number in ``obj_000005.ply``-style
            names, else 1, 2, ...).
        camera: dataset "mesh": ``[fx, fy, cx, cy]`` of the camera the model will see through
            (default: LINEMOD's), with ``image_size`` ``[W, H]`` (default 640 x 480).
        distance: dataset "mesh": ``[min, max]`` depth of the objects in mm (default: where the
            largest object spans 15-50 % of the image's shorter side).
        min_elevation_deg: dataset "mesh": the lowest camera elevation above the model's x-y
            plane (the camera views the model's upper hemisphere from here up to 90).
        inplane_deg: dataset "mesh": the largest in-plane turn of the camera away from the
            model's +z pointing up in the image (180: any). An upright camera over objects
            standing on a table needs far fewer views learned: LINEMOD's own templates span
            +-45 (Hinterstoisser et al., ACCV 2012).
        occluders: dataset "mesh": ``[min, max]`` count of the other meshes drawn in front of
            the object (0.7-0.95 of its depth, so that they hide part of it).
        distractors: dataset "mesh": ``[min, max]`` count of the other meshes drawn around and
            behind it (0.95-1.4 of its depth), the clutter a detector's box also holds.
        min_visib: dataset "mesh": a scene where less than this fraction of the object is
            visible is drawn again (BOP's test targets go down to 0.1).
        specular: dataset "mesh": ``[min, max]`` strength in [0, 1] of a white Blinn-Phong
            highlight drawn for each scene (``[0, 0]``: Lambert alone, the scenes of before).
        backgrounds: a folder of photographs to render over. Dataset "mesh": the objects' crops
            over them (None: procedural clutter). Dataset "toy": the swab scenes over flat
            colours (black among them), procedural clutter and these photographs
            (``kdfvote.data.backgrounds.OverBackgrounds``; None: the set's black).
        decoder: efficientnet-lite0's decoder settings (``kdfvote.model.DEFAULT_DECODER``).
        amodal: dataset "mesh": train the network's amodal head too, each object's whole
            silhouette with its hidden parts (``KDFNet(amodal=True)``), which the silhouette fit
            then compares with; from weights without the head, it starts as the segmentation.
        field: "distance" (KDFNet's fields, soft-L1) or "direction" (PVNet's unit vectors,
            smooth-L1 over the object's pixels), ``kdfvote.model.FIELDS``.
        crop: "object" (``crop_around``: the object's box scaled to ``input_size``) or "window"
            (``random_window``: an ``input_size`` window at the scene's own pixel scale, for a
            network that then runs on whole scenes larger than its training crops).
        backbone: ResNet encoder, one of ``kdfvote.model.BACKBONES``.
        pretrained: local torchvision ResNet state dict or kdfvote checkpoint to start from, or
            "imagenet" (efficientnet-lite0: the weights of the ``[efficientnet]`` extra).
        input_size: side of the square training crops in pixels.
        r: r of t = log(D / r); None gives ``kdf.radius_for_size(input_size, input_size)``.
        epochs: passes over the data (used when ``max_steps`` is None).
        max_steps: total optimisation steps; overrides ``epochs``.
        batch_size: images per step (the last incomplete batch of an epoch is dropped).
        lr: peak learning rate of AdamW.
        weight_decay: AdamW decoupled weight decay (not applied to biases and BatchNorm).
        warmup_steps: linear warm-up from 0 to ``lr``, then cosine decay to ``lr * min_lr_ratio``.
        min_lr_ratio: final learning rate as a fraction of ``lr``.
        grad_clip: clip the global gradient norm to this (None: no clipping).
        e: soft-L1 threshold of the KDF loss (units of t).
        max_distance: train the KDF only on elements within this many pixels of the keypoint
            (the paper's 64); None trains on all elements.
        beyond_weight: with ``max_distance``, weight of the hinge that keeps predictions beyond
            the limit at or above it (``distance_limited_kdf_loss(beyond=...)``), so that the
            vote's ``max_distance`` filter drops those pixels; 0 is the paper's plain loss.
        mask_weight: weight of the mask loss.
        dice_weight: weight of the dice term of the mask loss.
        symmetry_perms: (P, K) keypoint permutations for an object with discrete symmetries (the
            identity is added if missing); None: no symmetry (or the source's ``symmetry_perms``).
        augment: random crops and photometric augmentation.
        photometric: the photometric jitter's settings (``kdfvote.data.augment.
            PHOTOMETRIC_SETTINGS`` names, e.g. ``{"blur_prob": 0.7, "noise_std": [0, 12]}``);
            None: its defaults. A resumed run may change them.
        sensor_resolution: show crops rendered at the input size (``--mesh``) at the resolution
            the camera ``K`` would see them, jitter included
            (``kdfvote.data.augment.at_sensor_resolution``): a far object's crop is enlarged
            from few pixels, as the estimator's crop of a photograph is.
        num_workers: DataLoader worker processes (forked on Linux).
        log_every: write a metrics line every this many steps (and at the last step).
        checkpoint_every: write the checkpoint every this many steps (and at the end); 0: only at
            the end.
        resume: checkpoint to resume from (continues its run: step, optimizer, schedule).
        overwrite: replace a run already in ``out_dir`` (its checkpoint, log and config are
            removed first); without it (and without ``resume``) such a folder is refused.
        device: "auto" (CUDA if available), "cpu", "cuda", "cuda:1", ...
        amp: mixed precision: on CUDA autocast float16 + GradScaler; on the CPU bfloat16
            autocast where the CPU has native bf16 (``kdfvote.model.cpu_bf16``), else float32.
            Losses and the optimiser are float32 either way.
        num_threads: torch intra-op threads (None: torch's default).
        deterministic: on CUDA, deterministic cuDNN kernels instead of autotuned ones.
        seed: seeds everything (see :mod:`kdfvote.training`).
        progress: show a tqdm progress bar.
        sync_bn: under torchrun, synchronise BatchNorm statistics over the ranks (so a step on N
            ranks is the single-process step on the whole batch); False keeps per-rank
            statistics (less communication).
    """

    out_dir: str = "runs/kdfnet"
    dataset: str = "toy"
    dataset_size: int = 2000
    data_root: str | None = None
    obj_id: int | None = None
    fps_keypoints: int = 8
    scene_size: int | None = None
    meshes: list[str] | None = None
    mesh_unit: str = "auto"
    obj_ids: list[int] | None = None
    camera: list[float] | None = None
    image_size: list[int] | None = None
    distance: list[float] | None = None
    min_elevation_deg: float = 0.0
    inplane_deg: float = 180.0
    occluders: list[int] = dataclasses.field(default_factory=lambda: [0, 2])
    distractors: list[int] = dataclasses.field(default_factory=lambda: [0, 3])
    min_visib: float = 0.3
    specular: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    backgrounds: str | None = None
    decoder: dict[str, Any] | None = None
    amodal: bool = False
    field: str = "distance"
    crop: str = "object"
    backbone: str = "resnet18"
    pretrained: str | None = None
    input_size: int = 256
    r: float | None = None
    epochs: int = 20
    max_steps: int | None = None
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 500
    min_lr_ratio: float = 0.01
    grad_clip: float | None = 10.0
    e: float = DEFAULT_E
    max_distance: float | None = 64.0
    beyond_weight: float = 1.0
    mask_weight: float = 1.0
    dice_weight: float = 0.0
    symmetry_perms: list[list[int]] | None = None
    augment: bool = True
    photometric: dict[str, Any] | None = None
    sensor_resolution: bool = False
    num_workers: int = 2
    log_every: int = 10
    checkpoint_every: int = 1000
    resume: str | None = None
    overwrite: bool = False
    device: str = "auto"
    amp: bool = True
    num_threads: int | None = None
    deterministic: bool = False
    seed: int = 0
    progress: bool = True
    sync_bn: bool = True

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> TrainConfig:
        """Check every field (types, ranges, choices, files that must exist); returns self.

        :func:`train` calls it before it touches any file, so a bad setting fails before a run's
        folder is written to.

        Raises:
            TypeError, ValueError: naming the field at fault.
        """
        check_config(self)
        return self

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _is_int(v: Any) -> bool:
    return is_int(v)


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_)
    )


def _want_int(
    c: TrainConfig, name: str, lo: int, hi: int | None = None, optional: bool = False
) -> None:
    v = getattr(c, name)
    if v is None and optional:
        return
    rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
    if not _is_int(v):
        raise TypeError(f"{name}: expected an integer {rng}, got {v!r}")
    if v < lo or (hi is not None and v > hi):
        raise ValueError(f"{name}: expected an integer {rng}, got {v}")


def _want_real(
    c: TrainConfig,
    name: str,
    *,
    lo: float = 0.0,
    lo_open: bool = True,
    hi: float | None = None,
    optional: bool = False,
) -> None:
    v = getattr(c, name)
    if v is None and optional:
        return
    bound = (f"> {lo}" if lo_open else f">= {lo}") + ("" if hi is None else f" and <= {hi}")
    if not _is_real(v):
        raise TypeError(f"{name}: expected a finite number {bound}, got {v!r}")
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (hi is None or v <= hi)
    if not ok:
        raise ValueError(f"{name}: expected a finite number {bound}, got {v}")


def _want_choice(c: TrainConfig, name: str, choices: Sequence[str]) -> None:
    v = getattr(c, name)
    if v not in choices:
        raise ValueError(f"{name}: expected one of {sorted(choices)}, got {v!r}")


def check_config(c: TrainConfig, *, need_data: bool = True) -> None:
    """Every check of :meth:`TrainConfig.validate` (no file is touched); ``need_data=False``
    skips those of the dataset's own files (:func:`kdfvote.training.train` was given a
    ``source``)."""
    _check_data(c, need_data)
    _check_model_and_optimiser(c)
    _check_run(c)


def _check_data(c: TrainConfig, need_data: bool) -> None:
    if not isinstance(c.out_dir, (str, os.PathLike)) or not os.fspath(c.out_dir):
        raise ValueError(f"out_dir: expected a folder path, got {c.out_dir!r}")
    _want_choice(c, "dataset", ("toy", "bop", "mesh"))
    _want_int(c, "dataset_size", 1)
    if c.dataset == "bop" and need_data:
        if c.data_root is None or c.obj_id is None:
            raise ValueError("dataset 'bop': set data_root (--data-root) and obj_id (--obj-id)")
        if not os.path.isdir(c.data_root):
            raise ValueError(f"data_root: no such folder: {c.data_root}")
    _want_int(c, "obj_id", 0, optional=True)
    _want_int(c, "fps_keypoints", 3)
    _want_int(c, "scene_size", 16, 16384, optional=True)
    if c.photometric is not None:
        from ..data.augment import check_photometric

        check_photometric(c.photometric)
    _check_mesh_data(c, need_data)


def _real_list(c: TrainConfig, name: str, n: int) -> None:
    v = getattr(c, name)
    if v is None:
        return
    if not (isinstance(v, (list, tuple)) and len(v) == n and all(_is_real(x) for x in v)):
        raise ValueError(f"{name}: expected {n} numbers, got {v!r}")
    if not all(math.isfinite(float(x)) and float(x) > 0 for x in v):
        raise ValueError(f"{name}: expected finite numbers > 0, got {v!r}")


def _check_mesh_data(c: TrainConfig, need_data: bool) -> None:
    _want_choice(c, "mesh_unit", ("auto", "mm", "cm", "m"))
    _real_list(c, "camera", 4)
    _real_list(c, "image_size", 2)
    _real_list(c, "distance", 2)
    if c.distance is not None and float(c.distance[0]) > float(c.distance[1]):
        raise ValueError(f"distance: expected min <= max, got {c.distance!r}")
    _want_real(c, "min_elevation_deg", lo=-90.0, lo_open=False, hi=90.0)
    _want_real(c, "inplane_deg", lo_open=False, hi=180.0)
    for name in ("occluders", "distractors"):
        v = getattr(c, name)
        pair = isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_int(x) for x in v)
        if not (pair and 0 <= v[0] <= v[1] <= 20):
            want = "[min, max] integers, 0 <= min <= max <= 20"
            raise ValueError(f"{name}: expected {want}, got {v!r}")
    _want_real(c, "min_visib", lo=0.0, lo_open=False, hi=1.0)
    v = c.specular
    pair = isinstance(v, (list, tuple)) and len(v) == 2
    if not (pair and all(_is_real(x) for x in v) and 0 <= v[0] <= v[1] <= 1):
        raise ValueError(f"specular: expected [min, max] numbers, 0 <= min <= max <= 1, got {v!r}")
    if c.obj_ids is not None and not (
        isinstance(c.obj_ids, (list, tuple)) and all(_is_int(i) and i >= 0 for i in c.obj_ids)
    ):
        raise ValueError(f"obj_ids: expected a list of ints >= 0, got {c.obj_ids!r}")
    if c.decoder is not None and not isinstance(c.decoder, dict):
        raise ValueError(f"decoder: expected a dict of settings, got {c.decoder!r}")
    if not isinstance(c.amodal, bool):
        raise ValueError(f"amodal: expected true or false, got {c.amodal!r}")
    if c.amodal and c.dataset != "mesh":
        raise ValueError(f"amodal: needs dataset 'mesh' (whole silhouettes), got {c.dataset!r}")
    if c.dataset != "mesh" or not need_data:
        return
    if not c.meshes or not isinstance(c.meshes, (list, tuple)):
        raise ValueError("dataset 'mesh': give the meshes (--mesh obj.ply [--mesh other.ply])")
    for m in c.meshes:
        if not (isinstance(m, (str, os.PathLike)) and os.path.isfile(m)):
            raise ValueError(f"meshes: no such file: {m!r}")
        if not os.fspath(m).lower().endswith((".ply", ".obj")):
            raise ValueError(f"meshes: expected .ply or .obj files, got {m!r}")
    if c.obj_ids is not None and len(c.obj_ids) != len(c.meshes):
        raise ValueError(f"obj_ids: expected one id per mesh ({len(c.meshes)}), got {c.obj_ids!r}")
    if c.backgrounds is not None and not os.path.isdir(c.backgrounds):
        raise ValueError(f"backgrounds: no such folder: {c.backgrounds!r}")


def _check_model_and_optimiser(c: TrainConfig) -> None:
    _want_choice(c, "field", tuple(FIELDS))
    _want_choice(c, "crop", ("object", "window"))
    _want_choice(c, "backbone", tuple(BACKBONES))
    for name in ("pretrained", "resume"):
        v = getattr(c, name)
        if name == "pretrained" and v == "imagenet":
            if c.backbone != "efficientnet-lite0":
                raise ValueError(
                    "pretrained: 'imagenet' is for backbone 'efficientnet-lite0', "
                    f"not {c.backbone!r}"
                )
            continue
        if v is not None and not (isinstance(v, (str, os.PathLike)) and os.path.isfile(v)):
            raise ValueError(f"{name}: no such file: {v!r}")
    _want_int(c, "input_size", 16, 16384)
    _want_real(c, "r", optional=True)
    _want_int(c, "epochs", 1)
    _want_int(c, "max_steps", 1, optional=True)
    _want_int(c, "batch_size", 1)
    _want_real(c, "lr")
    _want_real(c, "weight_decay", lo_open=False)
    _want_int(c, "warmup_steps", 0)
    _want_real(c, "min_lr_ratio", lo_open=False, hi=1.0)
    _want_real(c, "grad_clip", optional=True)
    _want_real(c, "e")
    _want_real(c, "max_distance", optional=True)
    _want_real(c, "mask_weight", lo_open=False)
    _want_real(c, "dice_weight", lo_open=False)
    perms = c.symmetry_perms
    if perms is not None and not (
        isinstance(perms, (list, tuple))
        and perms
        and all(isinstance(row, (list, tuple)) and all(_is_int(v) for v in row) for row in perms)
    ):
        raise ValueError(
            f"symmetry_perms: expected a list of permutations (lists of ints), got {perms!r}"
        )


def _check_run(c: TrainConfig) -> None:
    """Logging, checkpoints, the machine's settings, the seed."""
    _want_int(c, "num_workers", 0, 256)
    _want_int(c, "log_every", 1)
    _want_int(c, "checkpoint_every", 0)
    _want_int(c, "num_threads", 1, 4096, optional=True)
    _want_int(c, "seed", 0, 2**63 - 1)
    for name in ("augment", "overwrite", "amp", "deterministic", "progress"):
        if not isinstance(getattr(c, name), (bool, np.bool_)):
            raise TypeError(f"{name}: expected a bool, got {getattr(c, name)!r}")
    if not isinstance(c.device, str):
        raise TypeError(f"device: expected a str, got {c.device!r}")
    if c.device != "auto":
        try:
            dev = torch.device(c.device)
        except (RuntimeError, ValueError) as e:
            raise ValueError(f"device: expected auto, cpu, cuda or cuda:N, got {c.device!r}") from e
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device: {c.device!r} asked for, but CUDA is not available")
