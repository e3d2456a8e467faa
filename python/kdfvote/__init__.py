"""kdfvote: KDFNet keypoint distance fields, RANSAC distance voting and PnP for 6D object pose.

The vote runs in a Rust core (``kdfvote._core``); ``kdfvote.reference`` is the same vote in plain
NumPy. The network (``kdfvote.model``), geometry, metrics and data modules load their heavier
dependencies (torch, OpenCV, SciPy) only when imported.
"""

from __future__ import annotations

import importlib
import logging
import os
from typing import TYPE_CHECKING, Any

from . import _core
from .voting import VoteResult, vote

__version__: str = _core.__version__

# Library modules log to ``logging.getLogger(__name__)`` under this logger and never print; an
# application (the ``kdfvote`` command, say) attaches its own handlers.
logging.getLogger(__name__).addHandler(logging.NullHandler())

# Submodules importable as attributes (``kdfvote.geometry``) without importing them eagerly.
_SUBMODULES = (
    "reference",
    "sampling",
    "direction",
    "kdf",
    "losses",
    "model",
    "keypoints",
    "geometry",
    "data",
    "axial",
    "pipeline",
    "train",
    "training",
    "evaluation",
    "weights",
    "export",
    "viz",
)

__all__ = ["VoteResult", "__version__", "vote", *_SUBMODULES]

if TYPE_CHECKING:
    from . import reference, sampling  # noqa: F401


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'kdfvote' has no attribute {name!r}")


# Rayon's worker threads do not survive fork(): a forked child (a DataLoader worker, say) drops the
# parent's pools and builds its own on first use.
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_core._after_fork_in_child)
