"""``PoseEstimator``: image -> KDF network -> distance vote -> PnP -> :class:`Pose`.

The second half, fields -> vote -> PnP, is :func:`pose_from_fields`, usable without a network
(e.g. on ground-truth fields, or fields from another model). The ``kdfvote predict`` command
(:mod:`kdfvote.cli.predict`) runs a checkpoint on image files and writes the poses as JSON and the
pictures as PNG.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from ._checks import is_int
from .geometry import solve_pnp
from .voting import vote

log = logging.getLogger(__name__)

#: ``PoseEstimator(runtime=...)``: what runs the network's forward pass.
RUNTIMES = ("auto", "torch", "onnxruntime")

__all__ = [
    "Pose",
    "PoseEstimator",
    "pose_from_fields",
    "pose_from_keypoints",
    "solver_for",
    "supported_keypoints",
]

#: Defaults of :func:`pose_from_fields`: a keypoint PnP uses needs this many voters and inliers.
MIN_VOTERS = 5
MIN_INLIERS = 3


@dataclass(frozen=True)
class Pose:
    """A pose estimate and what it came from.

    Attributes:
        R: (3, 3) float64 model-to-camera rotation. t: (3,) float64 translation (model units).
        keypoints_2d: (K, 2) voted keypoints in the input image's pixels.
        inlier_ratio: (K,) vote support of each keypoint.
        covariance: (K, 2, 2) keypoint covariances (with ``refine=True``) or None.
        used: (K,) bool, the keypoints the final PnP fit used (finite, enough vote support,
            a RANSAC inlier, a finite covariance when weighted).
        solver: "pnp" (:func:`kdfvote.geometry.solve_pnp`) or "axis"
            (:func:`kdfvote.geometry.axial.solve_axis_pose`: collinear keypoints, the roll
            canonical).
        score: the vote's support of the pose: the mean over the used keypoints of their winning
            hypotheses' inlier counts over their voters (in [0, 1]; the BOP CSV's score).
    """

    R: np.ndarray
    t: np.ndarray
    keypoints_2d: np.ndarray
    inlier_ratio: np.ndarray
    covariance: np.ndarray | None
    used: np.ndarray
    solver: str = "pnp"
    score: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        out = {}
        for k, v in asdict(self).items():
            out[k] = v if v is None or isinstance(v, str) else np.asarray(v).tolist()
        return out


def solver_for(keypoints_3d: Any) -> str:
    """The pose solver for these model keypoints: "axis" when they are collinear, else "pnp"."""
    from .geometry.axial import is_collinear

    return "axis" if is_collinear(keypoints_3d) else "pnp"


def supported_keypoints(
    res: Any,
    *,
    min_voters: int = MIN_VOTERS,
    min_inliers: int = MIN_INLIERS,
    min_inlier_ratio: float = 0.0,
) -> np.ndarray:
    """(K,) bool: the keypoints of a :class:`kdfvote.VoteResult` with enough vote support.

    A keypoint is supported when it is finite, had at least ``min_voters`` voters, its winning
    hypothesis at least ``min_inliers`` inliers and an inlier ratio of at least
    ``min_inlier_ratio``. (Two voters define a hypothesis and are its inliers by construction, so
    ``min_inliers >= 3`` asks for independent support.)
    """
    for name, v in (("min_voters", min_voters), ("min_inliers", min_inliers)):
        if not is_int(v) or v < 0:
            raise ValueError(f"{name}: expected an integer >= 0, got {v!r}")
    if isinstance(min_inlier_ratio, bool) or not (
        isinstance(min_inlier_ratio, (int, float, np.number)) and 0 <= min_inlier_ratio <= 1
    ):
        raise ValueError(f"min_inlier_ratio: expected a number in [0, 1], got {min_inlier_ratio!r}")
    return (
        np.all(np.isfinite(res.keypoints), axis=-1)
        & (np.asarray(res.n_voters) >= min_voters)
        & (np.asarray(res.scores) >= min_inliers)
        & (np.asarray(res.inlier_ratio) >= min_inlier_ratio)
    )


def pose_from_fields(
    distances: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    keypoints_3d: np.ndarray,
    *,
    weighted: bool = True,
    method: str = "epnp",
    ransac: bool = False,
    min_inlier_ratio: float = 0.0,
    solver: str | None = None,
    min_voters: int = MIN_VOTERS,
    min_inliers: int = MIN_INLIERS,
    onto_axis: bool = True,
    **vote_kwargs: Any,
) -> Pose:
    """Vote the keypoints of (K, H, W) fields over ``mask`` and solve PnP with ``K``.

    Args:
        distances: (Kp, H, W) distances in pixels. mask: (H, W) object mask.
        K: (3, 3) intrinsics of the image the fields are in.
        keypoints_3d: (Kp, 3) model keypoints, in the order of the fields.
        weighted: refine the vote (``refine=True``) and weight PnP by the keypoint covariances.
        method, ransac: passed to :func:`kdfvote.geometry.solve_pnp`.
        min_inlier_ratio: keypoints with less vote support are left out of PnP.
        min_voters, min_inliers: keypoints with fewer voters, or whose winning hypothesis has
            fewer inliers, are left out of PnP (:func:`supported_keypoints`).
        solver: None chooses from ``keypoints_3d``: "axis"
            (:func:`kdfvote.geometry.axial.solve_axis_pose`) when they are collinear, else "pnp";
            or force one.
        onto_axis: with the axis solver, move the keypoints onto ``mask``'s symmetry axis first
            (:func:`pose_from_keypoints`).
        **vote_kwargs: passed to :func:`kdfvote.vote`.
    """
    kps3 = np.asarray(keypoints_3d, dtype=np.float64)
    if hasattr(distances, "detach"):  # a torch tensor, e.g. bf16/fp16 autocast output
        distances = distances.detach().float().cpu().numpy()
    d = np.asarray(distances)
    if d.ndim != 3 or d.shape[0] != len(kps3):
        raise ValueError(
            f"distances: expected shape ({len(kps3)}, H, W) for {len(kps3)} keypoints_3d, "
            f"got {d.shape}"
        )
    res = vote(d, mask, refine=weighted, **vote_kwargs)
    return pose_from_keypoints(
        res,
        K,
        kps3,
        weighted=weighted,
        method=method,
        ransac=ransac,
        min_inlier_ratio=min_inlier_ratio,
        min_voters=min_voters,
        min_inliers=min_inliers,
        solver=solver,
        mask=mask,
        onto_axis=onto_axis,
    )


def pose_from_keypoints(
    res: Any,
    K: np.ndarray,
    keypoints_3d: np.ndarray,
    *,
    weighted: bool = True,
    method: str = "epnp",
    ransac: bool = False,
    min_inlier_ratio: float = 0.0,
    min_voters: int = MIN_VOTERS,
    min_inliers: int = MIN_INLIERS,
    solver: str | None = None,
    mask: Any = None,
    onto_axis: bool = True,
) -> Pose:
    """The pose from a vote's result (:class:`kdfvote.VoteResult` of the distance or direction
    vote): the supported keypoints (:func:`supported_keypoints`), then PnP or, for collinear
    ``keypoints_3d``, the axis solver (``solver=None`` chooses; "pnp" / "axis" force one).
    ``Pose.used`` is what the final fit really used (RANSAC inliers, finite covariances).

    ``mask`` (H, W), the voters' mask in the keypoints' pixels: with the axis solver and
    ``onto_axis`` (default), the keypoints are first moved onto the mask's symmetry axis
    (:func:`kdfvote.geometry.axial.onto_mask_axis`, when the mask is elongated), and
    ``Pose.keypoints_2d`` holds them as the fit used them."""
    kps3 = np.asarray(keypoints_3d, dtype=np.float64)
    solver = solver_for(kps3) if solver is None else solver
    if solver not in ("pnp", "axis"):
        raise ValueError(f"solver: expected 'pnp', 'axis' or None, got {solver!r}")
    used = supported_keypoints(
        res, min_voters=min_voters, min_inliers=min_inliers, min_inlier_ratio=min_inlier_ratio
    )
    cov = res.covariance if weighted and res.covariance is not None else None
    if cov is not None and solver == "axis":  # no usable covariance: left out of the fit
        used &= np.all(np.isfinite(cov.reshape(len(cov), -1)), axis=1)
    need = 3 if solver == "axis" else 4
    if used.sum() < need:
        raise ValueError(
            f"pose: only {int(used.sum())} keypoints were found (need {need} for the {solver} "
            "solver); the mask may be too small or the fields unusable"
        )
    cov_used = None if cov is None else cov[used]
    keypoints = np.asarray(res.keypoints, dtype=np.float64)
    if solver == "axis":
        from .geometry.axial import onto_mask_axis, solve_axis_pose

        if mask is not None and onto_axis:
            keypoints = onto_mask_axis(keypoints, mask)
        R, t = solve_axis_pose(kps3[used], keypoints[used], K, weights=cov_used)
    else:
        R, t, fitted = solve_pnp(
            kps3[used],
            keypoints[used],
            K,
            method=method,
            ransac=ransac,
            weights=cov_used,
            return_inliers=True,
        )
        used[np.flatnonzero(used)] = fitted
    n = np.maximum(np.asarray(res.n_voters)[used], 1)
    score = float(np.mean(np.asarray(res.scores)[used] / n))
    return Pose(R, t, keypoints, res.inlier_ratio, res.covariance, used, solver, score)


_FROM_MODEL: Any = object()  # "take it from the checkpoint" (None means "no limit")


class PoseEstimator:
    """A trained network for one object, with the vote and the pose solver after it.

    The defaults come from how the network was trained (its checkpoint's metadata):

    - a distance network votes with the ``max_distance`` it was trained with (the
      distance-limited loss leaves distances beyond it meaningless, so those pixels must not
      vote) and decodes with its ``r``; a direction network votes with
      :func:`kdfvote.voting.direction.direction_vote`;
    - the voters are the pixels of the *predicted* mask (as the paper does);
    - a network trained on object crops (``crop="object"``) sees the image cropped around ``roi``
      and resized to its input size; one trained on native-scale windows (``crop="window"``)
      sees the whole image (or a window around ``roi``) at its own scale;
    - a distance network's winners are refined on log-distance residuals (``refine="log"`` in
      :func:`kdfvote.vote`): it regresses t = ln(D / r), so its errors are alike in t and grow
      with the distance in pixels (the shipped swab model on its val split: 97 % of scenes
      within 5 px, median 1.75 px, against 91 % and 2.43 px refined in pixels);
    - collinear keypoints (an object with a symmetry axis) use the axis solver, after the
      keypoints are moved onto the predicted mask's symmetry axis (``onto_axis``);
    - vote settings stored with the weights (``meta["vote"]``, chosen on the validation split)
      are the vote's defaults.

    Args:
        model: a :class:`kdfvote.model.KDFNet` (``model.checkpoint_meta`` supplies the defaults).
        keypoints_3d: (K, 3) model keypoints (default: the checkpoint's).
        input_size: (H, W) to crop and resize to (default: from the checkpoint; None with
            ``crop="window"``).
        mask_threshold: mask probability above which a pixel votes.
        max_distance: the distance vote's limit in pixels; default the one tuned for the
            network on its validation split (``meta["vote"]``), else the limit it was trained
            with (None: all predicted-mask pixels vote).
        r: decode t = log(D / r) with this r (default: the network's).
        bf16: run the network in bf16 autocast on the CPU. None (the default) runs float32: bf16
            is 1.6-2x faster here, but it moves the fields by up to 0.04 in t and the shipped
            swab model's voted keypoints by 0.17 px median (docs/speed.md), so it is opt-in.
        runtime: what runs the forward pass. ``"auto"`` (default): onnxruntime for a KDFNet on
            the CPU in float32 when the ``[onnx]`` extra is installed (the model is exported in
            memory at the first prediction, ~2 s; same fields, ~2x faster), else torch.
            ``"torch"`` or ``"onnxruntime"`` force one. :attr:`model` is the torch network
            either way; :attr:`network` is what runs.
        **pose_kwargs: passed to :func:`pose_from_keypoints` (``weighted``, ``solver``,
            ``onto_axis``, ...) and the vote (``n_voters``, ``threshold``, ``refine``,
            ``cos_threshold``, ...). With the axis solver the keypoints are moved onto the
            predicted mask's symmetry axis before the pose (``onto_axis=False`` turns that off).
    """

    def __init__(
        self,
        model,
        keypoints_3d=None,
        *,
        input_size=_FROM_MODEL,
        mask_threshold=0.5,
        max_distance=_FROM_MODEL,
        r: float | None = None,
        bf16: bool | None = None,
        runtime: str = "auto",
        **pose_kwargs: Any,
    ) -> None:
        meta = getattr(model, "checkpoint_meta", None) or {}
        config = meta.get("config") or {}
        if keypoints_3d is None:
            keypoints_3d = (meta.get("object") or {}).get("keypoints_3d")
        if keypoints_3d is None:
            raise ValueError("keypoints_3d: not given and not in the model's checkpoint")
        if runtime not in RUNTIMES:
            raise ValueError(f"runtime: expected one of {RUNTIMES}, got {runtime!r}")
        self.model = model.eval()
        self.runtime = runtime
        self._runner: Any = None  # what runs the forward, chosen at the first prediction
        self.field = getattr(model, "field", "distance")
        self.keypoints_3d = np.asarray(keypoints_3d, dtype=np.float64)
        self.crop = config.get("crop", "object")
        if input_size is _FROM_MODEL:
            input_size = None if self.crop == "window" else meta.get("input_size")
        self.input_size = tuple(int(v) for v in input_size) if input_size else None
        vote_meta = dict(meta.get("vote") or {})
        if max_distance is _FROM_MODEL:  # the vote's tuned limit, else the training limit
            trained_limit = vote_meta.get("max_distance", config.get("max_distance"))
            max_distance = trained_limit if self.field == "distance" else None
        vote_meta.pop("max_distance", None)
        if max_distance is not None and not float(max_distance) > 0:
            raise ValueError(f"max_distance: expected > 0 pixels or None, got {max_distance!r}")
        self.max_distance = None if max_distance is None else float(max_distance)
        self.r = None if r is None else float(r)
        self.bf16 = bf16
        self.mask_threshold = float(mask_threshold)
        self.solver = pose_kwargs.pop("solver", None) or solver_for(self.keypoints_3d)
        # vote settings tuned for this network on its validation split (weights files may
        # carry them, e.g. a wider inlier threshold for learned fields); arguments win
        for key, value in vote_meta.items():
            pose_kwargs.setdefault(key, value)
        self.pose_kwargs = pose_kwargs

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, *, device: str = "cpu", **kw: Any):
        """Load a training checkpoint or a compact weights file (:mod:`kdfvote.weights`)."""
        from .model import load_model

        return cls(load_model(path, map_location=device), **kw)

    @classmethod
    def pretrained(cls, name: str = "swab", **kw: Any) -> PoseEstimator:
        """A model shipped with the package (no download): ``"swab"``, the toy set's swab stick.

        See :data:`kdfvote.weights.PRETRAINED` for what each was trained on and how well.
        """
        from .weights import pretrained_path

        return cls.from_checkpoint(pretrained_path(name), **kw)

    def _prepare(self, image: np.ndarray, K: np.ndarray, roi) -> dict[str, Any]:
        item: dict[str, Any] = {"image": np.asarray(image), "K": np.asarray(K, dtype=np.float64)}
        if item["image"].ndim != 3 or item["image"].shape[2] != 3:
            raise ValueError(f"image: expected (H, W, 3) RGB, got shape {item['image'].shape}")
        h, w = item["image"].shape[:2]
        from .data.augment import crop_around, warp_item

        if self.input_size is not None:
            item["bbox"] = roi if roi is not None else (0, 0, w - 1, h - 1)
            return crop_around(
                item,
                (self.input_size[1], self.input_size[0]),
                None,
                scale_range=(1.3, 1.3),
                jitter=0.0,
            )
        if roi is not None:  # native scale: a window around the box, 30 % larger, mult. of 32
            x, y, bw, bh = (float(v) for v in np.ravel(roi)[:4])
            side = int(np.ceil(max(bw, bh) * 1.3 / 32.0) * 32)
            cx, cy = x + bw / 2.0, y + bh / 2.0
            A = np.array(
                [
                    [1.0, 0.0, np.round((side - 1) / 2.0 - cx)],
                    [0.0, 1.0, np.round((side - 1) / 2.0 - cy)],
                ]
            )
            return warp_item(item, A, side)
        return item

    def predict(self, image: np.ndarray, K: np.ndarray, *, roi=None) -> tuple[Any, dict]:
        """The network's fields for ``image`` and the (possibly cropped) item they are in."""
        item = self._prepare(image, K, roi)
        return self.network.predict_fields(item["image"], **self._net_kwargs()), item

    @property
    def network(self) -> Any:
        """What runs the forward pass: :attr:`model` itself, or (``runtime``) its onnxruntime
        export, made from the model as it is at the first prediction."""
        if self._runner is None:
            self._runner = self._choose_runner()
        return self._runner

    def _choose_runner(self) -> Any:
        if self.runtime == "torch" or (self.runtime == "auto" and not self._onnx_suits()):
            return self.model
        try:
            from .export import OnnxKDFNet, onnx_bytes

            return OnnxKDFNet(onnx_bytes(self.model))
        except ImportError as e:
            if self.runtime == "onnxruntime":
                raise ImportError(
                    "runtime='onnxruntime' needs onnx and onnxruntime: pip install 'kdfvote[onnx]'"
                ) from e
        except Exception as e:  # an export failure: "auto" falls back to torch
            if self.runtime == "onnxruntime":
                raise
            log.warning("onnxruntime export failed (%s); running the network in torch", e)
        return self.model

    def _onnx_suits(self) -> bool:
        """onnxruntime runs the float32 forward ~2x faster than eager torch on the CPU with the
        same fields (``bench/pipeline.py``): use it for a KDFNet on the CPU in float32, where
        onnx and onnxruntime are installed."""
        if self.bf16 or not all(
            importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime")
        ):
            return False
        from .model import KDFNet

        m = self.model
        plain = (  # a KDFNet as it comes: no subclass or instance overriding its inference
            isinstance(m, KDFNet)
            and type(m).forward is KDFNet.forward
            and type(m).predict_fields is KDFNet.predict_fields
            and "predict_fields" not in vars(m)
        )
        return plain and all(p.device.type == "cpu" for p in m.parameters())

    def _net_kwargs(self) -> dict[str, Any]:
        # only what was set: a stand-in model may take just the images
        kw: dict[str, Any] = {}
        if self.r is not None:
            kw["r"] = self.r
        if self._takes_bf16():
            kw["bf16"] = bool(self.bf16)  # None: float32 (see the class docstring)
        return kw

    def _takes_bf16(self) -> bool:
        import inspect

        try:
            params = inspect.signature(self.model.predict_fields).parameters
        except (TypeError, ValueError):
            return False
        return "bf16" in params

    def vote(self, pred: Any, mask: np.ndarray, *, index: int = 0) -> Any:
        """Vote the keypoints of image ``index`` of a prediction over ``mask`` (the predicted
        mask, thresholded)."""
        kw = {k: v for k, v in self.pose_kwargs.items() if k not in _POSE_ONLY}
        weighted = self.pose_kwargs.get("weighted", True)
        if self.field == "direction":
            from .voting.direction import direction_vote

            kw.setdefault("refine", weighted)
            kw.pop("max_distance", None)
            return direction_vote(pred.directions[index], mask, **kw)
        # the network regresses t = ln(D / r): its errors are alike in t, so the winners are
        # refined on log-distance residuals (``refine="log"``)
        kw.setdefault("refine", "log" if weighted else False)
        kw.setdefault("max_distance", self.max_distance)
        return vote(pred.distances[index], mask, **kw)

    def estimate(self, image: np.ndarray, K: np.ndarray, *, roi=None) -> Pose:
        """Pose of the object in ``image`` (H, W, 3 uint8 RGB) seen with intrinsics ``K``.

        Args:
            roi: (x, y, w, h) box around the object (a detection); see the class docstring for
                what the network sees. Keypoints are voted in that view and returned in the
                original image's pixels; the pose uses the view's intrinsics.
        """
        pred, item = self.predict(image, K, roi=roi)
        return self.pose_from_prediction(pred, 0, item)

    def pose_from_prediction(self, pred: Any, index: int, item: dict[str, Any]) -> Pose:
        """Vote + pose on image ``index`` of a (batched) prediction, ``item`` the view
        :meth:`predict` returned with it; keypoints back to the original image's pixels.
        ``estimate`` is ``predict`` then this, for callers that also want the fields."""
        mask = pred.mask[index] > self.mask_threshold
        if not mask.any():
            raise ValueError("image: the network found no object pixel (empty mask)")
        res = self.vote(pred, mask, index=index)
        pk = {k: v for k, v in self.pose_kwargs.items() if k in _POSE_ONLY}
        pose = pose_from_keypoints(
            res, item["K"], self.keypoints_3d, solver=self.solver, mask=mask, **pk
        )
        if "crop" in item:
            A = np.asarray(item["crop"], dtype=np.float64)
            kp = (pose.keypoints_2d - A[:, 2]) / np.diag(A[:, :2])
            pose = replace(pose, keypoints_2d=kp)
        return pose

    __call__ = estimate

    @classmethod
    def from_onnx(cls, path: str | os.PathLike, *, providers=None, num_threads=None, **kw: Any):
        """An estimator that runs a model exported with ``kdfvote export --onnx`` through
        onnxruntime (the ``[onnx]`` extra); the vote and PnP are the same as with torch."""
        from .export import OnnxKDFNet

        return cls(OnnxKDFNet(path, providers=providers, num_threads=num_threads), **kw)

    def estimate_many(self, images, Ks, rois=None, *, max_batch: int = 16) -> list:
        """:meth:`estimate` for many (image, K, roi), the network run on batches of crops.

        Args:
            images, Ks: sequences of (H, W, 3) uint8 RGB images and their (3, 3) intrinsics.
            rois: a sequence of (x, y, w, h) boxes or None (whole image), or None for all.
            max_batch: crops per network call at most.

        Returns:
            One entry per input: a :class:`Pose`, or the ``ValueError`` that :meth:`estimate`
            would have raised (no object pixel, too few keypoints): a failure is an entry, not a
            lost batch.
        """
        n = len(images)
        if len(Ks) != n or (rois is not None and len(rois) != n):
            raise ValueError(
                f"Ks, rois: expected {n} of each (one per image), got {len(Ks)} "
                f"and {None if rois is None else len(rois)}"
            )
        rois = [None] * n if rois is None else list(rois)
        items = [self._prepare(im, K, roi) for im, K, roi in zip(images, Ks, rois, strict=True)]
        results: list = [None] * n
        by_shape: dict[tuple, list[int]] = {}
        for i, it in enumerate(items):
            by_shape.setdefault(it["image"].shape, []).append(i)
        step = max(1, int(max_batch))
        for idx in by_shape.values():
            for b in range(0, len(idx), step):
                chunk = idx[b : b + step]
                pred = self.network.predict_fields(
                    np.stack([items[i]["image"] for i in chunk]), **self._net_kwargs()
                )
                for j, i in enumerate(chunk):
                    try:
                        results[i] = self.pose_from_prediction(pred, j, items[i])
                    except ValueError as e:
                        results[i] = e
        return results


_POSE_ONLY = (
    "weighted",
    "method",
    "ransac",
    "min_inlier_ratio",
    "min_voters",
    "min_inliers",
    "onto_axis",
)
