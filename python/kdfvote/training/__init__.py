"""Training the KDF network (paper Sec. III-C), on one device or under ``torchrun``.

- :mod:`~kdfvote.training.config`: :class:`TrainConfig`, every hyperparameter, and its
  validation.
- :mod:`~kdfvote.training.dataset`: :class:`KDFTrainingSet` (item dicts -> crops, augmentation,
  encoded fields), the epochs' batches, the loader's worker seeds.
- :mod:`~kdfvote.training.loop`: :func:`train` and :func:`lr_factor`.
- :mod:`~kdfvote.training.distributed`: DistributedDataParallel helpers.
- :mod:`~kdfvote.training.run_dir`: the run's folder.

``kdfvote train`` (:mod:`kdfvote.cli.train`) is the command.

Under ``torchrun --nproc_per_node N -m kdfvote.cli.train ...`` the loop runs on N processes with
``DistributedDataParallel`` (NCCL on CUDA, each rank on ``cuda:LOCAL_RANK``; gloo on the CPU).
``batch_size`` stays the global batch: each step's batch is the single-process one, split into N
contiguous equal slices by rank, and BatchNorm statistics are synchronised over the ranks
(``torch.nn.SyncBatchNorm`` on CUDA, an all-reduce of the channel sums on the CPU), so a step on N
ranks is a step on the concatenated batch; a run can therefore resume with another world size.
Losses normalised by a count (the distance-limited KDF loss: elements within max_distance; the
direction loss: object pixels) are rescaled by the rank's share of the batch's count, so they too
are the whole batch's. Rank 0 alone logs, shows progress and checkpoints; every ``metrics.jsonl``
row has ``world_size`` and an ``images_per_s`` that counts all ranks.

Reproducibility: ``torch.manual_seed(seed)`` before the model is built; epoch e's order is a
permutation drawn from ``SeedSequence(seed, spawn_key=(0, e))``; sample i of epoch e is augmented
with ``default_rng(SeedSequence(seed, spawn_key=(1, e, i)))``, whichever worker loads it; workers'
global NumPy / ``random`` / torch seeds come from the loader's generator seeded from (seed, epoch).
On the CPU the same config gives the same losses, and a run resumed from a checkpoint gives the
losses the uninterrupted run would have.
"""

from __future__ import annotations

from .config import CHECKPOINT_NAME, LOG_NAME, TrainConfig
from .dataset import KDFTrainingSet
from .loop import RunSummary, lr_factor, train

__all__ = [
    "CHECKPOINT_NAME",
    "LOG_NAME",
    "KDFTrainingSet",
    "RunSummary",
    "TrainConfig",
    "lr_factor",
    "train",
]
