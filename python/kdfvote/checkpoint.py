"""kdfvote checkpoints: one file with the weights and everything needed to use or resume them.

A checkpoint is a ``torch.save`` of a plain dict (loadable with ``torch.load(weights_only=True)``)::

    format            "kdfvote-checkpoint"      format_version  1
    model             the KDFNet state dict
    model_args        {"num_keypoints": K, "backbone": "resnet18"}
    r                 the r of t = log(D / r) the network was trained with
    input_size        [H, W] of the training crops
    object            {"name": str | None, "keypoints_3d": (K, 3) nested list | None,
                       "symmetry_perms": (P, K) nested list | None}
    config            the TrainConfig as a dict;  command: sys.argv of the training run
    step, epoch       optimisation steps done; the epoch the next step belongs to
    optimizer, scheduler, scaler   their state dicts (None when not saved), for resuming
    rng               torch CPU (and CUDA) generator states
    versions          {"kdfvote", "torch", "torchvision", "numpy", "python"}
    created           ISO-8601 UTC time
    weights_sha256    SHA-256 of the model's tensors (names, dtypes, shapes, bytes), checked by
                      :func:`load_checkpoint` (checkpoints written before it have none)

Writes are atomic: the dict goes to a temporary file in the destination folder, which is flushed,
fsynced and then moved over the destination with ``os.replace``, so a crash never leaves a
half-written checkpoint under the final name.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import math
import os
import platform
import sys
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ._checks import is_int
from ._io import atomic_open

if TYPE_CHECKING:  # torch loads only where a checkpoint is read or written
    import torch

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "is_checkpoint",
    "load_checkpoint",
    "save_checkpoint",
    "weights_digest",
]

FORMAT = "kdfvote-checkpoint"
FORMAT_VERSION = 1


@runtime_checkable
class SavableNet(Protocol):
    """What checkpoints and weights files record of a network besides its tensors (a
    :class:`kdfvote.model.KDFNet` has them)."""

    num_keypoints: int
    backbone_name: str
    r: float
    model_args: dict[str, Any]  # what rebuilds the network (num_keypoints, backbone, field, ...)

    def state_dict(self) -> dict[str, Any]: ...


def savable(model: torch.nn.Module) -> SavableNet:
    """``model`` (unwrapped from DistributedDataParallel / DataParallel) as a network whose
    checkpoint can be written; TypeError if it lacks ``num_keypoints``, ``backbone_name`` or
    ``r``."""
    net = getattr(model, "module", model)
    if not isinstance(net, SavableNet):
        raise TypeError(
            f"model: expected a KDFNet (num_keypoints, backbone_name, r), got {type(net).__name__}"
        )
    return net


def is_checkpoint(obj: Any) -> bool:
    """True for a dict in the kdfvote checkpoint format."""
    return isinstance(obj, dict) and obj.get("format") == FORMAT


def weights_digest(state_dict: dict[str, Any]) -> str:
    """SHA-256 (hex) of a state dict: every tensor's name, dtype, shape and bytes, in name order.

    Stored in each checkpoint as ``weights_sha256`` so that :func:`load_checkpoint` notices
    weights changed on disk (flipped bytes load without any error from ``torch.load``).
    """
    import torch

    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name]
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"state_dict[{name!r}]: expected a tensor, got {type(t).__name__}")
        t = t.detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _versions() -> dict[str, str]:
    import torch

    from . import _core  # not the package: it imports the pipeline, which imports this module

    out = {
        "kdfvote": str(_core.__version__),
        "torch": str(torch.__version__),
        "numpy": str(np.__version__),
        "python": platform.python_version(),
    }
    try:
        import torchvision

        out["torchvision"] = str(torchvision.__version__)
    except ImportError:  # pragma: no cover
        pass
    return out


def _plain(x: Any) -> Any:
    """NumPy arrays and scalars to nested lists / Python numbers (weights_only-loadable)."""
    if x is None:
        return None
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "detach") and hasattr(x, "tolist"):  # a torch tensor (no torch import here)
        return x.detach().cpu().tolist()
    if isinstance(x, (str, int, float, bool)):
        return x
    return str(x)


def _solver(keypoints_3d: Any) -> str | None:
    if keypoints_3d is None:
        return None
    from .geometry.axial import is_collinear

    kp = np.asarray(keypoints_3d, dtype=np.float64)
    if kp.ndim == 3:  # a network of several objects: (O, K, 3)
        return "axis" if all(is_collinear(k) for k in kp) else "pnp"
    return "axis" if is_collinear(kp) else "pnp"


def save_checkpoint(
    path: str | os.PathLike,
    model: torch.nn.Module,
    *,
    input_size: tuple[int, int] | None = None,
    object_name: str | None = None,
    keypoints_3d: Any = None,
    symmetry_perms: Any = None,
    config: dict[str, Any] | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any = None,
    scaler: Any = None,
    step: int = 0,
    epoch: int = 0,
    extra: dict[str, Any] | None = None,
) -> str:
    """Write a checkpoint of a :class:`kdfvote.model.KDFNet` atomically; returns the path.

    Args:
        path: destination file (its folder is created).
        model: the network (``num_keypoints``, ``backbone_name`` and ``r`` are recorded).
        input_size: (H, W) of the training inputs.
        object_name, keypoints_3d, symmetry_perms: the object the network was trained for.
        config: the training configuration (a dict of plain values).
        optimizer, scheduler, scaler: states to resume from (optional).
        step, epoch: progress of the run.
        extra: anything else (plain values), stored under ``"extra"``.
    """
    import torch

    path = os.fspath(path)
    net = savable(model)
    rng: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    weights = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    ckpt = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model": weights,
        "weights_sha256": weights_digest(weights),
        "model_args": net.model_args,
        "r": float(net.r),
        "input_size": None if input_size is None else [int(s) for s in input_size],
        "object": {
            "name": object_name,
            "keypoints_3d": _plain(keypoints_3d),
            "symmetry_perms": _plain(symmetry_perms),
            # the pose solver its keypoints call for: "axis" when collinear (5-DoF), else "pnp"
            "solver": _solver(keypoints_3d),
        },
        "config": _plain(config),
        "command": list(sys.argv),
        "step": int(step),
        "epoch": int(epoch),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "scaler": None if scaler is None else scaler.state_dict(),
        "rng": rng,
        "versions": _versions(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "extra": _plain(extra),
    }
    with atomic_open(path) as f:
        torch.save(ckpt, f)
    return path


def load_checkpoint(
    path: str | os.PathLike, map_location: Any = "cpu", *, verify: bool = True
) -> dict[str, Any]:
    """Read a checkpoint (``torch.load(weights_only=True)``: no code runs) and check it.

    Args:
        path: the checkpoint file.
        map_location: passed to ``torch.load``.
        verify: check the weights against the stored ``weights_sha256`` and the metadata
            (``model_args``, ``r``, ``input_size``, finite weights).

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the file: it is not a readable kdfvote checkpoint (truncated, corrupt,
            another format), has a newer format version, weights that do not match their digest
            or are not finite, or inconsistent metadata.
    """
    ckpt = read_file(path, map_location)
    name = os.fspath(path) if isinstance(path, (str, os.PathLike)) else str(path)
    return check_checkpoint(ckpt, name, verify=verify)


def read_file(path: str | os.PathLike, map_location: Any = "cpu") -> Any:
    """``torch.load(path, weights_only=True)`` (no code runs), any failure one ``ValueError``
    naming the file (``FileNotFoundError`` when there is none)."""
    import torch

    if isinstance(path, (str, os.PathLike)):
        path = os.fspath(path)
    if isinstance(path, str) and not os.path.isfile(path):
        if os.path.exists(path):
            raise ValueError(f"path: {path} is not a file")
        raise FileNotFoundError(f"path: no such checkpoint file: {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises pickle / zip / runtime errors of many kinds
        raise ValueError(
            f"path: {path} is not a readable kdfvote checkpoint ({type(e).__name__}: "
            f"{str(e).splitlines()[0] if str(e) else ''})"
        ) from e
    return ckpt


def check_checkpoint(ckpt: Any, path: str, *, verify: bool = True) -> dict[str, Any]:
    """The checks of :func:`load_checkpoint` on an object :func:`read_file` returned."""
    if not is_checkpoint(ckpt):
        raise ValueError(f"path: {path} is not a kdfvote checkpoint")
    version = ckpt.get("format_version", 0)
    if not is_int(version):
        raise ValueError(f"path: {path} has an invalid format_version {version!r}")
    if version > FORMAT_VERSION:
        raise ValueError(
            f"path: {path} has checkpoint format {ckpt['format_version']}; this kdfvote reads "
            f"up to {FORMAT_VERSION}"
        )
    if verify:
        _check_contents(ckpt, path)
    return ckpt


def _check_contents(ckpt: dict[str, Any], path: str) -> None:
    """The checks of :func:`load_checkpoint` ``verify=True``: digest, weights, metadata."""
    import torch

    weights = ckpt.get("model")
    if (
        not isinstance(weights, dict)
        or not weights
        or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in weights.items())
    ):
        raise ValueError(f"path: {path}: 'model' is not a state dict of tensors")
    stored = ckpt.get("weights_sha256")
    if stored is not None and stored != weights_digest(weights):
        raise ValueError(
            f"path: {path}: the weights do not match their SHA-256 digest (the file was changed "
            "or damaged after it was written)"
        )
    for name, t in weights.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise ValueError(f"path: {path}: weight {name!r} holds NaN or infinite values")
    args = ckpt.get("model_args")
    if not isinstance(args, dict):
        raise ValueError(f"path: {path}: 'model_args' is missing")
    k = args.get("num_keypoints")
    if not is_int(k) or k < 1:
        raise ValueError(f"path: {path}: model_args.num_keypoints must be an int >= 1, got {k!r}")
    if not isinstance(args.get("backbone"), str):
        raise ValueError(
            f"path: {path}: model_args.backbone must be a name, got {args.get('backbone')!r}"
        )
    r = ckpt.get("r")
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not (math.isfinite(r) and r > 0):
        raise ValueError(f"path: {path}: r must be a finite number > 0, got {r!r}")
    size = ckpt.get("input_size")
    if size is not None and not (
        isinstance(size, (list, tuple))
        and len(size) == 2
        and all(is_int(s) and s > 0 for s in size)
    ):
        raise ValueError(f"path: {path}: input_size must be [H, W] of positive ints, got {size!r}")
    obj = ckpt.get("object")
    if obj is not None and not isinstance(obj, dict):
        raise ValueError(f"path: {path}: 'object' must be a dict, got {type(obj).__name__}")
    kp = (obj or {}).get("keypoints_3d")
    if kp is not None:
        try:
            arr = np.asarray(kp, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.zeros((0,))
        n_obj = int(args.get("num_objects", 1))
        want = (k, 3) if n_obj == 1 else (n_obj, k, 3)  # several objects: (O, K, 3)
        if arr.shape != want or not np.all(np.isfinite(arr)):
            raise ValueError(
                f"path: {path}: object.keypoints_3d must be {want} finite values for "
                f"{k} keypoints, got shape {arr.shape}"
            )
