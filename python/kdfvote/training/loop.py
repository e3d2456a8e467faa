"""The training loop (paper Sec. III-C): setup, resume, one step, logging and checkpoints.

:func:`train` runs AdamW with a linear warm-up and a cosine decay (:func:`lr_factor`), the
distance-limited soft-L1 KDF loss (or the symmetric permutation loss, or PVNet's direction loss)
plus a BCE mask loss, mixed precision on CUDA (bf16 autocast on CPUs with native bf16), a tqdm
bar, a JSONL metrics log and atomic single-file checkpoints it can resume from exactly. Under
``torchrun`` it trains with DistributedDataParallel (:mod:`kdfvote.training.distributed`); rank 0
alone logs, shows progress and checkpoints.

The parts, each a function: :func:`_setup` (seeds, device, process group, data, model,
optimiser), :func:`_open_run_files` (the run's folder, resume, ``config.json``), :func:`_step`
(forward, losses, backward, optimiser step), :class:`_Metrics` (the logged running means) and
:class:`_Loop` (epochs, logging and checkpoints around the steps).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from .. import kdf as _kdf
from ..checkpoint import load_checkpoint, save_checkpoint
from ..losses import (
    beyond_hinge_loss,
    direction_loss,
    distance_limited_kdf_loss,
    kdf_loss,
    mask_loss,
    segmentation_loss,
    symmetric_kdf_loss,
)
from ..model import KDFNet, cpu_bf16
from .config import CHECKPOINT_NAME, LOG_NAME, TrainConfig, check_config
from .dataset import EpochBatches, KDFTrainingSet, Source, make_source, worker_init
from .distributed import global_normalisation, rescale_by_count, setup_distributed, wrap_ddp
from .run_dir import prepare_out_dir, trim_log

__all__ = ["RunSummary", "lr_factor", "train"]


@dataclass(frozen=True)
class RunSummary:
    """What :func:`train` returns.

    Attributes:
        out_dir, checkpoint, log: the run's folder, checkpoint file and JSONL log.
        steps: optimisation steps done in total (including those before a resume).
        epoch: epochs completed (fractional).
        loss, loss_kdf, loss_mask: losses at the last step.
        loss_amodal: the amodal head's loss at the last step (nan: no such head).
        images_per_s: training throughput of this invocation (data loading included), all
            ranks together.
        elapsed_s: wall time of this invocation.
        device: the torch device used (this rank's).
        world_size: the number of processes that trained (1 without torchrun).
    """

    out_dir: str
    checkpoint: str
    log: str
    steps: int
    epoch: float
    loss: float
    loss_kdf: float
    loss_mask: float
    images_per_s: float
    elapsed_s: float
    device: str
    history: list[dict[str, Any]] = field(default_factory=list, repr=False)
    world_size: int = 1
    loss_amodal: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("history")
        return d


def lr_factor(step: int, total_steps: int, warmup_steps: int, min_lr_ratio: float) -> float:
    """Learning-rate multiplier for the step ``step`` (0-based): linear warm-up, cosine decay.

    ``(step + 1) / warmup_steps`` during warm-up, then ``min_lr_ratio + (1 - min_lr_ratio) *
    (1 + cos(pi * p)) / 2`` with p going from 0 to 1 over the remaining steps.
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    rest = max(1, total_steps - warmup_steps)
    p = min(1.0, (step - warmup_steps) / rest)
    return min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * p))


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _symmetry(perms: Any, k: int) -> list[list[int]] | None:
    if perms is None:
        return None
    p = [[int(v) for v in row] for row in perms]
    if any(sorted(row) != list(range(k)) for row in p):
        raise ValueError(f"symmetry_perms: every row must be a permutation of 0..{k - 1}")
    if list(range(k)) not in p:
        p.insert(0, list(range(k)))
    return p if len(p) > 1 else None


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    decay: list[torch.nn.Parameter] = []
    no_decay: list[torch.nn.Parameter] = []
    for p in model.parameters():
        if p.requires_grad:
            (no_decay if p.ndim <= 1 else decay).append(p)
    return [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]


# Settings a resumed run must share with its checkpoint (they change the model or the data).
_MODEL_KEYS = ("backbone", "input_size", "r", "batch_size", "seed", "field")
_DDP_MSG = "batch_size: {b} must be a multiple of the world size {w} (it is the global batch)"
_LOSSES = ("loss", "loss_kdf", "loss_mask")


# ------------------------------------------------------------------------------------- setup
@dataclass
class _Run:
    """What the parts of the loop share: the config, the data, the model and its optimiser."""

    config: TrainConfig
    device: torch.device
    rank: int
    world: int
    own_group: bool  # the process group was created here (and is destroyed at the end)
    dataset: KDFTrainingSet
    default_name: str | None
    r: float
    num_keypoints: int
    steps_per_epoch: int
    total_steps: int
    perms: list[list[int]] | None
    model: KDFNet
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: Any  # torch.amp.GradScaler on CUDA with AMP, else None
    autocast: dict[str, Any]
    net: torch.nn.Module | None = None  # the model, wrapped in DDP under torchrun
    cfg_dict: dict[str, Any] = field(default_factory=dict)

    @property
    def main_rank(self) -> bool:
        return self.rank == 0

    @property
    def ckpt_path(self) -> str:
        return os.path.join(self.config.out_dir, CHECKPOINT_NAME)

    @property
    def log_path(self) -> str:
        return os.path.join(self.config.out_dir, LOG_NAME)


def _seed(config: TrainConfig, device: torch.device) -> None:
    """Threads, seeds and cuDNN's mode, before anything random happens."""
    if config.num_threads is not None:
        torch.set_num_threads(int(config.num_threads))
    torch.manual_seed(config.seed)
    np.random.seed(config.seed % 2**32)  # noqa: NPY002 - for third-party code only
    random.seed(config.seed)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = not config.deterministic
        torch.backends.cudnn.deterministic = config.deterministic


def _setup(config: TrainConfig, source: Source | None) -> _Run:
    """Seeds, device, process group, the training set, the model and its optimiser."""
    device = _resolve_device(config.device)
    _seed(config, device)
    rank, world, device, own_group = setup_distributed(device)
    if config.batch_size % world:
        raise ValueError(_DDP_MSG.format(b=config.batch_size, w=world))
    default_name = None
    if source is None:
        source = make_source(config)
        default_name = {"toy": "swab", "bop": f"obj_{config.obj_id or 0:06d}"}.get(config.dataset)
    dataset = KDFTrainingSet.from_config(source, config)
    r = dataset.r  # config.r, else radius_for_size of the input size
    n = len(dataset)
    steps_per_epoch = n // config.batch_size
    if steps_per_epoch < 1:
        raise ValueError(f"dataset: {n} items are fewer than batch_size={config.batch_size}")
    total_steps = (
        config.max_steps if config.max_steps is not None else config.epochs * steps_per_epoch
    )
    k = int(np.shape(source[0]["keypoints_2d"])[0])
    perms = _symmetry(
        config.symmetry_perms
        if config.symmetry_perms is not None
        else getattr(source, "symmetry_perms", None),
        k,
    )
    obj_ids = getattr(source, "obj_ids", None)
    model, optimizer, scheduler = _model_and_optimiser(
        config, k, r, total_steps, device, obj_ids if obj_ids and len(obj_ids) > 1 else None
    )
    use_amp = config.amp and device.type == "cuda"
    # bf16 needs no loss scaling (float32's exponent range); only where the CPU computes it natively
    use_bf16 = config.amp and device.type == "cpu" and cpu_bf16()
    autocast = {
        "device_type": device.type,
        "dtype": torch.float16 if use_amp else torch.bfloat16,
        "enabled": use_amp or use_bf16,
    }
    return _Run(
        config=config,
        device=device,
        rank=rank,
        world=world,
        own_group=own_group,
        dataset=dataset,
        default_name=default_name,
        r=r,
        num_keypoints=k,
        steps_per_epoch=steps_per_epoch,
        total_steps=total_steps,
        perms=perms,
        model=model,
        optimizer=optimizer,
        scheduler=scheduler,
        scaler=torch.amp.GradScaler("cuda") if use_amp else None,
        autocast=autocast,
    )


def _model_and_optimiser(
    config: TrainConfig,
    k: int,
    r: float,
    total_steps: int,
    device: torch.device,
    obj_ids: list[int] | None = None,
) -> tuple[KDFNet, torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler]:
    # channels-last: oneDNN (CPU) and cuDNN (tensor cores) convolutions are faster in NHWC
    pretrained = None if config.resume else config.pretrained  # resuming loads its own weights
    model = KDFNet(
        k,
        config.backbone,
        pretrained,
        r=r,
        field=config.field,
        num_objects=len(obj_ids) if obj_ids else 1,
        obj_ids=obj_ids,
        decoder=config.decoder,
        amodal=config.amodal,
    ).to(device)
    model = model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(_param_groups(model, config.weight_decay), lr=config.lr)
    # a plain lambda: LambdaLR's state dict (in the checkpoint) then holds no callable's state
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda s: lr_factor(s, total_steps, config.warmup_steps, config.min_lr_ratio),
    )
    return model, optimizer, scheduler


# ---------------------------------------------------------------------- run files and resume
def _open_run_files(run: _Run) -> int:
    """Prepare the run's folder, resume from ``config.resume`` if set, write ``config.json``;
    returns the step the run starts from."""
    config = run.config
    if run.main_rank:  # one rank owns the folder: the others would find rank 0's fresh run in it
        prepare_out_dir(config)
    if run.world > 1:
        torch.distributed.barrier()
    step = 0
    if config.resume:
        step = _resume(run)
        if run.main_rank:
            trim_log(run.log_path, step)
    elif run.main_rank:
        open(run.log_path, "w").close()
    run.cfg_dict = config.to_dict()
    if run.main_rank:
        with open(os.path.join(config.out_dir, "config.json"), "w") as f:
            json.dump(run.cfg_dict, f, indent=2)
    return step


def _resume(run: _Run) -> int:
    """Load the checkpoint's model, optimiser, schedule, scaler and RNG state; returns its step.

    Raises:
        ValueError: the checkpoint is of another run (model settings, keypoints) or holds no
            optimiser state.
    """
    config = run.config
    assert config.resume is not None  # only called when resuming
    ckpt = load_checkpoint(config.resume, map_location="cpu")
    old = ckpt.get("config") or {}
    for key in _MODEL_KEYS:
        if key in old and old[key] != getattr(config, key):
            raise ValueError(
                f"resume: the checkpoint was trained with {key}={old[key]!r}, "
                f"the config has {getattr(config, key)!r}"
            )
    if ckpt["model_args"]["num_keypoints"] != run.num_keypoints:
        raise ValueError(
            f"resume: checkpoint has {ckpt['model_args']['num_keypoints']} "
            f"keypoints, the data {run.num_keypoints}"
        )
    if ckpt.get("optimizer") is None or ckpt.get("scheduler") is None:
        raise ValueError(
            f"resume: {config.resume} holds no optimizer / scheduler state; "
            "start a new run from its weights with pretrained instead"
        )
    run.model.load_state_dict(ckpt["model"])
    run.optimizer.load_state_dict(ckpt["optimizer"])
    run.scheduler.load_state_dict(ckpt["scheduler"])
    if run.scaler is not None and ckpt.get("scaler"):
        run.scaler.load_state_dict(ckpt["scaler"])
    torch.set_rng_state(ckpt["rng"]["torch"])
    return int(ckpt["step"])


def _save(run: _Run, at_step: int) -> None:
    """Write the run's checkpoint (atomically; the format is :mod:`kdfvote.checkpoint`'s)."""
    save_checkpoint(
        run.ckpt_path,
        run.model,
        input_size=(run.config.input_size, run.config.input_size),
        object_name=run.dataset.object_name or run.default_name,
        keypoints_3d=run.dataset.keypoints_3d,
        symmetry_perms=run.perms,
        config=run.cfg_dict,
        optimizer=run.optimizer,
        scheduler=run.scheduler,
        scaler=run.scaler,
        step=at_step,
        epoch=at_step // run.steps_per_epoch,
    )


# -------------------------------------------------------------------------------- one step
def _loader(run: _Run, epoch: int, start_batch: int) -> DataLoader:
    """Epoch ``epoch``'s batches from ``start_batch`` on (this rank's slices under DDP)."""
    config = run.config
    gen = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
    return DataLoader(
        run.dataset,
        batch_sampler=EpochBatches(
            len(run.dataset),
            config.batch_size,
            config.seed,
            epoch,
            start_batch,
            rank=run.rank,
            world_size=run.world,
        ),
        num_workers=config.num_workers,
        worker_init_fn=worker_init if config.num_workers > 0 else None,
        generator=gen,
        pin_memory=run.device.type == "cuda",
    )


def _field_loss(run: _Run, out: dict[str, torch.Tensor], target: torch.Tensor, mask: torch.Tensor):
    """The field's loss of one batch (the rank's share of the global batch's under DDP)."""
    config, perms, r = run.config, run.perms, run.r
    if config.field == "direction":
        l_kdf = direction_loss(out["direction"].float(), target, mask)
    elif perms is not None:
        l_kdf = symmetric_kdf_loss(
            out["kdf"].float(), target, perms, e=config.e, max_distance=config.max_distance, r=r
        )
    elif config.max_distance is not None:
        l_kdf = distance_limited_kdf_loss(
            out["kdf"].float(), target, e=config.e, max_distance=config.max_distance, r=r
        )
    else:
        l_kdf = kdf_loss(out["kdf"].float(), target, e=config.e)
    if run.world > 1:
        l_kdf = global_normalisation(l_kdf, config, perms, target, mask, r, run.world)
    far = _beyond_loss(run, out, target)
    return l_kdf if far is None else l_kdf + far


def _beyond_loss(run: _Run, out: dict[str, torch.Tensor], target: torch.Tensor):
    """The weighted hinge beyond ``max_distance`` (its own mean over its own count), or None."""
    config = run.config
    if not (
        config.field == "distance"
        and run.perms is None
        and config.max_distance is not None
        and config.beyond_weight > 0
    ):
        return None
    l_far = beyond_hinge_loss(
        out["kdf"].float(), target, e=config.e, max_distance=config.max_distance, r=run.r
    )
    if run.world > 1:
        far = _kdf.decode(target.detach(), run.r) >= config.max_distance
        l_far = rescale_by_count(l_far, far.sum(), run.world)
    return config.beyond_weight * l_far


def _step(
    run: _Run, batch: dict[str, Any], step: int, on_backward: Callable | None
) -> tuple[dict[str, torch.Tensor], float, int]:
    """Forward, losses, backward and the optimiser's step on one batch.

    Returns:
        The losses (this rank's), the learning rate the step used and the number of images of
        the global batch.
    """
    config, device = run.config, run.device
    image = (
        batch["image"].to(device, non_blocking=True).contiguous(memory_format=torch.channels_last)
    )
    target = batch["kdf"].to(device, non_blocking=True)
    mask = batch["mask"].to(device, non_blocking=True)
    assert run.net is not None
    objects = batch.get("obj_index")
    with torch.autocast(**run.autocast):
        out = run.net(image) if objects is None else run.net(image, objects.to(device))
    l_kdf = _field_loss(run, out, target, mask)
    if objects is None:
        l_mask = mask_loss(out["mask"].float(), mask, dice_weight=config.dice_weight)
    else:  # several objects: cross-entropy over the classes
        l_mask = segmentation_loss(out["mask"].float(), batch["seg"].to(device))
    loss = l_kdf + config.mask_weight * l_mask
    losses = {"loss_kdf": l_kdf, "loss_mask": l_mask}
    if "amodal" in out:  # the whole silhouette, hidden parts included: as a one-object mask
        amodal = batch["amodal"].to(device, non_blocking=True)
        losses["loss_amodal"] = mask_loss(out["amodal"].float(), amodal)
        loss = loss + config.mask_weight * losses["loss_amodal"]
    lr = _backward(run, loss, step, on_backward)
    # every rank's slice has the same size
    return {"loss": loss, **losses}, lr, image.shape[0] * run.world


def _backward(run: _Run, loss: torch.Tensor, step: int, on_backward: Callable | None) -> float:
    """Backward (loss-scaled under CUDA fp16 AMP), clipping, the optimiser's and the schedule's
    step; returns the learning rate the step used."""
    config, optimizer, scaler = run.config, run.optimizer, run.scaler
    optimizer.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(loss).backward()
        if on_backward is not None:
            on_backward(step, run.model)
        if config.grad_clip is not None:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(run.model.parameters(), config.grad_clip)
        scaler.step(optimizer)
        scaler.update()
    else:
        loss.backward()
        if on_backward is not None:
            on_backward(step, run.model)
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(run.model.parameters(), config.grad_clip)
        optimizer.step()
    lr = optimizer.param_groups[0]["lr"]
    run.scheduler.step()
    return lr


# ---------------------------------------------------------------------------------- logging
class _Metrics:
    """The losses' running means since the last log line, the throughput, the logged rows."""

    def __init__(self, world: int) -> None:
        self.world = world
        self.history: list[dict[str, Any]] = []
        self.last = dict.fromkeys(_LOSSES, math.nan)
        self.images_done = 0
        self._reset()

    def _reset(self) -> None:
        self.window = dict.fromkeys(_LOSSES, 0.0)
        self.steps, self.images, self.t0 = 0, 0, time.perf_counter()

    def add(self, vals: dict[str, torch.Tensor], images: int) -> None:
        self.steps += 1
        self.images += images
        self.images_done += images
        if self.world > 1:  # log the global batch's losses: the mean of the ranks' means
            both = torch.stack([v.detach().float() for v in vals.values()])
            torch.distributed.all_reduce(both)
            vals = dict(zip(vals, both / self.world, strict=True))
        for key, v in vals.items():  # loss_amodal too, for a network with that head
            self.window[key] = self.window.get(key, 0.0) + float(v.detach())
        self.last = {key: float(v.detach()) for key, v in vals.items()}

    def row(self, step: int, steps_per_epoch: int, lr: float) -> dict[str, Any]:
        """The log row of the steps since the last one (and start a new window)."""
        rec = {
            "step": step,
            "epoch": round(step / steps_per_epoch, 6),
            **{key: self.window[key] / self.steps for key in self.window},
            "lr": lr,
            "images_per_s": self.images / max(time.perf_counter() - self.t0, 1e-9),
            "window": self.steps,
            "world_size": self.world,
        }
        self.history.append(rec)
        self._reset()
        return rec


# ------------------------------------------------------------------------------------- loop
class _Loop:
    """Epochs of steps, with the log rows, the progress bar and the periodic checkpoints."""

    def __init__(self, run: _Run, step: int, log: IO[str], on_backward: Callable | None) -> None:
        from tqdm.auto import tqdm

        self.run, self.step, self.saved_at = run, step, step
        self.log, self.on_backward = log, on_backward
        self.metrics = _Metrics(run.world)
        self.bar = tqdm(
            total=run.total_steps,
            initial=step,
            disable=not (run.config.progress and run.main_rank),
            desc="train",
            dynamic_ncols=True,
        )

    def epoch(self) -> None:
        """The rest of the current epoch (or of the run, if it ends first)."""
        run, config = self.run, self.run.config
        epoch, start_batch = divmod(self.step, run.steps_per_epoch)
        run.dataset.set_epoch(epoch)
        for batch in _loader(run, epoch, start_batch):
            vals, lr, images = _step(run, batch, self.step, self.on_backward)
            self.step += 1
            self.metrics.add(vals, images)
            if self.step % config.log_every == 0 or self.step == run.total_steps:
                rec = self.metrics.row(self.step, run.steps_per_epoch, lr)
                self.log.write(json.dumps(rec) + "\n")
                self.log.flush()
                self.bar.set_postfix(loss=f"{rec['loss']:.4f}", lr=f"{lr:.2e}")
            self.bar.update(1)
            if config.checkpoint_every and self.step % config.checkpoint_every == 0:
                if run.main_rank:
                    _save(run, self.step)
                self.saved_at = self.step
            if self.step >= run.total_steps:
                break


def train(
    config: TrainConfig,
    *,
    source: Source | None = None,
    on_backward: Callable[[int, torch.nn.Module], None] | None = None,
) -> RunSummary:
    """Train (or resume training) a :class:`kdfvote.model.KDFNet`, on one device or under
    ``torchrun`` with DistributedDataParallel (see :mod:`kdfvote.training`).

    Args:
        config: the hyperparameters.
        source: item dicts to train on; None builds ``config.dataset``. Its attributes
            ``keypoints_3d``, ``object_name`` / ``name`` and ``symmetry_perms`` go into the
            checkpoint (and the last is used when ``config.symmetry_perms`` is None).
        on_backward: called as ``on_backward(step, model)`` after each backward pass (under DDP
            after the gradient all-reduce), before clipping and the optimizer step, with the
            0-based step and the unwrapped model (for tests and gradient monitors; the gradients
            are loss-scaled under CUDA fp16 AMP).

    Returns:
        A :class:`RunSummary`; ``history`` holds the logged metrics of this invocation.
    """
    t_start = time.perf_counter()
    check_config(config, need_data=source is None)  # before any file is touched
    run = _setup(config, source)
    step = _open_run_files(run)
    run.net = wrap_ddp(run.model, run.device, config.sync_bn) if run.world > 1 else run.model
    run.model.train()
    with open(run.log_path if run.main_rank else os.devnull, "a") as log:
        loop = _Loop(run, step, log, on_backward)
        while loop.step < run.total_steps:
            loop.epoch()
    loop.bar.close()
    step = loop.step
    if run.main_rank and (loop.saved_at != step or not os.path.exists(run.ckpt_path)):
        _save(run, step)
    if run.world > 1:
        torch.distributed.barrier()  # the checkpoint is written before any rank returns
        if run.own_group:
            torch.distributed.destroy_process_group()
    elapsed = time.perf_counter() - t_start
    return RunSummary(
        out_dir=config.out_dir,
        checkpoint=run.ckpt_path,
        log=run.log_path,
        steps=step,
        epoch=step / run.steps_per_epoch,
        images_per_s=loop.metrics.images_done / max(elapsed, 1e-9),
        elapsed_s=elapsed,
        device=str(run.device),
        history=loop.metrics.history,
        world_size=run.world,
        **{k: v for k, v in loop.metrics.last.items() if k in _LOSSES},
        loss_amodal=loop.metrics.last.get("loss_amodal", math.nan),
    )
