"""``kdfvote.train``: the training API under its old name, and ``python -m kdfvote.train``.

The code lives in :mod:`kdfvote.training` (config, dataset, loop, distributed helpers) and the
command in :mod:`kdfvote.cli.train`; this module re-exports their public names so that
``from kdfvote.train import train, TrainConfig`` and ``torchrun ... -m kdfvote.train ...`` keep
working. The command's pieces (``add_arguments``, ``config_from_args``, ``run``, ``main``) load on
first use, so importing this module does not import argparse.
"""

from __future__ import annotations

import importlib
import sys
from typing import TYPE_CHECKING, Any

from .training import (
    CHECKPOINT_NAME,
    LOG_NAME,
    KDFTrainingSet,
    RunSummary,
    TrainConfig,
    lr_factor,
    train,
)

if TYPE_CHECKING:  # loaded by __getattr__ on first use
    from .cli.train import add_arguments, config_from_args, run

__all__ = [
    "CHECKPOINT_NAME",
    "LOG_NAME",
    "KDFTrainingSet",
    "RunSummary",
    "TrainConfig",
    "add_arguments",
    "config_from_args",
    "lr_factor",
    "run",
    "train",
]

_CLI_NAMES = ("add_arguments", "config_from_args", "run", "main")


def __getattr__(name: str) -> Any:
    if name in _CLI_NAMES:
        return getattr(importlib.import_module("kdfvote.cli.train"), name)
    raise AttributeError(f"module 'kdfvote.train' has no attribute {name!r}")


if __name__ == "__main__":  # pragma: no cover - python -m kdfvote.train / torchrun -m
    sys.exit(importlib.import_module("kdfvote.cli.train").main())
