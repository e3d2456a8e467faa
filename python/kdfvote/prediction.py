"""What a KDF network predicts for a batch of images: :class:`Prediction` (NumPy only).

Both runtimes return it: the torch network (:meth:`kdfvote.model.KDFNet.predict_fields`) and its
ONNX export run by onnxruntime (:class:`kdfvote.export.OnnxKDFNet`), so the pipeline after the
network needs no torch.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from ._checks import is_int

__all__ = ["Prediction", "object_index"]


def object_index(obj_ids: list[int], obj_id: Any) -> int:
    """The index in ``obj_ids`` (a network's objects) of ``obj_id``.

    A network of one object poses whatever id its caller gives it (index 0, and None is fine);
    one of several objects needs one of its ids.

    Raises:
        TypeError: ``obj_id`` is not an integer.
        ValueError: ``obj_id`` missing for a network of several objects, or not one of its ids.
    """
    if obj_id is None:
        if len(obj_ids) > 1:
            raise ValueError(
                f"obj_id: this network poses {len(obj_ids)} objects {list(obj_ids)}; "
                "say which (obj_id=...)"
            )
        return 0
    if not is_int(obj_id):
        raise TypeError(f"obj_id: expected an int, got {type(obj_id).__name__}")
    if len(obj_ids) == 1:
        return 0
    if int(obj_id) not in obj_ids:
        raise ValueError(f"obj_id: expected one of {list(obj_ids)}, got {obj_id}")
    return list(obj_ids).index(int(obj_id))


class Prediction(NamedTuple):
    """Output of :meth:`kdfvote.model.KDFNet.predict_fields`, ready for :func:`kdfvote.vote`.

    Attributes:
        distances: (N, K, H, W) float32 decoded distances in pixels (None for a direction model).
        mask: (N, H, W) float32 mask probabilities in [0, 1] (threshold at 0.5 for the vote's mask).
        t: (N, K, H, W) float32 raw parameterised outputs (None for a direction model).
        directions: (N, K, 2, H, W) float32 direction fields of a direction model, else None.
        others: (N, H, W) float32, for a network of several objects the probability that a
            pixel shows another of them (where this one may be hidden), else None.
        amodal: (N, H, W) float32, for a network with the amodal head
            (``KDFNet(amodal=True)``) the probability that a pixel lies within the object's
            whole silhouette, hidden parts included, else None.
    """

    distances: Any
    mask: Any
    t: Any
    directions: Any = None
    others: Any = None
    amodal: Any = None
