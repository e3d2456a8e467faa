"""Deployment: export a checkpoint to ONNX or to a compact float16 weights file; run ONNX models.

``kdfvote export CKPT --onnx OUT.onnx`` writes the network as an ONNX graph with a dynamic batch
and image size (input ``image``: N x 3 x H x W float32 RGB in [0, 1]; outputs ``kdf`` (N, K, H, W)
t = log(D / r), or ``direction`` (N, 2K, H, W) for a direction model, and ``mask`` (N, 1, H, W)
logits), with the metadata PnP needs (keypoints_3d, r, input size, object, field) as JSON in the
model's ``metadata_props["kdfvote"]``. :class:`OnnxKDFNet` runs it through onnxruntime with the
interface of :meth:`kdfvote.model.KDFNet.predict_fields`, so
``PoseEstimator.from_onnx("m.onnx")`` votes and solves PnP as with torch.

``kdfvote export CKPT --weights-only OUT.pt`` writes a kdfvote checkpoint without optimizer,
scheduler and RNG states and with the weights in float16 (about a quarter of a training
checkpoint's size): it loads wherever a checkpoint does (``PoseEstimator.from_checkpoint``,
``kdfvote eval``, ``kdfvote predict``), the weights cast back to float32.
"""

from __future__ import annotations

import io
import json
import os
import warnings
from pathlib import Path
from typing import Any, cast

import numpy as np

from . import kdf as _kdf
from ._images import images_nchw
from ._io import atomic_write

__all__ = ["OnnxKDFNet", "export_onnx", "export_weights", "onnx_bytes"]

#: metadata_props key holding the JSON metadata of an exported model.
META_KEY = "kdfvote"
_META_FIELDS = ("object", "input_size", "r", "model_args", "step", "config", "versions")


def _load(path: str | os.PathLike):
    from .model import KDFNet

    return KDFNet.from_checkpoint(path, map_location="cpu")


def _plain_meta(model) -> dict[str, Any]:
    from .checkpoint import _plain

    meta = dict(getattr(model, "checkpoint_meta", None) or {})
    return {
        "format": "kdfvote-onnx",
        "format_version": 1,
        "object": _plain(meta.get("object")),
        "input_size": _plain(meta.get("input_size")),
        "r": float(model.r),
        "config": _plain(meta.get("config")),
        "step": meta.get("step"),
        "model_args": {
            "num_keypoints": model.num_keypoints,
            "backbone": model.backbone_name,
            "field": getattr(model, "field", "distance"),
        },
    }


def _exportable(model: Any) -> tuple[Any, str]:
    """The model wrapped for tracing, and its field output's name. The wrapper pads the image
    with the ImageNet mean colour to a multiple of 32 (what the model's own zero padding of the
    normalised image is), so the traced graph holds for every size."""
    import torch
    import torch.nn.functional as F

    from .model import IMAGENET_MEAN

    name = "kdf" if getattr(model, "field", "distance") == "distance" else "direction"

    class Wrapped(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model
            self.register_buffer(
                "mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False
            )

        def forward(self, x):
            h, w = x.shape[-2], x.shape[-1]
            ph, pw = (32 - h % 32) % 32, (32 - w % 32) % 32
            x = F.pad(x - self.mean, (0, pw, 0, ph)) + self.mean
            out = self.model(x)
            return out[name][..., :h, :w], out["mask"][..., :h, :w]

    return Wrapped().eval(), name


def onnx_bytes(model: Any, *, opset: int = 17, sample_size: int = 64) -> bytes:
    """A float32 :class:`kdfvote.model.KDFNet` as a serialised ONNX model (dynamic batch, height
    and width) with kdfvote's metadata: what :func:`export_onnx` writes, in memory. The model
    itself is left as it was (a float32 copy is traced)."""
    import copy

    import onnx
    import torch

    if sample_size <= 0 or sample_size % 32:
        raise ValueError(f"sample_size: expected a positive multiple of 32, got {sample_size}")
    net = copy.deepcopy(model).float().cpu().eval()
    wrapped, name = _exportable(net)
    meta = _plain_meta(net)
    meta["outputs"] = [name, "mask"]
    buf = io.BytesIO()
    x = torch.rand(1, 3, sample_size, sample_size)
    axes = {0: "batch", 2: "height", 3: "width"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            wrapped,
            (x,),
            cast(Any, buf),  # file-like objects work; the stubs name paths only
            dynamo=False,
            input_names=["image"],
            output_names=[name, "mask"],
            opset_version=opset,
            dynamic_axes={"image": axes, name: axes, "mask": axes},
        )
    proto = onnx.load_model_from_string(buf.getvalue())
    entry = proto.metadata_props.add()
    entry.key, entry.value = META_KEY, json.dumps(meta)
    return proto.SerializeToString()


def export_onnx(
    checkpoint: str | os.PathLike, out: str | os.PathLike, *, opset: int = 17, sample_size: int = 64
) -> Path:
    """Export a checkpoint's network to ONNX (dynamic batch, height and width), atomically.

    Args:
        checkpoint: a kdfvote checkpoint (or a ``--weights-only`` export).
        out: the ``.onnx`` file to write.
        opset: the ONNX opset.
        sample_size: side of the (multiple of 32) example image the graph is traced with.

    Returns:
        The path written.
    """
    if sample_size <= 0 or sample_size % 32:
        raise ValueError(f"sample_size: expected a positive multiple of 32, got {sample_size}")
    data = onnx_bytes(_load(checkpoint), opset=opset, sample_size=sample_size)
    return atomic_write(out, data)


def export_weights(
    checkpoint: str | os.PathLike, out: str | os.PathLike, *, int8: bool = False
) -> Path:
    """Write a compact weights file (:mod:`kdfvote.weights`): float16 tensors (``int8``: the
    large ones as per-channel int8), the metadata PnP and the vote need (keypoints_3d, r, input
    size, object, config), a digest; no optimizer / RNG states. Loads wherever a checkpoint does
    (:func:`kdfvote.model.load_model`, ``PoseEstimator.from_checkpoint``, eval, predict)."""
    from .model import load_model
    from .weights import save_weights

    model = load_model(checkpoint)
    meta = dict(getattr(model, "checkpoint_meta", None) or {})
    meta["config"] = meta.get("config")
    save_weights(out, model, meta, int8=int8)
    return Path(out)


def _to_nchw(images: Any) -> np.ndarray:
    """H x W x 3 uint8 image(s) (or N x 3 x H x W float, NumPy or torch) -> N x 3 x H x W
    float32 in [0, 1]."""
    if hasattr(images, "detach"):  # a torch tensor
        images = images.detach().cpu().numpy()
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected an N x 3 x H x W tensor, got {images.shape}")
        return np.ascontiguousarray(images, dtype=np.float32)
    return images_nchw(images)


class OnnxKDFNet:
    """An exported KDF network run by onnxruntime, with :class:`kdfvote.model.KDFNet`'s
    inference interface (``predict_fields``, ``checkpoint_meta``, ``num_keypoints``, ``r``,
    ``field``), so :class:`kdfvote.pipeline.PoseEstimator` takes it as its model.

    Args:
        path: a ``.onnx`` file from :func:`export_onnx`, or its bytes (:func:`onnx_bytes`).
        providers: onnxruntime execution providers (default: CPU).
        num_threads: intra-op threads (default: onnxruntime's).
    """

    def __init__(
        self,
        path: str | os.PathLike | bytes,
        *,
        providers=None,
        num_threads: int | None = None,
    ) -> None:
        try:
            import onnxruntime as ort
        except ImportError as e:  # pragma: no cover - the [onnx] extra
            raise ImportError("OnnxKDFNet needs onnxruntime: pip install 'kdfvote[onnx]'") from e
        so = ort.SessionOptions()
        if num_threads is not None:
            so.intra_op_num_threads = int(num_threads)
        model = path if isinstance(path, bytes) else os.fspath(path)
        self.session = ort.InferenceSession(
            model, so, providers=providers or ["CPUExecutionProvider"]
        )
        raw = self.session.get_modelmeta().custom_metadata_map.get(META_KEY)
        if raw is None:
            raise ValueError(
                f"path: {'the model' if isinstance(path, bytes) else path} has no kdfvote "
                "metadata (export it with "
                "`kdfvote export CKPT --onnx OUT`)"
            )
        meta = json.loads(raw)
        self.meta = meta
        self.num_keypoints = int(meta["model_args"]["num_keypoints"])
        self.field = meta["model_args"].get("field", "distance")
        self.backbone_name = meta["model_args"].get("backbone")
        self.r = float(meta["r"])
        self.checkpoint_meta = {k: meta.get(k) for k in _META_FIELDS}
        self.output_names = [o.name for o in self.session.get_outputs()]

    def eval(self) -> OnnxKDFNet:
        return self

    def __call__(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Raw outputs for an N x 3 x H x W float32 array: ``{"kdf" | "direction", "mask"}``."""
        outs = self.session.run(None, {"image": np.ascontiguousarray(x, dtype=np.float32)})
        return dict(zip(self.output_names, outs, strict=True))

    def predict_fields(self, images: Any, r: float | None = None, *, bf16: bool | None = None):
        """As :meth:`kdfvote.model.KDFNet.predict_fields` (NumPy outputs; ``bf16`` ignored)."""
        from .model import Prediction

        del bf16
        r = self.r if r is None else float(r)
        out = self(_to_nchw(images))
        mask = (1.0 / (1.0 + np.exp(-out["mask"][:, 0].astype(np.float64)))).astype(np.float32)
        if self.field == "direction":
            v = out["direction"]
            n, _, h, w = v.shape
            return Prediction(None, mask, None, v.reshape(n, self.num_keypoints, 2, h, w))
        t = np.ascontiguousarray(out["kdf"], dtype=np.float32)
        return Prediction(_kdf.decode(t, r), mask, t)
