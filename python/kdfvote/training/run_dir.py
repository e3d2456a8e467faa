"""A training run's folder: refuse to clobber another run, clean up after an interrupted one.

A run's folder holds ``checkpoint.pt``, ``metrics.jsonl`` and ``config.json``
(:data:`kdfvote.training.config.CHECKPOINT_NAME`, ``LOG_NAME``).
"""

from __future__ import annotations

import json
import os

from .._io import atomic_write
from .config import CHECKPOINT_NAME, TrainConfig

__all__ = ["prepare_out_dir", "trim_log"]

#: Files of a run in its folder; a folder holding any of them holds a run.
_RUN_FILES = ("checkpoint.pt", "metrics.jsonl", "config.json")


def prepare_out_dir(config: TrainConfig) -> None:
    """Make ``config.out_dir`` ready for the run, refusing to clobber another run.

    A folder that holds a run (``checkpoint.pt``, ``metrics.jsonl`` or ``config.json``) is
    refused unless ``config.resume`` (the run continues, its log is trimmed to the checkpoint's
    step) or ``config.overwrite`` (the old run's files are removed first). Stale ``.tmp-*``
    checkpoint files of an interrupted write are removed in either case.

    Raises:
        FileExistsError: the folder holds another run.
        NotADirectoryError: ``out_dir`` (or a folder above it) is a file.
    """
    out = os.fspath(config.out_dir)
    if os.path.exists(out) and not os.path.isdir(out):
        raise NotADirectoryError(f"out_dir: {out} exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(out))
    while parent and not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if parent and not os.path.isdir(parent):
        raise NotADirectoryError(f"out_dir: {parent} (above {out}) is a file, not a folder")
    if os.path.isdir(out):
        found = [f for f in _RUN_FILES if os.path.exists(os.path.join(out, f))]
        if found and not (config.resume or config.overwrite):
            raise FileExistsError(
                f"out_dir: {out} already holds a run ({', '.join(found)}); continue it with "
                f"--resume {os.path.join(out, CHECKPOINT_NAME)}, replace it with --overwrite, "
                "or choose another --out"
            )
        if found and config.overwrite and not config.resume:
            for f in found:
                os.unlink(os.path.join(out, f))
        for name in os.listdir(out):
            if name.startswith(".tmp-") and name.endswith(".pt"):
                try:
                    os.unlink(os.path.join(out, name))
                except FileNotFoundError:  # pragma: no cover - removed by someone else
                    pass
    os.makedirs(out, exist_ok=True)


def trim_log(path: str, last_step: int) -> None:
    """Keep only the lines of a JSONL log up to ``last_step`` (after a resume)."""
    if not os.path.exists(path):
        return
    with open(path) as f:
        lines = [ln for ln in f if ln.strip() and json.loads(ln).get("step", 0) <= last_step]
    atomic_write(path, "".join(lines))
