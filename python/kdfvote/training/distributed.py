"""DistributedDataParallel under ``torchrun``: the process group, BatchNorm synchronised over the
ranks, and losses normalised over the whole global batch.

``batch_size`` stays the global batch: each rank trains on a contiguous slice of it
(:class:`kdfvote.training.dataset.EpochBatches`), BatchNorm statistics are those of the whole
batch (``torch.nn.SyncBatchNorm`` on CUDA, :class:`CPUSyncBatchNorm`'s all-reduce of the channel
sums on the CPU), and a count-normalised loss is rescaled by the rank's share of the batch's count
(:func:`global_normalisation`), so a step on N ranks is the single-process step on the batch.
"""

from __future__ import annotations

import os

import torch

from .. import kdf as _kdf

__all__ = [
    "CPUSyncBatchNorm",
    "global_normalisation",
    "rescale_by_count",
    "setup_distributed",
    "wrap_ddp",
]


class _AllReduceSum(torch.autograd.Function):
    """Sum over the ranks; its gradient is the sum of the ranks' gradients."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        y = x.clone()
        torch.distributed.all_reduce(y)
        return y

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:  # noqa: D102
        g = g.clone()
        torch.distributed.all_reduce(g)
        return g


class CPUSyncBatchNorm(torch.nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are those of all ranks' batches (CPU / gloo;
    ``torch.nn.SyncBatchNorm`` is CUDA-only). Same parameters, buffers and state-dict keys."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dist = torch.distributed
        if not (
            self.training
            and dist.is_available()
            and dist.is_initialized()
            and dist.get_world_size() > 1
        ):
            return super().forward(x)
        xf = x.float()
        c = xf.shape[1]
        count = xf.new_tensor([xf.numel() / c])
        stats = _AllReduceSum.apply(torch.cat([xf.sum((0, 2, 3)), (xf * xf).sum((0, 2, 3)), count]))
        n = stats[-1]
        mean = stats[:c] / n
        var = (stats[c : 2 * c] / n - mean * mean).clamp_min(0.0)
        if self.track_running_stats:
            with torch.no_grad():
                # set whenever track_running_stats is (BatchNorm's buffers are Optional in typing)
                assert self.num_batches_tracked is not None
                assert self.running_mean is not None and self.running_var is not None
                self.num_batches_tracked.add_(1)
                m = (
                    (1.0 / float(self.num_batches_tracked))
                    if self.momentum is None
                    else self.momentum
                )
                unbiased = var * (n / (n - 1).clamp_min(1.0))
                self.running_mean.mul_(1 - m).add_(mean.detach(), alpha=m)
                self.running_var.mul_(1 - m).add_(unbiased.detach(), alpha=m)
        y = (xf - mean.view(1, c, 1, 1)) * torch.rsqrt(var + self.eps).view(1, c, 1, 1)
        if self.affine:
            y = y * self.weight.view(1, c, 1, 1) + self.bias.view(1, c, 1, 1)
        return y.to(x.dtype)


def setup_distributed(device: torch.device) -> tuple[int, int, torch.device, bool]:
    """(rank, world_size, device, whether the process group was created here) under torchrun
    (``WORLD_SIZE`` > 1: NCCL on CUDA with the rank's ``cuda:LOCAL_RANK``, else gloo)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, device, False
    dist = torch.distributed
    if device.type == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    created = False
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        created = True
    return dist.get_rank(), dist.get_world_size(), device, created


def global_normalisation(l_kdf, config, perms, target, mask, r, world):
    """Rescale a rank's count-normalised field loss ``S_r / C_r`` to ``W S_r / sum_q C_q``:
    DDP's gradient average then gives the gradient of ``sum_q S_q / sum_q C_q``, the loss of
    the whole batch (the distance-limited KDF loss counts the elements within max_distance,
    the direction loss the object's pixels; the other losses are plain means, exact already)."""
    if config.field == "direction":
        count = (mask != 0).sum()
    elif perms is None and config.max_distance is not None:
        count = (_kdf.decode(target.detach(), r) < config.max_distance).sum()
    else:
        return l_kdf
    return rescale_by_count(l_kdf, count, world)


def rescale_by_count(loss, count, world: int):
    """``S_r / C_r`` -> ``W S_r / sum_q C_q`` (see :func:`global_normalisation`)."""
    count = count.to(torch.float64)
    total = count.clone()
    torch.distributed.all_reduce(total)
    return loss * (count * world / total.clamp_min(1.0)).to(loss.dtype)


def wrap_ddp(model: torch.nn.Module, device: torch.device, sync_bn: bool) -> torch.nn.Module:
    if sync_bn and device.type == "cuda":
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    elif sync_bn:
        for m in model.modules():
            if type(m) is torch.nn.BatchNorm2d:
                m.__class__ = CPUSyncBatchNorm
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)
