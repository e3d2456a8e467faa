"""Deployment: export a checkpoint to ONNX or to a compact float16 weights file; run ONNX models.

``kdfvote export CKPT --onnx OUT.onnx`` writes the network as an ONNX graph with a dynamic batch
and image size (input ``image``: N x 3 x H x W float32 RGB in [0, 1]; outputs ``kdf`` (N, K, H, W)
t = log(D / r), or ``direction`` (N, 2K, H, W) for a direction model, and ``mask`` (N, 1, H, W)
logits), with the metadata PnP and the vote need (keypoints_3d, r, input size, object, field, the
tuned vote settings) as JSON in the model's ``metadata_props["kdfvote"]``. :class:`OnnxKDFNet`
runs it through onnxruntime with the interface of :meth:`kdfvote.model.KDFNet.predict_fields`
(NumPy only: no torch), so ``PoseEstimator.from_onnx("m.onnx")`` votes and solves PnP as with
torch.

The graph stores the weights losslessly compact (:func:`compact_initializers`): a tensor whose
float32 values are exactly float16 numbers is stored as float16, one whose values are exactly
per-channel int8 times a scale (the shipped weights files' large tensors) as int8 and the scales,
each followed by a Cast (and Mul) that onnxruntime folds into a float32 constant when it loads the
model. The resnet18 swab model was 19 MB this way instead of 57 MB, with the same numbers.
Batch-norm layers stay separate in the file (their statistics are float16 numbers too);
onnxruntime fuses them into the convolutions at load time.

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
from .prediction import Prediction

__all__ = ["OnnxKDFNet", "compact_initializers", "export_onnx", "export_weights", "onnx_bytes"]

#: metadata_props key holding the JSON metadata of an exported model.
META_KEY = "kdfvote"
_META_FIELDS = (
    "object",
    "input_size",
    "r",
    "model_args",
    "step",
    "config",
    "versions",
    "vote",
    "trained",
)
#: Initializers with fewer elements stay float32 (not worth a Cast node).
_COMPACT_MIN = 1024


def _load(path: str | os.PathLike):
    from .model import load_model

    return load_model(path, map_location="cpu")  # a training checkpoint or a weights file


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
        "model_args": model.model_args,
        "vote": _plain(meta.get("vote")),  # the vote settings tuned for the network
        "trained": _plain(meta.get("trained")),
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
            return tuple(out[k][..., :h, :w] for k in _outputs(model, name))

    return Wrapped().eval(), name


def _outputs(model: Any, name: str) -> list[str]:
    """The ONNX outputs: the fields, the mask and, with the amodal head, its logits."""
    return [name, "mask", *(["amodal"] if getattr(model, "amodal", False) else [])]


def onnx_bytes(model: Any, *, opset: int = 17, sample_size: int = 64) -> bytes:
    """A float32 :class:`kdfvote.model.KDFNet` as a serialised ONNX model (dynamic batch, height
    and width) with kdfvote's metadata and losslessly compact weights
    (:func:`compact_initializers`): what :func:`export_onnx` writes, in memory. The model itself
    is left as it was (a float32 copy is traced). Needs torch and the ``onnx`` package."""
    import copy

    import onnx
    import torch

    if sample_size <= 0 or sample_size % 32:
        raise ValueError(f"sample_size: expected a positive multiple of 32, got {sample_size}")
    net = copy.deepcopy(model).float().cpu().eval()
    wrapped, name = _exportable(net)
    meta = _plain_meta(net)
    meta["outputs"] = _outputs(net, name)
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
            output_names=meta["outputs"],
            opset_version=opset,
            dynamic_axes={"image": axes, **{k: axes for k in meta["outputs"]}},
            # batch norms kept as they are (eval mode): their numbers stay the weights file's,
            # float16-exact; onnxruntime fuses them into the convolutions when it loads
            training=torch.onnx.TrainingMode.PRESERVE,
        )
    proto = onnx.load_model_from_string(buf.getvalue())
    compact_initializers(proto)
    entry = proto.metadata_props.add()
    entry.key, entry.value = META_KEY, json.dumps(meta)
    return proto.SerializeToString()


def _int8_exact(a: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(q, scale)``, int8 (C, ...) and float32 (C,), with ``q * scale[:, None...] == a``
    exactly in float32 (per output channel, as :mod:`kdfvote.weights` stores its large tensors),
    or None when ``a`` is not such a product."""
    c = a.reshape(a.shape[0], -1)
    amax = np.abs(c).max(axis=1)
    if not np.all(amax > 0):
        return None
    scale = (amax / np.float32(127.0)).astype(np.float32)
    for _ in range(3):  # the stored scale may be one float32 step from amax / 127
        q = np.round(c / scale[:, None])
        exact = np.all(q.astype(np.float32) * scale[:, None] == c, axis=1)
        if exact.all():
            return q.astype(np.int8).reshape(a.shape), scale
        if exact.mean() < 0.5:  # not a quantized tensor: stop early
            return None
        for direction in (np.float32(np.inf), np.float32(-np.inf)):
            step = scale.copy()
            step[~exact] = np.nextafter(scale[~exact], direction)
            q2 = np.round(c / step[:, None])
            fixed = ~exact & np.all(q2.astype(np.float32) * step[:, None] == c, axis=1)
            scale[fixed] = step[fixed]
            exact |= fixed
    return None


def compact_initializers(proto: Any) -> dict[str, int]:
    """Store an ONNX model's float32 weights losslessly smaller, in place: exact float16 values
    as float16, exact per-channel int8 products as int8 and float32 scales, each restored by a
    Cast (and a Mul) at the start of the graph, which onnxruntime folds into constants when the
    model loads. Other tensors stay float32. Returns the elements stored as ``int8``,
    ``float16`` and ``float32``."""
    from onnx import TensorProto, helper, numpy_helper

    graph = proto.graph
    nodes: list[Any] = []
    counts = {"int8": 0, "float16": 0, "float32": 0}
    for init in list(graph.initializer):
        a = numpy_helper.to_array(init)
        if a.dtype != np.float32:
            continue
        name = init.name
        q = _int8_exact(a) if a.ndim >= 2 and a.size >= _COMPACT_MIN else None
        if q is not None:
            scale = q[1].reshape((-1,) + (1,) * (a.ndim - 1))
            graph.initializer.remove(init)
            graph.initializer.extend(
                [
                    numpy_helper.from_array(q[0], f"{name}__int8"),
                    numpy_helper.from_array(scale, f"{name}__scale"),
                ]
            )
            nodes += [
                helper.make_node("Cast", [f"{name}__int8"], [f"{name}__dq"], to=TensorProto.FLOAT),
                helper.make_node("Mul", [f"{name}__dq", f"{name}__scale"], [name]),
            ]
            counts["int8"] += a.size
        elif a.size >= _COMPACT_MIN and np.array_equal(a.astype(np.float16).astype(np.float32), a):
            graph.initializer.remove(init)
            graph.initializer.append(numpy_helper.from_array(a.astype(np.float16), f"{name}__f16"))
            nodes.append(helper.make_node("Cast", [f"{name}__f16"], [name], to=TensorProto.FLOAT))
            counts["float16"] += a.size
        else:
            counts["float32"] += a.size
    rest = list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes + rest)  # the weights' nodes first: the graph stays sorted
    return counts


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
        so.log_severity_level = 3  # errors only: its load-time notes are not the user's concern
        if num_threads is not None:
            so.intra_op_num_threads = int(num_threads)
        model = path if isinstance(path, bytes) else os.fspath(path)
        if not isinstance(model, bytes) and not os.path.isfile(model):
            raise FileNotFoundError(f"path: no such ONNX model file: {model}")
        try:
            self.session = ort.InferenceSession(
                model, so, providers=providers or ["CPUExecutionProvider"]
            )
        except Exception as e:  # onnxruntime raises its own kinds (Fail, InvalidProtobuf, ...)
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            where = "the model" if isinstance(model, bytes) else model
            raise ValueError(
                f"path: {where} is not a readable ONNX model ({type(e).__name__}: {first})"
            ) from e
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
        self.model_args = dict(meta["model_args"])
        self.num_objects = int(self.model_args.get("num_objects", 1))
        self.obj_ids = list(self.model_args.get("obj_ids") or range(self.num_objects))
        self.r = float(meta["r"])
        self.checkpoint_meta = {k: meta.get(k) for k in _META_FIELDS}
        self.output_names = [o.name for o in self.session.get_outputs()]

    def eval(self) -> OnnxKDFNet:
        return self

    def __call__(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Raw outputs for an N x 3 x H x W float32 array: ``{"kdf" | "direction", "mask"}``
        (and ``"amodal"`` for a network with that head)."""
        outs = self.session.run(None, {"image": np.ascontiguousarray(x, dtype=np.float32)})
        return dict(zip(self.output_names, outs, strict=True))

    def predict_classes(self, images: Any, *, bf16: bool | None = None) -> np.ndarray:
        """As :meth:`kdfvote.model.KDFNet.predict_classes` (``bf16`` ignored)."""
        del bf16
        (mask,) = self.session.run(["mask"], {"image": _to_nchw(images)})
        z = mask.astype(np.float64)
        if self.num_objects > 1:
            z = np.exp(z - z.max(axis=1, keepdims=True))
            return (z / z.sum(axis=1, keepdims=True)).astype(np.float32)
        with np.errstate(over="ignore"):  # exp(-logit) = inf far outside: probability 0
            q = 1.0 / (1.0 + np.exp(-z))
        return np.concatenate([1.0 - q, q], axis=1).astype(np.float32)

    def predict_fields(
        self,
        images: Any,
        r: float | None = None,
        *,
        bf16: bool | None = None,
        obj_id: int | None = None,
    ):
        """As :meth:`kdfvote.model.KDFNet.predict_fields` (NumPy outputs; ``bf16`` ignored)."""
        from .prediction import object_index

        del bf16
        r = self.r if r is None else float(r)
        o = object_index(self.obj_ids, obj_id)
        out = self(_to_nchw(images))
        others = None
        if self.num_objects > 1:  # object o's channels, its class probability as the mask
            name = "kdf" if self.field == "distance" else "direction"
            c = self.num_keypoints * (1 if self.field == "distance" else 2)
            out[name] = out[name][:, o * c : (o + 1) * c]
            z = out["mask"].astype(np.float64)
            z = np.exp(z - z.max(axis=1, keepdims=True))
            p = z / z.sum(axis=1, keepdims=True)
            mask = p[:, o + 1].astype(np.float32)
            others = np.clip(1.0 - p[:, 0] - p[:, o + 1], 0.0, 1.0).astype(np.float32)
        else:
            mask = _sigmoid(out["mask"][:, 0])
        amodal = _sigmoid(out["amodal"][:, o]) if "amodal" in out else None
        if self.field == "direction":
            v = out["direction"]
            n, _, h, w = v.shape
            v = v.reshape(n, self.num_keypoints, 2, h, w)
            return Prediction(None, mask, None, v, others, amodal)
        t = np.ascontiguousarray(out["kdf"], dtype=np.float32)
        return Prediction(_kdf.decode(t, r), mask, t, None, others, amodal)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):  # exp(-logit) = inf far outside: probability 0
        return 1.0 / (1.0 + np.exp(-z.astype(np.float32)))
