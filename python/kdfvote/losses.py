"""Training losses: the soft-L1 KDF loss (paper eq. 3), its distance-limited and symmetric forms
(eq. 4), and the segmentation loss of the mask head.

All KDF losses take parameterised distances ``t = log(D / r)`` of shape (N, K, H, W) (see
:mod:`kdfvote.kdf`) and return a scalar tensor.

Default e: ``DEFAULT_E = 0.1``. The paper does not give its e. An error of e in t is a relative
distance error of exp(e) - 1, so e = 0.1 makes the loss quadratic for errors below ~10 % of the
distance (0.4 px, the vote's inlier threshold, at 4 px; 6.4 px at the 64-px training limit) and
linear beyond: large residuals, such as the clamped targets at a keypoint's own pixel or those at
occlusion edges, get bounded gradients, and the quadratic part still lets gradients fade near the
optimum. The parameterised targets span about [-2.8, 2.8] at 256x256, so e = 0.1 is a small part of
the range, as e = 1 is for Faster R-CNN's box offsets.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch
import torch.nn.functional as F

from . import kdf as _kdf

__all__ = [
    "segmentation_loss",
    "DEFAULT_E",
    "beyond_hinge_loss",
    "direction_loss",
    "distance_limited_kdf_loss",
    "kdf_loss",
    "mask_loss",
    "soft_l1",
    "symmetric_kdf_loss",
]

DEFAULT_E: float = 0.1


def _check_e(e: float) -> float:
    e = float(e)
    if not e > 0:
        raise ValueError(f"e: expected a positive threshold, got {e}")
    return e


def _check_pair(pred: torch.Tensor, target: torch.Tensor) -> None:
    if not isinstance(pred, torch.Tensor) or not isinstance(target, torch.Tensor):
        raise TypeError("pred, target: expected torch tensors")
    if pred.ndim != 4:
        raise ValueError(f"pred: expected (N, K, H, W), got shape {tuple(pred.shape)}")
    if pred.shape != target.shape:
        raise ValueError(
            f"target: expected the shape of pred {tuple(pred.shape)}, got {tuple(target.shape)}"
        )


def soft_l1(diff: torch.Tensor, e: float = DEFAULT_E) -> torch.Tensor:
    """Element-wise soft L1 of eq. 3: ``d^2 / (2e)`` where ``|d| < e``, else ``|d| - e/2``."""
    e = _check_e(e)
    return F.smooth_l1_loss(diff, torch.zeros_like(diff), reduction="none", beta=e)


def _weighted_mean(loss: torch.Tensor, weight: torch.Tensor | None, dims=None) -> torch.Tensor:
    """sum(w * l) / sum(w) over ``dims`` (all if None), w broadcast to l; 0 where sum(w) = 0."""
    if weight is None:
        return loss.mean() if dims is None else loss.mean(dim=dims)
    w = torch.broadcast_to(weight.to(loss.dtype), loss.shape)
    num = (w * loss).sum() if dims is None else (w * loss).sum(dim=dims)
    den = w.sum() if dims is None else w.sum(dim=dims)
    # where() on the denominator (not the quotient) keeps gradients finite when no element counts.
    return num / torch.where(den > 0, den, torch.ones_like(den))


def _check_weight(weight: Any, loss_shape: torch.Size) -> torch.Tensor | None:
    if weight is None:
        return None
    if not isinstance(weight, torch.Tensor):
        raise TypeError("weight: expected a torch tensor or None")
    try:
        torch.broadcast_shapes(tuple(weight.shape), tuple(loss_shape))
    except RuntimeError:
        raise ValueError(
            f"weight: shape {tuple(weight.shape)} does not broadcast to {tuple(loss_shape)}"
        ) from None
    return weight


def kdf_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    e: float = DEFAULT_E,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Soft-L1 loss on parameterised distances, the mean over all elements (paper eq. 3).

    Args:
        pred: (N, K, H, W) predicted t.
        target: (N, K, H, W) ground-truth t.
        e: the soft-L1 threshold (> 0), in units of t.
        weight: optional non-negative weight broadcastable to (N, K, H, W), e.g. an object mask
            of shape (N, 1, H, W). With a weight the loss is ``sum(w * l) / sum(w)``, both sums over
            all N*K*H*W elements of w broadcast to the loss's shape (a 0/1 mask thus gives the mean
            over the masked elements, each keypoint's counted once); it is 0 (with zero gradients)
            when the weight is zero everywhere.

    Returns:
        A scalar tensor.
    """
    _check_pair(pred, target)
    loss = soft_l1(pred - target, e)
    return _weighted_mean(loss, _check_weight(weight, loss.shape))


def _limit_weight(target_t: torch.Tensor, max_distance: float, r: float, weight):
    within = (_kdf.decode(target_t.detach(), r) < max_distance).to(target_t.dtype)
    return within if weight is None else within * weight


def _as_t(target: torch.Tensor, target_space: str, r: float) -> torch.Tensor:
    if target_space == "t":
        return target
    if target_space == "distance":
        return _kdf.encode(target, r)
    raise ValueError(f"target_space: expected 't' or 'distance', got {target_space!r}")


def distance_limited_kdf_loss(
    pred: torch.Tensor,
    target_distance_or_t: torch.Tensor,
    *,
    e: float = DEFAULT_E,
    max_distance: float = 64.0,
    r: float = _kdf.DEFAULT_R,
    target_space: Literal["t", "distance"] = "t",
    weight: torch.Tensor | None = None,
    beyond: float = 0.0,
) -> torch.Tensor:
    """:func:`kdf_loss` over only the elements whose true distance is below ``max_distance``.

    The paper (Sec. III-C, V-D) trains at large image sizes on elements within 64 px of the
    keypoint; the vote then takes ``max_distance`` too, so that voters far from a keypoint are
    ignored.

    Args:
        pred: (N, K, H, W) predicted t.
        target_distance_or_t: (N, K, H, W) ground truth: t (``target_space="t"``, the default, what
            :class:`kdfvote.training.KDFTrainingSet` yields) or distances in pixels
            (``target_space="distance"``).
        e: the soft-L1 threshold in units of t.
        max_distance: pixels; an element counts when its true distance D < max_distance.
        r: the r of the parameterisation (to turn t into D, or D into t).
        target_space: what ``target_distance_or_t`` holds.
        weight: optional extra weight, multiplied with the distance mask.
        beyond: weight of a hinge on the elements at or beyond ``max_distance``: there the
            prediction is only asked not to fall below the limit, ``soft_l1(relu(t_max - t))``
            with ``t_max = log(max_distance / r)``, averaged over those elements (times
            ``weight``). Without it (0, the paper's loss) a network predicts anything there,
            including distances under the limit, and those pixels then vote although the vote
            keeps only voters whose predicted distance is below ``max_distance``.

    Returns:
        A scalar: the mean of the soft-L1 over the counted elements (``sum(w * l) / sum(w)`` with
        w the 0/1 distance mask times ``weight``; 0 if no element is within ``max_distance``),
        plus ``beyond`` times the mean hinge beyond the limit.
    """
    if not max_distance > 0:
        raise ValueError(f"max_distance: expected > 0, got {max_distance}")
    target = _as_t(target_distance_or_t, target_space, r)
    _check_pair(pred, target)
    loss = soft_l1(pred - target, e)
    weight = _check_weight(weight, loss.shape)
    near = _weighted_mean(loss, _limit_weight(target, max_distance, r, weight))
    if not beyond > 0:
        if beyond < 0:
            raise ValueError(f"beyond: expected >= 0, got {beyond}")
        return near
    return near + beyond * beyond_hinge_loss(
        pred, target, e=e, max_distance=max_distance, r=r, weight=weight
    )


def beyond_hinge_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    e: float = DEFAULT_E,
    max_distance: float = 64.0,
    r: float = _kdf.DEFAULT_R,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """The hinge of :func:`distance_limited_kdf_loss` beyond the limit, on its own.

    The mean of ``soft_l1(relu(log(max_distance / r) - pred))`` over the elements whose true
    distance (``target`` is t) is at least ``max_distance`` (times ``weight``); 0 if there are none.
    """
    _check_pair(pred, target)
    if not max_distance > 0:
        raise ValueError(f"max_distance: expected > 0, got {max_distance}")
    far = (_kdf.decode(target.detach(), r) >= max_distance).to(target.dtype)
    w = _check_weight(weight, pred.shape)
    if w is not None:
        far = far * w
    hinge = soft_l1(torch.relu(math.log(max_distance / r) - pred), e)
    return _weighted_mean(hinge, far)


def _check_perms(perms: Any, k: int, device: torch.device) -> torch.Tensor:
    p = torch.as_tensor(perms, dtype=torch.long, device=device)
    if p.ndim != 2 or p.shape[1] != k or p.shape[0] < 1:
        raise ValueError(f"perms: expected shape (P, K={k}) with P >= 1, got {tuple(p.shape)}")
    ref = torch.arange(k, device=device)
    if not bool((p.sort(dim=1).values == ref).all()):
        raise ValueError("perms: every row must be a permutation of 0..K-1")
    return p


def symmetric_kdf_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    perms: Any,
    *,
    e: float = DEFAULT_E,
    weight: torch.Tensor | None = None,
    max_distance: float | None = None,
    r: float = _kdf.DEFAULT_R,
) -> torch.Tensor:
    """Permutation loss for objects with discrete symmetries (paper eq. 4).

    For each sample n the loss is ``min over s of L(pred[n], target[n, s])``, where ``target[n, s]``
    puts ground-truth keypoint ``s[k]`` in output channel k; the result is the mean over samples.

    Args:
        pred: (N, K, H, W) predicted t.
        target: (N, K, H, W) ground-truth t.
        perms: (P, K) ints, each row a permutation of the keypoint indices; include the identity.
        e: the soft-L1 threshold in units of t.
        weight: optional weight broadcastable to (N, K, H, W). A weight with a K axis of size K > 1
            belongs to the ground truth and is permuted with it.
        max_distance: if given, each permuted target is distance-limited as in
            :func:`distance_limited_kdf_loss` (the limit follows the permuted keypoints).
        r: the r of the parameterisation (used with ``max_distance``).

    Returns:
        A scalar. Per sample, L is the weighted mean of :func:`kdf_loss` over that sample's
        elements, so with ``perms=[identity]`` and no weight this equals ``kdf_loss``; with a weight
        it is the mean over samples of per-sample weighted means.
    """
    _check_pair(pred, target)
    n, k = pred.shape[:2]
    p = _check_perms(perms, k, pred.device)
    weight = _check_weight(weight, pred.shape)
    if max_distance is not None and not max_distance > 0:
        raise ValueError(f"max_distance: expected > 0 or None, got {max_distance}")
    permute_weight = weight is not None and weight.ndim == 4 and weight.shape[1] == k and k > 1
    per_perm = []
    for s in p:
        t_s = target[:, s]
        w_s = weight[:, s] if permute_weight and weight is not None else weight
        if max_distance is not None:
            w_s = _limit_weight(t_s, max_distance, r, w_s)
        per_perm.append(_weighted_mean(soft_l1(pred - t_s, e), w_s, dims=(1, 2, 3)))
    per_sample = torch.stack(per_perm, dim=1)  # (N, P)
    return per_sample.min(dim=1).values.mean()


def direction_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    *,
    beta: float = 1.0,
) -> torch.Tensor:
    """PVNet's vector-field loss: smooth-L1 on unit directions, over object pixels only.

    ``sum(m * smooth_l1(pred - target)) / (sum(m) * C)`` with C = 2K channels, as PVNet's
    ``smooth_l1_loss(vertex_pred * w, vertex * w) / w.sum() / C``.

    Args:
        pred: (N, 2K, H, W) predicted directions (x, y per keypoint).
        target: (N, 2K, H, W) ground-truth unit directions.
        mask: (N, H, W) or (N, 1, H, W) object mask (nonzero = object).
        beta: smooth-L1 transition point (> 0); PVNet uses 1.

    Returns:
        A scalar tensor; 0 (with zero gradients) when the mask is empty.
    """
    _check_pair(pred, target)
    if not beta > 0:
        raise ValueError(f"beta: expected > 0, got {beta}")
    if mask.ndim == 3:
        mask = mask[:, None]
    if mask.shape != (pred.shape[0], 1, *pred.shape[2:]):
        raise ValueError(
            f"mask: expected (N, H, W) matching pred {tuple(pred.shape)}, got {tuple(mask.shape)}"
        )
    w = (mask != 0).to(pred.dtype)
    loss = F.smooth_l1_loss(pred * w, target * w, reduction="sum", beta=beta)
    return loss / (w.sum() * pred.shape[1]).clamp_min(1.0)


def segmentation_loss(logits: torch.Tensor, seg: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of a network of several objects' segmentation, mean over all pixels.

    Args:
        logits: (N, O + 1, H, W) class logits (class 0 the background, o + 1 object o).
        seg: (N, H, W) int64 class of each pixel.
    """
    if logits.ndim != 4 or seg.shape != (logits.shape[0], *logits.shape[2:]):
        raise ValueError(
            f"logits, seg: expected (N, C, H, W) and (N, H, W), got {tuple(logits.shape)} "
            f"and {tuple(seg.shape)}"
        )
    return F.cross_entropy(logits, seg.long())


def mask_loss(
    logits: torch.Tensor,
    mask: torch.Tensor,
    *,
    dice_weight: float = 0.0,
    eps: float = 1.0,
) -> torch.Tensor:
    """Segmentation loss of the mask head: binary cross-entropy with logits, optionally + dice.

    ``loss = BCE(logits, mask)`` (mean over all pixels) ``+ dice_weight * (1 - dice)``, where
    ``dice = mean_n (2 sum(p m) + eps) / (sum(p) + sum(m) + eps)`` with p = sigmoid(logits), per
    sample n. The default ``dice_weight=0`` is plain BCE, as PVNet trains its mask head; a dice
    term helps very small objects.

    Args:
        logits: (N, 1, H, W) or (N, H, W) raw mask logits.
        mask: (N, H, W) or (N, 1, H, W) ground truth, bool / uint8 / float (nonzero = object).
        dice_weight: weight of the dice term (>= 0).
        eps: dice smoothing (> 0), in pixels.

    Returns:
        A scalar tensor.
    """
    if not isinstance(logits, torch.Tensor) or not isinstance(mask, torch.Tensor):
        raise TypeError("logits, mask: expected torch tensors")
    if logits.ndim == 4 and logits.shape[1] == 1:
        logits = logits[:, 0]
    if mask.ndim == 4 and mask.shape[1] == 1:
        mask = mask[:, 0]
    if logits.ndim != 3 or logits.shape != mask.shape:
        raise ValueError(
            f"logits, mask: expected (N, H, W) or (N, 1, H, W) of one size, got "
            f"{tuple(logits.shape)} and {tuple(mask.shape)}"
        )
    if dice_weight < 0:
        raise ValueError(f"dice_weight: expected >= 0, got {dice_weight}")
    target = mask.to(logits.dtype) if mask.is_floating_point() else (mask != 0).to(logits.dtype)
    loss = F.binary_cross_entropy_with_logits(logits, target)
    if dice_weight > 0:
        p = torch.sigmoid(logits)
        inter = (p * target).sum(dim=(1, 2))
        dice = (2 * inter + eps) / (p.sum(dim=(1, 2)) + target.sum(dim=(1, 2)) + eps)
        loss = loss + dice_weight * (1 - dice.mean())
    return loss
