"""Compact, self-contained weight files: what a trained network needs at inference, nothing more.

A training checkpoint (:mod:`kdfvote.checkpoint`) holds the optimiser, the scheduler and float32
weights (~170 MB for resnet18 with AdamW). A weights file (``kdfvote export CKPT --weights-only
OUT``) holds the network's tensors, float16, optionally (``int8=True``, the shipped models) with the
large encoder convolutions stored as int8 with one float32 scale per output channel
(symmetric, ``w ~ q * scale``; their rounding error is below 0.4 % of each channel's largest
weight), plus the metadata the pipeline needs: the keypoints, ``r``, the field type, the vote's
``max_distance``, the crop mode, the solver. A SHA-256 digest of the stored tensors is checked on
load, so a corrupted file is refused rather than silently giving other weights.

Files are written atomically (:func:`kdfvote._io.atomic_write`). Reading one into a network is
:func:`kdfvote.model.load_model`, which also reads training checkpoints.
"""

from __future__ import annotations

import hashlib
import io
import os
from importlib import resources
from typing import TYPE_CHECKING, Any

import numpy as np

from ._io import atomic_write

if TYPE_CHECKING:  # torch loads only where a weights file is read or written
    import torch

__all__ = [
    "PRETRAINED",
    "PRETRAINED_OBJECTS",
    "is_weights",
    "pretrained_path",
    "save_weights",
    "shipped_name",
    "slim_weights",
    "unpack_weights",
]

FORMAT = "kdfvote-weights"
FORMAT_VERSION = 2  # 2: a shipped model's large tensors may live in its ONNX file (slim_weights)

#: Tensors with more elements than this are stored as per-channel int8 (the rest float16).
INT8_MIN_ELEMENTS = 1_000_000

#: Models shipped in the package, by name: each is ``kdfvote/pretrained/<name>.pt`` (a weights
#: file, for torch) and ``<name>.onnx`` (the same numbers exported with ``kdfvote export --onnx``,
#: for onnxruntime without torch); see docs/training.md. A new model is its two files and a line
#: here.
PRETRAINED = {
    "swab": "the swab stick of the toy set (kdfvote.data.toy), distance fields, 256 x 256 "
    "scenes, EfficientNet-Lite0 trained over flat, procedural and photographic backgrounds",
    "swab-direction": "the swab model's direction-field twin (the same network, recipe and "
    "steps; PVNet's vote), for Table I (kdfvote toy-table --fields trained)",
    "lmo": "the eight LM-O objects (BOP ids 1 5 6 8 9 10 11 12) in one EfficientNet-Lite0 "
    "network, 128 x 128 crops around a box (PoseEstimator(obj_id=...)), trained on renders of "
    "their meshes over real photographs only",
}

#: The objects of each shipped model of several objects (its ``model_args["obj_ids"]``, here
#: so that a caller can list them without loading the network; tests/test_pretrained.py checks
#: they agree). ``PoseEstimator.pretrained(name, obj_id=...)`` poses one of them.
PRETRAINED_OBJECTS = {"lmo": (1, 5, 6, 8, 9, 10, 11, 12)}

#: ``pretrained_path(name, kind)``: the file suffix of each kind.
PRETRAINED_KINDS = {"torch": ".pt", "onnx": ".onnx"}

_META_KEYS = ("object", "input_size", "r", "config", "step", "versions", "vote", "trained")


def _digest(tensors: dict[str, Any]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name]
        parts = t if isinstance(t, tuple) else (t,)
        h.update(name.encode())
        for p in parts:
            h.update(str(p.dtype).encode())
            h.update(str(tuple(p.shape)).encode())
            h.update(p.contiguous().cpu().numpy().tobytes())
    return h.hexdigest()


def _pack(state: dict[str, torch.Tensor], int8: bool) -> dict[str, Any]:
    import torch

    out: dict[str, Any] = {}
    for name, v in state.items():
        v = v.detach().cpu()
        if int8 and v.is_floating_point() and v.numel() > INT8_MIN_ELEMENTS and v.ndim >= 2:
            w = v.float().reshape(v.shape[0], -1)
            scale = w.abs().amax(dim=1).clamp_min(1e-12) / 127.0
            q = torch.round(w / scale[:, None]).clamp(-127, 127).to(torch.int8)
            out[name] = (q.reshape(v.shape), scale)
        elif v.is_floating_point():
            out[name] = v.to(torch.float16)
        else:
            out[name] = v
    return out


def _unpack(packed: dict[str, Any]) -> dict[str, torch.Tensor]:
    state = {}
    for name, v in packed.items():
        if isinstance(v, tuple):
            q, scale = v
            shape = q.shape
            state[name] = (q.float().reshape(shape[0], -1) * scale.float()[:, None]).reshape(shape)
        else:
            state[name] = v.float() if v.is_floating_point() else v
    return state


def save_weights(
    path: str | os.PathLike, model: torch.nn.Module, meta: dict[str, Any], *, int8: bool = True
) -> str:
    """Write ``model``'s weights and ``meta`` (the checkpoint's metadata) compactly; returns path.

    Args:
        path: destination file (``.pt``); its folder is created.
        model: a :class:`kdfvote.model.KDFNet`.
        meta: ``model.checkpoint_meta`` of a loaded checkpoint, or a dict with the same keys
            (``object``, ``input_size``, ``r``, ``config``, ...).
        int8: store the tensors of more than ``INT8_MIN_ELEMENTS`` elements as per-channel int8
            (a resnet18 KDFNet: 19 MB instead of 28 MB); False keeps every tensor float16.
    """
    import torch

    from .checkpoint import savable

    net = savable(model)
    packed = _pack(net.state_dict(), bool(int8))
    meta_out: dict[str, Any] = {k: meta.get(k) for k in _META_KEYS if k in meta}
    meta_out["r"] = float(net.r)
    blob = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_args": net.model_args,
        "meta": meta_out,
        "tensors": packed,
        "sha256": _digest(packed),
    }
    buf = io.BytesIO()
    torch.save(blob, buf)
    return str(atomic_write(path, buf.getvalue()))


def unpack_weights(obj: Any, path: str) -> tuple[dict[str, Any], dict[str, Any], dict]:
    """``(model_args, meta, float32 state dict)`` of a loaded weights file, checked.

    Raises:
        ValueError: naming ``path``: a newer format, tensors that do not match their digest, or
            non-finite weights.
    """
    if int(obj.get("format_version", 0)) > FORMAT_VERSION:
        raise ValueError(
            f"path: {path} has weights format {obj['format_version']}; this "
            f"kdfvote reads up to {FORMAT_VERSION}"
        )
    import torch

    tensors = _with_onnx_tensors(obj, path) if obj.get("onnx_tensors") else obj["tensors"]
    if _digest(tensors) != obj.get("sha256"):
        raise ValueError(f"path: {path} is corrupted (its tensors do not match their digest)")
    state = _unpack(tensors)
    if not all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point()):
        raise ValueError(f"path: {path} holds non-finite weights")
    return obj["model_args"], dict(obj["meta"]), state


def _from_onnx(found: dict[str, np.ndarray], base: str) -> Any:
    """The packed form of the state-dict tensor the ONNX file holds as ``base`` (its
    ``__int8`` / ``__scale`` or ``__f16`` parts, :func:`kdfvote.export.compact_initializers`),
    or None."""
    import torch

    if f"{base}__int8" in found and f"{base}__scale" in found:
        q = torch.from_numpy(found[f"{base}__int8"].copy())
        return q, torch.from_numpy(found[f"{base}__scale"].reshape(-1).copy())
    for name in (f"{base}__f16", base):
        if name in found:  # a float16 number, whether the file stores it so or as float32
            return torch.from_numpy(found[name].copy()).to(torch.float16)
    return None


def _with_onnx_tensors(obj: dict[str, Any], path: str) -> dict[str, Any]:
    """A slim weights file's tensors: its own, and those it keeps in the ONNX file beside it."""
    from ._onnx_file import read_initializers

    ref = obj["onnx_tensors"]
    onnx_path = os.path.join(os.path.dirname(os.fspath(path)), ref["file"])
    if not os.path.isfile(onnx_path):
        raise ValueError(f"path: {path} keeps its tensors in {ref['file']} beside it; not found")
    found = read_initializers(onnx_path)
    tensors = dict(obj["tensors"])
    for key, base in ref["names"].items():
        packed = _from_onnx(found, base)
        if packed is None:
            raise ValueError(f"path: {path}: {ref['file']} has no tensor {base!r}")
        tensors[key] = packed
    return tensors


def slim_weights(path: str | os.PathLike, onnx_path: str | os.PathLike) -> str:
    """Rewrite the weights file ``path`` so that every tensor its ONNX export ``onnx_path`` (in
    the same folder) holds with the same numbers is read from there instead: a shipped model's
    numbers stored once (the swab model's ``.pt``: 19 MB -> a few kB). Each tensor moved is
    checked bit for bit first, and the file's digest covers the whole set, so loading it gives
    exactly the weights it had. Returns ``path``."""
    import torch

    from ._onnx_file import read_initializers

    path, onnx_path = os.fspath(path), os.fspath(onnx_path)
    if os.path.dirname(os.path.abspath(path)) != os.path.dirname(os.path.abspath(onnx_path)):
        raise ValueError("onnx_path: expected a file beside the weights file")
    obj = torch.load(path, map_location="cpu", weights_only=True)
    tensors = _with_onnx_tensors(obj, path) if obj.get("onnx_tensors") else obj["tensors"]
    found = read_initializers(onnx_path)
    kept, names = {}, {}
    for key, packed in tensors.items():
        moved = _from_onnx(found, f"model.{key}")
        same = moved is not None and _digest({key: moved}) == _digest({key: packed})
        if same:
            names[key] = f"model.{key}"
        else:
            kept[key] = packed
    slim = {k: v for k, v in obj.items() if k not in ("tensors", "onnx_tensors")}
    slim.update(format_version=FORMAT_VERSION, tensors=kept)
    slim["onnx_tensors"] = {"file": os.path.basename(onnx_path), "names": names}
    if _digest(_with_onnx_tensors(slim, path)) != obj["sha256"]:
        raise ValueError(f"path: {path}: the slim file would not give the same weights")
    buf = io.BytesIO()
    torch.save(slim, buf)
    return str(atomic_write(path, buf.getvalue()))


def is_weights(obj: Any) -> bool:
    """True for what ``torch.load`` returns of a weights file."""
    return isinstance(obj, dict) and obj.get("format") == FORMAT


def pretrained_path(name: str, kind: str = "torch") -> str:
    """The file of a shipped model (see :data:`PRETRAINED`): ``kind="torch"`` its weights file
    (``<name>.pt``), ``"onnx"`` its ONNX export (``<name>.onnx``, no torch needed)."""
    if name not in PRETRAINED:
        raise ValueError(f"name: expected one of {sorted(PRETRAINED)}, got {name!r}")
    if kind not in PRETRAINED_KINDS:
        raise ValueError(f"kind: expected one of {sorted(PRETRAINED_KINDS)}, got {kind!r}")
    ref = resources.files("kdfvote") / "pretrained" / f"{name}{PRETRAINED_KINDS[kind]}"
    path = os.fspath(ref)  # type: ignore[call-overload]
    if not os.path.isfile(path):
        raise ValueError(f"name: the {name!r} {kind} model is missing from this install ({path})")
    return path


def shipped_name(model: str | os.PathLike) -> str | None:
    """``model`` as the name of a shipped model (:data:`PRETRAINED`), or None: where ``model`` is
    a file (a file wins over a name, so ``./swab`` is that file) or no shipped model's name.

    What every "checkpoint, weights file or shipped name" argument is read through."""
    model = os.fspath(model)
    return model if model in PRETRAINED and not os.path.isfile(model) else None


def max_int8_error(state: dict[str, torch.Tensor]) -> float:
    """Largest relative (to each channel's largest weight) rounding error of the int8 tensors."""
    import torch

    worst = 0.0
    for v in state.values():
        if v.is_floating_point() and v.numel() > INT8_MIN_ELEMENTS and v.ndim >= 2:
            w = v.float().reshape(v.shape[0], -1)
            scale = w.abs().amax(dim=1).clamp_min(1e-12) / 127.0
            err = (torch.round(w / scale[:, None]) * scale[:, None] - w).abs().amax(dim=1)
            worst = max(worst, float((err / (scale * 127.0)).max()))
    return float(np.float64(worst))
