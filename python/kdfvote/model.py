"""The KDF network: a ResNet encoder, an up-convolution decoder with skip connections back to full
resolution, and two heads (parameterised distances and mask logits), paper Sec. III-C.

Input: N x 3 x H x W float RGB in [0, 1], any H and W. The model normalises with the ImageNet mean
and standard deviation itself (``(x - mean) / std``, as torchvision's ImageNet weights expect), pads
the normalised image with zeros (the mean colour) on the bottom and right to a multiple of 32 and
crops the outputs back, so a 250 x 300 image gives 250 x 300 fields.

Architecture (strides relative to the input; channels for resnet18/34, x4 for resnet50/101/152)::

    image ─┬─ stem conv 3x3 (32) ─────────────────────────────────── s1 ──────┐
           └─ conv1/bn/relu (64) s2 ─ maxpool/layer1 (64) s4 ─ layer2 (128) s8
              ─ layer3 (256) s16 ─ layer4 (512) s32
    decoder: at each of s16, s8, s4, s2, s1: ConvTranspose 2x2/2, concatenate the skip,
             two conv 3x3 + BN + ReLU  (256, 128, 64, 64, 32 channels)
    heads at s1: one conv 1x1 -> K + 1 channels, split into
                 kdf  = channels 0..K-1 (t = log(D / r)) and mask = channel K (logits)

(PVNet's layout: one output convolution for the vertex fields and the segmentation. Separate
1x1 convolutions are the same maths, but a 1-channel output convolution is ~10x slower per FLOP in
oneDNN's CPU backward, and extra full-resolution 3x3 head convolutions doubled the step time at
256 x 256 on the CPU.)

The encoder is torchvision's ResNet built with ``weights=None``; ``pretrained`` loads weights from a
local file only (a torchvision-style ResNet state dict or a kdfvote checkpoint), never a download.

``backbone="efficientnet-lite0"`` is the network for a CPU (:mod:`kdfvote.encoders`): the
EfficientNet-Lite0 encoder (``pretrained="imagenet"``: its ImageNet weights from the
``[efficientnet]`` extra) and a light feature-pyramid decoder whose head runs at ``out_stride`` 4
(or 2, 1), upsampled bilinearly to the input size, so its fields have the input's size as a
ResNet KDFNet's do::

    image ─ Lite0 stem s2 ─ blocks ─ s2 (16) s4 (24) s8 (40) s16 (112) s32 (320)
    decoder: 1x1 laterals to ``width``; from s32 down to ``out_stride``: nearest 2x up + lateral,
             one depthwise-separable 3x3 block; head 1x1; bilinear up to the input size

Several objects in one network (``num_objects`` O > 1): the head has O x K field channels (object
o's keypoints at channels o*K .. o*K + K - 1) and a segmentation over O + 1 classes (0 is the
background, o + 1 object o) instead of the one mask logit; ``predict_fields(..., obj=o)`` reads
object o's fields and its class probability as the mask.

``amodal=True`` adds a second 1x1 head on the same features: per object, the logit that a pixel
lies within the object's whole silhouette, hidden parts included (``out["amodal"]``, (N, O, H, W);
the chosen object's one channel when ``objects`` is given). The segmentation says what is seen;
this says where the object is, so that a pose fitted to its outline
(:mod:`kdfvote.silhouette`) is not drawn away by something in front of it that the network has
no class for. Loaded from weights without it, the head starts as the segmentation's own
logit of the object against the background.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import nn

from . import kdf as _kdf
from ._checks import is_int
from ._images import images_nchw
from .prediction import Prediction  # torch-free, shared with the ONNX runtime

if TYPE_CHECKING:
    import numpy as np
    from torchvision.models import ResNet

__all__ = [
    "BACKBONES",
    "DEFAULT_DECODER",
    "FIELDS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "KDFNet",
    "Prediction",
    "cpu_bf16",
    "load_model",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: Supported encoders: torchvision ResNet constructor names and EfficientNet-Lite0.
RESNETS = ("resnet18", "resnet34", "resnet50", "resnet101", "resnet152")
LITE0 = "efficientnet-lite0"
BACKBONES = (*RESNETS, LITE0)
#: The light decoder's settings (``KDFNet(decoder=...)``, efficientnet-lite0 only).
DEFAULT_DECODER: dict[str, Any] = {"out_stride": 4, "width": 64, "depthwise": True, "coords": False}

#: What the network regresses per keypoint: KDFNet's distance (1 channel, t = log(D / r)) or
#: PVNet's unit direction towards the keypoint (2 channels, x and y), the paper's baseline.
FIELDS = {"distance": 1, "direction": 2}

_DECODER = (256, 128, 64, 64, 32)  # channels at strides 16, 8, 4, 2, 1
_STEM = 32  # channels of the full-resolution input features


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class _Up(nn.Module):
    """ConvTranspose 2x2 stride 2, concatenate the skip, two conv 3x3 + BN + ReLU."""

    def __init__(self, cin: int, cskip: int, cout: int) -> None:
        super().__init__()
        self.up = nn.ConvTranspose2d(cin, cout, 2, stride=2)
        self.conv = nn.Sequential(_conv_bn_relu(cout + cskip, cout), _conv_bn_relu(cout, cout))

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([self.up(x), skip], dim=1))


def _build_resnet(name: str) -> ResNet:
    import torchvision

    if name not in RESNETS:
        raise ValueError(f"backbone: expected one of {BACKBONES}, got {name!r}")
    net = getattr(torchvision.models, name)(weights=None)
    del net.fc, net.avgpool  # fully convolutional
    return net


class KDFNet(nn.Module):
    """ResNet encoder + up-convolution decoder with skips; outputs ``kdf`` and ``mask``.

    Args:
        num_keypoints: K, the number of keypoint distance fields.
        backbone: one of ``BACKBONES`` ("resnet18", "resnet34", "resnet50", ...).
        pretrained: optional local path: a torchvision ResNet state dict (loaded into the encoder;
            ``fc.*`` keys ignored) or a kdfvote checkpoint (every tensor whose name and shape match
            is loaded, so a checkpoint for another K still gives its encoder and decoder).
        r: the r of the parameterisation the network is trained with; :meth:`predict_fields` decodes
            with it (stored in checkpoints).
        field: "distance" (KDFNet) or "direction" (PVNet's unit vectors, 2K channels).
        num_objects: O, the objects one network poses (per-object fields, a segmentation over
            O + 1 classes when O > 1).
        obj_ids: the O objects' dataset ids (e.g. BOP ``obj_id``), default ``0 .. O - 1``.
        decoder: settings of the light decoder (efficientnet-lite0 only): ``out_stride`` (1, 2, 4),
            ``width`` (channels), ``depthwise`` (bool); missing keys from ``DEFAULT_DECODER``.
        amodal: a second head, each object's whole silhouette with its hidden parts (the
            module docstring).

    ``pretrained="imagenet"`` (efficientnet-lite0) loads the encoder's ImageNet weights installed
    by the ``[efficientnet]`` extra.

    ``forward(x)`` takes (N, 3, H, W) float in [0, 1] and returns ``{"kdf": (N, K, H, W) t,
    "mask": (N, 1, H, W) logits}`` (a direction model: ``{"direction": (N, 2K, H, W), "mask"}``,
    channels 2k and 2k+1 the x and y of keypoint k), and with ``amodal`` ``"amodal"``
    (N, O, H, W) logits (N, 1, H, W with ``objects``).
    """

    mean: torch.Tensor  # buffers (registered in __init__)
    std: torch.Tensor
    # the modules of one backbone or the other (_init_lite / _init_resnet)
    encoder: Any
    decoder: Any
    stem: nn.Module
    up16: _Up
    up8: _Up
    up4: _Up
    up2: _Up
    up1: _Up

    def __init__(
        self,
        num_keypoints: int,
        backbone: str = "resnet18",
        pretrained: str | os.PathLike | None = None,
        *,
        r: float = _kdf.DEFAULT_R,
        field: str = "distance",
        num_objects: int = 1,
        obj_ids: list[int] | None = None,
        decoder: dict[str, Any] | None = None,
        amodal: bool = False,
    ) -> None:
        super().__init__()
        if int(num_keypoints) < 1:
            raise ValueError(f"num_keypoints: expected >= 1, got {num_keypoints}")
        if field not in FIELDS:
            raise ValueError(f"field: expected one of {sorted(FIELDS)}, got {field!r}")
        if backbone not in BACKBONES:
            raise ValueError(f"backbone: expected one of {BACKBONES}, got {backbone!r}")
        if not is_int(num_objects) or num_objects < 1:
            raise ValueError(f"num_objects: expected an int >= 1, got {num_objects!r}")
        self.num_objects = num_objects
        ids = list(range(num_objects)) if obj_ids is None else [int(i) for i in obj_ids]
        if len(ids) != num_objects or len(set(ids)) != num_objects:
            raise ValueError(f"obj_ids: expected {num_objects} distinct ids, got {obj_ids!r}")
        self.obj_ids = ids
        self.num_keypoints = int(num_keypoints)
        self.field = field
        #: Under autocast, run the 1x1 output head in float32 (see bench/train_speed.py).
        self.head_fp32 = True
        self.backbone_name = backbone
        self.r = float(r)
        n_fields = self.num_objects * self.num_keypoints * FIELDS[field]
        self._n_fields = n_fields
        n_mask = 1 if self.num_objects == 1 else self.num_objects + 1
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.decoder_args: dict[str, Any] | None = None
        if backbone == LITE0:
            self._init_lite(decoder, n_fields + n_mask)
        else:
            if decoder is not None:
                raise ValueError(f"decoder: only for backbone={LITE0!r}, got {backbone!r}")
            self._init_resnet(backbone, n_fields + n_mask)
        if not isinstance(amodal, bool):
            raise TypeError(f"amodal: expected a bool, got {type(amodal).__name__}")
        self.amodal = amodal
        if amodal:
            self.amodal_head = nn.Conv2d(self.head.in_channels, self.num_objects, 1)
        if pretrained is not None:
            self.load_pretrained(pretrained)

    def _init_lite(self, decoder: dict[str, Any] | None, n_out: int) -> None:
        from .encoders import EfficientNetLite0, LightDecoder

        args = dict(DEFAULT_DECODER)
        unknown = set(decoder or {}) - set(args)
        if unknown:
            raise ValueError(
                f"decoder: unknown settings {sorted(unknown)}; expected {sorted(args)}"
            )
        args.update(decoder or {})
        self.decoder_args = args
        self.encoder = EfficientNetLite0()
        self.decoder = LightDecoder(self.encoder.channels, **args)
        self.head = nn.Conv2d(self.decoder.width, n_out, 1)

    def _init_resnet(self, backbone: str, n_out: int) -> None:
        self.encoder = _build_resnet(backbone)
        c2 = self.encoder.conv1.out_channels
        c4, c8, c16, c32 = (
            _last_channels(getattr(self.encoder, f"layer{i}")) for i in (1, 2, 3, 4)
        )
        d16, d8, d4, d2, d1 = _DECODER
        self.stem = _conv_bn_relu(3, _STEM)
        self.up16 = _Up(c32, c16, d16)
        self.up8 = _Up(d16, c8, d8)
        self.up4 = _Up(d8, c4, d4)
        self.up2 = _Up(d4, c2, d2)
        self.up1 = _Up(d2, _STEM, d1)
        # The two heads, kdf (K channels) and mask (1), as one 1x1 convolution: the same as two
        # 1x1 heads on these features, and one full-resolution pass instead of two on the CPU.
        self.head = nn.Conv2d(d1, n_out, 1)

    @property
    def model_args(self) -> dict[str, Any]:
        """What rebuilds this network (stored in checkpoints, weights files and ONNX metadata)."""
        args: dict[str, Any] = {
            "num_keypoints": self.num_keypoints,
            "backbone": self.backbone_name,
            "field": self.field,
        }
        if self.num_objects > 1:
            args["num_objects"] = self.num_objects
            args["obj_ids"] = list(self.obj_ids)
        if self.decoder_args is not None:
            args["decoder"] = dict(self.decoder_args)
        if self.amodal:
            args["amodal"] = True
        return args

    # --------------------------------------------------------------------------------- forward
    def forward(
        self, x: torch.Tensor, objects: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """The raw outputs; with ``objects`` ((N,) int64 indices into :attr:`obj_ids`, several
        objects only), ``kdf`` holds only each image's object's K channels, chosen before the
        upsampling (cheaper than upsampling all O x K)."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"x: expected (N, 3, H, W), got shape {tuple(x.shape)}")
        h, w = x.shape[-2:]
        x = (x - self.mean) / self.std
        ph, pw = (-h) % 32, (-w) % 32
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        features = (
            self.decoder(self.encoder(x), x)
            if self.decoder_args is not None
            else self._resnet_features(x)
        )
        y = self._head(self.head, features)
        c = self._n_fields
        name = "kdf" if self.field == "distance" else "direction"
        fields, mask = y[:, :c], y[:, c:]
        if objects is not None and self.num_objects > 1:
            per = self.num_keypoints * FIELDS[self.field]
            idx = objects.to(y.device).long().view(-1, 1) * per + torch.arange(per, device=y.device)
            fields = torch.gather(fields, 1, idx[:, :, None, None].expand(-1, -1, *y.shape[-2:]))
        out = {name: fields, "mask": mask}
        if self.amodal:
            z = self._head(self.amodal_head, features)
            if objects is not None and self.num_objects > 1:
                idx = objects.to(z.device).long().view(-1, 1, 1, 1)
                z = torch.gather(z, 1, idx.expand(-1, 1, *z.shape[-2:]))
            out["amodal"] = z
        if self.decoder_args is not None:
            out = {k: self.decoder.upsample(v) for k, v in out.items()}
        return {k: v[..., :h, :w] for k, v in out.items()}

    def _head(self, head: nn.Conv2d, y: torch.Tensor) -> torch.Tensor:
        if self.head_fp32 and torch.is_autocast_enabled(y.device.type):
            # the regression output in float32 under bf16/fp16 autocast: one cheap 1x1 conv
            with torch.autocast(y.device.type, enabled=False):
                return head(y.float())
        return head(y)

    def _resnet_features(self, x: torch.Tensor) -> torch.Tensor:
        e = self.encoder
        s1 = self.stem(x)
        s2 = e.relu(e.bn1(e.conv1(x)))
        s4 = e.layer1(e.maxpool(s2))
        s8 = e.layer2(s4)
        s16 = e.layer3(s8)
        s32 = e.layer4(s16)
        y = self.up16(s32, s16)
        y = self.up8(y, s8)
        y = self.up4(y, s4)
        y = self.up2(y, s2)
        return self.up1(y, s1)

    # ------------------------------------------------------------------------------- inference
    @torch.no_grad()
    def predict_fields(
        self,
        images: Any,
        r: float | None = None,
        *,
        bf16: bool | None = None,
        obj_id: int | None = None,
    ) -> Prediction:
        """Run the network in eval mode and decode its fields for :func:`kdfvote.vote`.

        Args:
            images: a NumPy H x W x 3 uint8 RGB image, a list of them (one size), an N x H x W x 3
                uint8 array, or a torch N x 3 x H x W float tensor in [0, 1].
            r: the r to decode with; defaults to ``self.r`` (the one the network was trained with,
                whatever the input size).
            bf16: run the forward in bfloat16 autocast on the CPU; None (default) does so where
                the CPU has native bf16 (AMX / AVX512-BF16, :func:`kdfvote.model.cpu_bf16`).
                Outputs are float32 either way; CUDA always runs in float32 here.
            obj_id: for a network of several objects, the object (one of :attr:`obj_ids`) whose
                fields and mask to return (its class probability of the segmentation; ``others``
                the other objects' together); required there, and must be None or the one id
                for a single-object network.

        Returns:
            :class:`Prediction` (distances (N, K, H, W), mask (N, H, W), t (N, K, H, W), all
            float32; ``amodal`` (N, H, W) the whole silhouette's probability for a network
            with that head): NumPy arrays for NumPy input, tensors on the model's device for a
            tensor.
        """
        r = self.r if r is None else float(r)
        o = self.object_index(obj_id)
        as_numpy = not isinstance(images, torch.Tensor)
        out = self._eval_forward(images, o, bf16)
        others = None
        if self.num_objects > 1:
            p = torch.softmax(out["mask"].float(), dim=1)
            mask = p[:, o + 1]
            others = (1.0 - p[:, 0] - mask).clamp_(0.0, 1.0)  # any other object's class
        else:
            mask = torch.sigmoid(out["mask"].float())[:, 0]
        amodal = torch.sigmoid(out["amodal"].float())[:, 0] if "amodal" in out else None

        def done(*fields):
            if as_numpy:
                fields = tuple(None if f is None else f.cpu().numpy() for f in fields)
            return Prediction(*fields)

        if self.field == "direction":
            n, _, h, w = out["direction"].shape
            v = out["direction"].float().reshape(n, self.num_keypoints, 2, h, w).contiguous()
            return done(None, mask, None, v, others, amodal)
        t = out["kdf"].float().contiguous()
        return done(_kdf.decode(t, r), mask, t, None, others, amodal)

    def _eval_forward(self, images: Any, o: int, bf16: bool | None) -> dict[str, torch.Tensor]:
        """The raw outputs in eval mode (the mode restored after), object ``o``'s fields; bf16
        autocast on the CPU as :meth:`predict_fields` says."""
        device = next(self.parameters()).device
        x = _images_to_tensor(images).to(device).contiguous(memory_format=torch.channels_last)
        use_bf16 = device.type == "cpu" and (cpu_bf16() if bf16 is None else bool(bf16))
        was_training = self.training
        self.eval()
        try:
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
                objects = torch.full((x.shape[0],), o, dtype=torch.long)
                return self(x, objects if self.num_objects > 1 else None)
        finally:
            self.train(was_training)

    @torch.no_grad()
    def predict_classes(self, images: Any, *, bf16: bool | None = None) -> np.ndarray:
        """The segmentation's class probabilities: (N, 1 + O, H, W) float32 NumPy, channel 0 the
        background and ``1 + i`` the object ``obj_ids[i]`` (a single-object network: background
        and object). ``images`` and ``bf16`` as in :meth:`predict_fields`; what
        :func:`kdfvote.locate.find_objects` scans a frame with."""
        out = self._eval_forward(images, 0, bf16)  # any object: the fields are unused
        z = out["mask"].float()
        if self.num_objects > 1:
            p = torch.softmax(z, dim=1)
        else:
            q = torch.sigmoid(z)
            p = torch.cat([1.0 - q, q], dim=1)
        return p.cpu().numpy()

    def object_index(self, obj_id: int | None) -> int:
        """The index in :attr:`obj_ids` of ``obj_id`` (:func:`kdfvote.prediction.object_index`)."""
        from .prediction import object_index

        return object_index(self.obj_ids, obj_id)

    # ----------------------------------------------------------------------------- weights I/O
    def load_pretrained(self, path: str | os.PathLike) -> list[str]:
        """Load weights from a local file (never a download); returns the names that were loaded.

        A kdfvote checkpoint or weights file (:mod:`kdfvote.weights`, e.g. the shipped swab model,
        to continue its training) loads every tensor whose name and shape match; any other file is
        read as a torchvision ResNet state dict and loaded strictly into the encoder (``fc.*``
        dropped).
        """
        from .checkpoint import check_checkpoint, is_checkpoint, read_file
        from .weights import is_weights, unpack_weights

        if isinstance(path, str) and path == "imagenet":
            return self._load_imagenet()
        path = os.fspath(path)
        obj = read_file(path)
        if is_weights(obj):
            obj = {"model": unpack_weights(obj, path)[2]}  # digest-checked, dequantised
        elif is_checkpoint(obj):
            obj = check_checkpoint(obj, path)  # the weights' digest and the metadata
        if "model" in obj and isinstance(obj["model"], dict):
            own = self.state_dict()
            sd = {k: v for k, v in obj["model"].items() if k in own and own[k].shape == v.shape}
            self.load_state_dict(sd, strict=False)
            if self.amodal and "amodal_head.weight" not in sd and "head.weight" in sd:
                self._amodal_from_segmentation()
            if not self.amodal and "amodal_head.weight" in obj["model"]:
                import warnings

                warnings.warn(
                    f"pretrained: {path} has an amodal head, which this network (amodal=False) "
                    "leaves out; build it with amodal=True (kdfvote train --amodal) to keep it",
                    stacklevel=2,
                )
            return sorted(sd)
        found = obj.get("state_dict", obj) if isinstance(obj, dict) else None
        if not isinstance(found, dict):
            raise ValueError(f"pretrained: {path} is neither a kdfvote checkpoint nor a state dict")
        if self.backbone_name == LITE0:
            from .encoders import CLASSIFIER_PREFIXES

            enc = {k: v for k, v in found.items() if not k.startswith(CLASSIFIER_PREFIXES)}
        else:
            enc = {
                k.removeprefix("module."): v for k, v in found.items() if not k.startswith("fc.")
            }
        self.encoder.load_state_dict(enc, strict=True)
        return sorted(f"encoder.{k}" for k in enc)

    @torch.no_grad()
    def _amodal_from_segmentation(self) -> None:
        """Start the amodal head as the segmentation's logit of each object against the
        background (the one mask logit for a single object): the seen silhouette, to grow."""
        assert self.head.bias is not None and self.amodal_head.bias is not None
        w, b = self.head.weight[self._n_fields :], self.head.bias[self._n_fields :]
        if self.num_objects > 1:
            w, b = w[1:] - w[:1], b[1:] - b[:1]
        self.amodal_head.weight.copy_(w)
        self.amodal_head.bias.copy_(b)

    def _load_imagenet(self) -> list[str]:
        if self.backbone_name != LITE0:
            raise ValueError(
                f"pretrained: 'imagenet' is installed for {LITE0!r} only (the [efficientnet] "
                f"extra); for {self.backbone_name!r} give a local torchvision state dict"
            )
        from .encoders import imagenet_weights

        sd = imagenet_weights()
        self.encoder.load_state_dict(sd, strict=True)
        return sorted(f"encoder.{k}" for k in sd)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, map_location: Any = "cpu") -> KDFNet:
        """Build the network a checkpoint describes and load its weights (eval mode).

        The checkpoint's metadata (object name, 3D keypoints, input size, config) is kept in
        ``model.checkpoint_meta``.
        """
        from .checkpoint import load_checkpoint

        return _from_checkpoint_dict(
            cls, load_checkpoint(path, map_location=map_location), map_location
        )


_CHECKPOINT_META = ("object", "input_size", "r", "config", "command", "versions", "step")


def _build(cls, model_args: dict, r: float, state: dict, meta: dict, map_location: Any):
    """The eval-mode network these arguments describe, ``state`` loaded, ``meta`` kept in
    ``checkpoint_meta``."""
    model = cls(
        model_args["num_keypoints"],
        model_args["backbone"],
        r=r,
        field=model_args.get("field", "distance"),
        num_objects=int(model_args.get("num_objects", 1)),
        obj_ids=model_args.get("obj_ids"),
        decoder=model_args.get("decoder"),
        amodal=bool(model_args.get("amodal", False)),
    )
    model.load_state_dict(state)
    model.checkpoint_meta = meta
    if isinstance(map_location, (str, torch.device)):
        model.to(torch.device(map_location))
    return model.eval()


def _from_checkpoint_dict(cls, ckpt: dict[str, Any], map_location: Any):
    meta = {k: ckpt.get(k) for k in _CHECKPOINT_META}
    return _build(cls, ckpt["model_args"], ckpt["r"], ckpt["model"], meta, map_location)


def load_model(path: str | os.PathLike, map_location: Any = "cpu") -> KDFNet:
    """A :class:`KDFNet` (eval mode, float32) from a weights file (:mod:`kdfvote.weights`) or a
    training checkpoint, read once; ``model.checkpoint_meta`` holds the metadata either way.

    Raises:
        ValueError: naming the file: not a file, neither format, a newer format, a digest that
            does not match the tensors, non-finite weights, inconsistent metadata.
    """
    from .checkpoint import check_checkpoint, read_file
    from .weights import is_weights, unpack_weights

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"path: {path} is not a file")
    obj = read_file(path, map_location="cpu")
    if not is_weights(obj):
        return _from_checkpoint_dict(KDFNet, check_checkpoint(obj, path), map_location)
    args, meta, state = unpack_weights(obj, path)
    return _build(KDFNet, args, meta["r"], state, meta, map_location)


def cpu_bf16() -> bool:
    """True when this CPU computes bfloat16 natively (AMX-BF16 or AVX512-BF16) through oneDNN.

    Where it does, bf16 autocast runs the network 2-3x faster than float32; where it does not,
    bf16 is emulated and slower, so kdfvote keeps float32. ``KDFVOTE_BF16=0`` / ``=1`` overrides.
    """
    env = os.environ.get("KDFVOTE_BF16")
    if env is not None and env.strip() != "":
        return env.strip() not in ("0", "false", "no", "off")
    return _cpu_bf16_native()


_BF16_NATIVE: bool | None = None


def _cpu_bf16_native() -> bool:
    global _BF16_NATIVE
    if _BF16_NATIVE is None:
        flags: set[str] = set()
        try:
            with open("/proc/cpuinfo") as f:
                for line in f:
                    if line.startswith("flags"):
                        flags = set(line.split(":", 1)[1].split())
                        break
        except OSError:
            pass
        native = bool(flags & {"amx_bf16", "avx512_bf16"})
        if not flags:  # not Linux: ask oneDNN (true also where bf16 is merely emulated)
            try:
                native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
            except (AttributeError, RuntimeError):
                native = False
        _BF16_NATIVE = native and torch.backends.mkldnn.is_available()
    return _BF16_NATIVE


def _last_channels(layer: nn.Sequential) -> int:
    block = layer[-1]
    conv = block.conv3 if hasattr(block, "conv3") else block.conv2  # Bottleneck / BasicBlock
    if not isinstance(conv, nn.Conv2d):
        raise TypeError(f"expected a ResNet block ending in a Conv2d, got {type(conv).__name__}")
    return conv.out_channels


def _images_to_tensor(images: Any) -> torch.Tensor:
    if isinstance(images, torch.Tensor):
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected an N x 3 x H x W tensor, got {tuple(images.shape)}")
        return images.float()
    return torch.from_numpy(images_nchw(images))
