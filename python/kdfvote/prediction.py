"""What a KDF network predicts for a batch of images: :class:`Prediction` (NumPy only).

Both runtimes return it: the torch network (:meth:`kdfvote.model.KDFNet.predict_fields`) and its
ONNX export run by onnxruntime (:class:`kdfvote.export.OnnxKDFNet`), so the pipeline after the
network needs no torch.
"""

from __future__ import annotations

from typing import Any, NamedTuple

__all__ = ["Prediction"]


class Prediction(NamedTuple):
    """Output of :meth:`kdfvote.model.KDFNet.predict_fields`, ready for :func:`kdfvote.vote`.

    Attributes:
        distances: (N, K, H, W) float32 decoded distances in pixels (None for a direction model).
        mask: (N, H, W) float32 mask probabilities in [0, 1] (threshold at 0.5 for the vote's mask).
        t: (N, K, H, W) float32 raw parameterised outputs (None for a direction model).
        directions: (N, K, 2, H, W) float32 direction fields of a direction model, else None.
    """

    distances: Any
    mask: Any
    t: Any
    directions: Any = None
