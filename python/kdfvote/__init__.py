"""kdfvote: KDFNet keypoint distance fields, RANSAC distance voting and PnP for 6D object pose.

What users call is here: :func:`vote` (the Rust core, ``kdfvote._core``; NumPy only) and its
:class:`VoteResult`; :class:`PoseEstimator` (image -> network -> vote -> PnP), its :class:`Pose`
and :func:`pose_from_fields` (fields -> vote -> PnP), which load from :mod:`kdfvote.pipeline` on
first use, so ``import kdfvote`` stays light (no torch, no OpenCV). Everything else is imported
by its own name: ``kdfvote.voting.reference`` (the same vote in plain NumPy), ``kdfvote.geometry``,
``kdfvote.evaluation``, ``kdfvote.training``, ``kdfvote.data``, ... (also reachable as attributes,
``kdfvote.geometry``, loaded when first touched).
"""

from __future__ import annotations

import importlib
import logging
import os
from typing import TYPE_CHECKING, Any

from . import _core
from .voting import VoteResult, vote

if TYPE_CHECKING:
    from .pipeline import Pose, PoseEstimator, pose_from_fields

__version__: str = _core.__version__

__all__ = ["Pose", "PoseEstimator", "VoteResult", "__version__", "pose_from_fields", "vote"]

# Library modules log to ``logging.getLogger(__name__)`` under this logger and never print; an
# application (the ``kdfvote`` command, say) attaches its own handlers.
logging.getLogger(__name__).addHandler(logging.NullHandler())

#: Public names that need the pipeline's dependencies: loaded from their module on first use.
_LAZY_NAMES = {"Pose": "pipeline", "PoseEstimator": "pipeline", "pose_from_fields": "pipeline"}

# Submodules importable as attributes (``kdfvote.geometry``) without importing them eagerly.
_SUBMODULES = (
    "voting",
    "kdf",
    "losses",
    "model",
    "keypoints",
    "geometry",
    "data",
    "locate",
    "silhouette",
    "pipeline",
    "training",
    "evaluation",
    "weights",
    "export",
    "viz",
    "cli",
)


def __getattr__(name: str) -> Any:
    if name in _LAZY_NAMES:
        value = getattr(importlib.import_module(f".{_LAZY_NAMES[name]}", __name__), name)
        globals()[name] = value  # later lookups skip this hook
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'kdfvote' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, *_SUBMODULES})


# Rayon's worker threads do not survive fork(): a forked child (a DataLoader worker, say) drops the
# parent's pools and builds its own on first use.
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_core._after_fork_in_child)
