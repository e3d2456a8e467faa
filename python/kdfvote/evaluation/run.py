"""Evaluate pose estimators on a BOP dataset: ADD(-S), 2D projection, AUC; BOP results CSV.

``kdfvote eval [CHECKPOINT...] --bop ROOT`` (:mod:`kdfvote.cli.eval`) scores the instances of a
BOP split (or exactly those of ``--targets test_targets_bop19.json``) and writes:

- the paper's Occlusion LINEMOD table (:mod:`kdfvote.evaluation.report`) as Markdown and JSON
  (``--out``), its caption saying which fields and which boxes were used;
- ``--json OUT``: ``{"objects": {"<obj_id>": {"add_s_accuracy", "proj_accuracy", "auc",
  "depth_error", "n"}}, "mean": {...}, "settings": {...}}`` (accuracies, AUC and the median
  signed depth error in percent);
- ``--csv OUT``: the BOP challenge's results file (``scene_id,im_id,obj_id,score,R,t,time``,
  bop_toolkit's ``inout.save_bop_results`` / ``check_bop_results``), which bop_toolkit scores;
- ``<out>.records.json``: one record per target instance, a failed one with its ``error``.

Fields (``--fields``): ``model`` runs the checkpoints (one per object); ``gt`` votes ground-truth
distance fields computed from the GT pose over the instance's visible mask (``mask_visib/`` files,
else rendered from the models), which needs no checkpoint and checks the vote -> PnP -> metrics ->
CSV chain on real cameras and poses; ``noisy`` adds Gaussian noise (``noise_sigma`` px) to those
fields and replaces a fraction ``noise_outliers`` of their values by uniform values in
[0, max D].

Boxes (``--boxes`` / ``--detections``, for ``--fields model``): ``gt`` is the annotation's
``bbox_visib`` (else ``bbox_obj``), an oracle; ``--detections FILE`` reads the BOP default
detections (best-scoring per image and object, or all with ``--all-detections``); with ``none`` a
network trained on object crops finds each object by scanning the whole image
(:meth:`kdfvote.pipeline.PoseEstimator.find`, one scan per frame for all its objects), one
trained on whole images sees the whole image.

Scale: frames load in DataLoader workers (``--workers``), the network runs on batches of crops
(``PoseEstimator.estimate_many``), masks are rendered only for ``--fields gt|noisy``, and under
``torchrun`` the frames are sharded by rank and the per-rank CSVs merged by rank 0.

Time (the CSV's ``time``, seconds per image): the image's share of the batched network time (a
batch's time split evenly over its crops), plus its votes and PnP, plus the detector's ``time``
for that image when detections are used; the same value for every estimate of the image.
The CSV's ``score`` is the pose's confidence, :attr:`kdfvote.pipeline.Pose.confidence` (in [0, 1]:
the inlier ratios of the keypoints PnP used, summed over all keypoints and divided by their
number); a threshold on it drops poses the vote barely supports.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np

from .._checks import _check_int
from . import metrics

__all__ = [
    "BOX_SOURCES",
    "FIELD_SOURCES",
    "GT_BOX_KINDS",
    "EvalSettings",
    "evaluate",
    "evaluate_item",
    "gt_box",
    "summarize",
]

#: Where the fields come from: the network, ground truth, ground truth plus noise.
FIELD_SOURCES = ("model", "gt", "noisy")

#: Where the boxes come from (``fields="model"``): the annotation, detections, none.
BOX_SOURCES = ("gt", "detections", "none")


def _score_pose(R, t, inst: Mapping[str, Any], points, diameter, symmetric, K) -> dict[str, Any]:
    e_add = float(metrics.add_s(R, t, inst["R"], inst["t"], points, symmetric=symmetric))
    e_proj = float(metrics.proj(R, t, inst["R"], inst["t"], K, points))
    z, z_true = float(np.ravel(t)[2]), float(np.ravel(inst["t"])[2])
    return {
        "add_s": e_add < 0.1 * diameter,
        "proj": e_proj < 5.0,
        "add_s_mm": e_add,
        "proj_px": e_proj,
        # signed: > 0 too far. Monocular poses fail most in depth, where ADD is strictest
        "depth_error": z / z_true - 1.0 if z_true > 0 else None,
    }


#: What an oracle box (``boxes="gt"``) was, by the name records give it in ``box``.
GT_BOX_KINDS = {
    "bbox_visib": "GT bbox_visib",
    "bbox_obj": "GT bbox_obj",
    "mask": "the rendered mask's box",
    "model": "the projected model's box",
}


def gt_box(inst: Mapping[str, Any]) -> tuple[Any, str]:
    """An instance's oracle box and where it came from (a ``GT_BOX_KINDS`` key): the annotation's
    ``bbox_visib``, else the item's ``bbox`` (``bbox_obj``, or without ``scene_gt_info.json`` the
    box of the rendered mask or of the projected model)."""
    if inst.get("bbox_visib") is not None:
        return inst["bbox_visib"], "bbox_visib"
    return inst.get("bbox"), str(inst.get("bbox_source", "bbox_obj"))


def evaluate_item(
    estimator, item: dict, points: np.ndarray, diameter: float, symmetric: bool
) -> dict[str, Any]:
    """One prediction scored: ``add_s`` (< 10 % of the diameter) and ``proj`` (< 5 px) flags,
    and the raw errors. A failed estimate (no mask, too few keypoints) counts as wrong."""
    rec: dict[str, Any] = {
        "obj_id": int(item["obj_id"]),
        "scene_id": int(item["scene_id"]),
        "im_id": int(item["im_id"]),
    }
    roi, rec["box"] = gt_box(item)
    try:
        pose = estimator.estimate(item["image"], item["K"], roi=roi)
    except ValueError as e:
        return {**rec, "add_s": False, "proj": False, "error": str(e)}
    scored = _score_pose(pose.R, pose.t, item, points, diameter, symmetric, item["K"])
    return {**rec, **scored, "R": pose.R.tolist(), "t": pose.t.tolist()}


class _Frames:
    """A map-style dataset over frames: each item is one image with its selected instances."""

    def __init__(
        self,
        dataset,
        groups: list[tuple[tuple[int, int], list[int]]],
        *,
        need_image: bool,
        need_masks: bool,
    ) -> None:
        self.dataset, self.groups = dataset, groups
        self.need_image, self.need_masks = need_image, need_masks

    def __len__(self) -> int:
        return len(self.groups)

    def __getitem__(self, j: int) -> dict[str, Any]:
        (scene_id, im_id), idx = self.groups[j]
        t0 = time.perf_counter()
        insts: list[dict[str, Any]] = []
        frame: dict[str, Any] = {}
        for i in idx:
            try:
                it = self.dataset[i]
            except (OSError, ValueError) as e:  # a missing / corrupt file: a record, not a crash
                return {"scene_id": scene_id, "im_id": im_id, "error": str(e), "indices": idx}
            frame = it
            keys = ("obj_id", "gt_id", "R", "t", "bbox", "bbox_source", "bbox_visib")
            inst = {k: it[k] for k in keys if k in it}
            if self.need_masks:
                inst["mask_visib"] = it.get("mask_visib")
            inst["index"] = i
            insts.append(inst)
        out = {
            "scene_id": scene_id,
            "im_id": im_id,
            "K": frame["K"],
            "instances": insts,
            "load_s": time.perf_counter() - t0,
            "shape": frame["image"].shape[:2],
        }
        if self.need_image:
            out["image"] = np.asarray(frame["image"])
        return out


def _as_list(batch):
    return batch


def _gt_pose(inst, K, kp3d, fields: str, noise: tuple[float, float], seed: list[int], vote_kw):
    """Vote GT (or noisy GT) fields over the instance's visible mask and solve PnP."""
    from .. import kdf
    from ..geometry import project
    from ..pipeline import pose_from_fields

    mask = inst.get("mask_visib")
    if mask is None or not np.any(mask):
        raise ValueError(
            "mask_visib: the instance has no visible pixel (no mask file, and the "
            "rendered mask is empty)"
        )
    ys, xs = np.nonzero(mask)
    pad = 2
    x0, y0 = max(int(xs.min()) - pad, 0), max(int(ys.min()) - pad, 0)
    x1 = min(int(xs.max()) + pad + 1, mask.shape[1])
    y1 = min(int(ys.max()) + pad + 1, mask.shape[0])
    kp2 = project(kp3d, K, inst["R"], inst["t"]) - (x0, y0)
    D = kdf.field(kp2, y1 - y0, x1 - x0)
    if fields == "noisy":
        sigma, frac = noise
        rng = np.random.default_rng(seed)
        D = np.abs(D + rng.normal(0.0, sigma, D.shape)).astype(np.float32)
        bad = rng.random(D.shape) < frac
        D[bad] = rng.uniform(0.0, float(D.max()), int(bad.sum())).astype(np.float32)
    Kc = np.array(K, dtype=np.float64)
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    pose = pose_from_fields(D, mask[y0:y1, x0:x1], Kc, kp3d, **vote_kw)
    return replace(pose, keypoints_2d=pose.keypoints_2d + (x0, y0))


def _confidence(pose) -> float:
    """The estimate's score in the CSV: the pose-level confidence, :attr:`Pose.confidence` (in
    [0, 1]); a pose made without one (NaN: a hand-made :class:`~kdfvote.pipeline.Pose`) gets it
    from its inlier ratios and used keypoints (:func:`kdfvote.pipeline.pose_confidence`)."""
    conf = float(pose.confidence)
    if math.isnan(conf):
        from ..pipeline import pose_confidence

        conf = pose_confidence(pose.inlier_ratio, pose.used)
    if not 0.0 <= conf <= 1.0:
        raise ValueError(f"pose.confidence: expected a number in [0, 1], got {conf!r}")
    return conf


@dataclass(frozen=True)
class EvalSettings:
    """What :func:`evaluate` runs with, checked once (the arguments of the same names)."""

    fields: str = "model"
    boxes: str = "gt"
    limit: int | None = None
    obj_ids: frozenset[int] | None = None
    noise_sigma: float = 1.0
    noise_outliers: float = 0.1
    vote_kwargs: Mapping[str, Any] = field(default_factory=dict)
    num_workers: int = 0
    batch_frames: int = 4
    rank: int = 0
    world_size: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.limit is not None:
            _check_int("limit", self.limit, 1)
        if self.fields not in FIELD_SOURCES:
            raise ValueError(f"fields: expected one of {FIELD_SOURCES}, got {self.fields!r}")
        if self.boxes not in BOX_SOURCES:
            raise ValueError(f"boxes: expected 'gt', 'detections' or 'none', got {self.boxes!r}")
        _check_int("num_workers", self.num_workers, 0)
        _check_int("batch_frames", self.batch_frames, 1)
        _check_int("world_size", self.world_size, 1)
        _check_int("rank", self.rank, 0)
        _check_int("seed", self.seed, 0)
        if self.rank >= self.world_size:
            raise ValueError(
                f"rank: expected 0 <= rank < world_size={self.world_size}, got {self.rank}"
            )
        if self.fields == "noisy":
            sigma, frac = float(self.noise_sigma), float(self.noise_outliers)
            if not (0 <= sigma < math.inf and 0 <= frac <= 1):
                raise ValueError(
                    f"noise_sigma / noise_outliers: expected finite >= 0 and in [0, 1], got "
                    f"{self.noise_sigma}, {self.noise_outliers}"
                )

    @property
    def gt_fields(self) -> bool:
        """Fields from the ground truth ("gt" / "noisy"): no network, masks needed."""
        return self.fields != "model"


@dataclass
class _FrameRun:
    """One loaded frame on its way through the run: what it took, and what came out."""

    frame: dict[str, Any]  # a _Frames item: scene_id, im_id, K, instances, image (model)
    spent: float = 0.0  # network (its share of the batch), votes and PnP, seconds
    det_time: float = 0.0  # the detector's time for this image (detections)
    results: list[_Result] = field(default_factory=list)


@dataclass(frozen=True)
class _Job:
    """One estimate to make: an object in a frame, in a box, for an instance or a detection."""

    run: _FrameRun
    obj_id: int
    roi: Any  # (x, y, w, h) or None: no box (PoseEstimator finds it)
    inst: dict[str, Any] | None  # the GT instance it is for (GT boxes, GT fields)
    det: dict[str, Any] | None  # the detection it came from


@dataclass(frozen=True)
class _Result:
    """An estimate (a pose, or the ValueError that stopped it) and what it was made for."""

    obj_id: int
    pose: Any  # a Pose, or the ValueError
    inst: dict[str, Any] | None
    det: dict[str, Any] | None


def _select(dataset, settings: EvalSettings, estimators) -> list[tuple[tuple[int, int], list[int]]]:
    """This shard's frames with their selected instances (``limit`` per object, the dataset's
    order): ``[((scene_id, im_id), [index, ...]), ...]``."""
    wanted = settings.obj_ids
    if wanted is None and not settings.gt_fields:
        wanted = frozenset(int(o) for o in estimators or {})
    counts: dict[int, int] = defaultdict(int)
    groups: dict[tuple[int, int], list[int]] = {}
    for i in range(len(dataset)):
        s, im, g = dataset.key(i)
        obj = int(dataset.annotation(s, im, g)["obj_id"])
        if wanted is not None and obj not in wanted:
            continue
        if settings.limit is not None and counts[obj] >= settings.limit:
            continue
        counts[obj] += 1
        groups.setdefault((s, im), []).append(i)
    return list(groups.items())[settings.rank :: settings.world_size]


def _gt_keypoints(dataset, shard, given: Mapping[int, np.ndarray] | None) -> dict[int, np.ndarray]:
    """Model keypoints per object for GT fields: ``given``, else 8 FPS + the box centre."""
    from ..keypoints import pvnet_keypoints

    kp3d = {int(k): v for k, v in (given or {}).items()}
    for obj in {dataset.annotation(*dataset.key(i))["obj_id"] for _, ix in shard for i in ix}:
        kp3d.setdefault(int(obj), pvnet_keypoints(dataset.model_points(obj), n_fps=8))
    return kp3d


def _loader(frames: _Frames, settings: EvalSettings) -> Iterable[list[dict]]:
    """Batches of ``batch_frames`` frames, loaded by DataLoader workers or in this process."""
    size = settings.batch_frames
    if settings.num_workers > 0:
        from torch.utils.data import DataLoader

        return DataLoader(
            cast(Any, frames),  # a map-style dataset; torch's stubs want a Dataset subclass
            batch_size=size,
            num_workers=settings.num_workers,
            collate_fn=_as_list,
            shuffle=False,
        )
    return (
        [frames[j] for j in range(b, min(b + size, len(frames)))]
        for b in range(0, len(frames), size)
    )


def _failed_frame(fr: dict[str, Any], dataset) -> list[dict[str, Any]]:
    """A frame that did not load: one failed record per selected instance."""
    out = []
    for i in fr["indices"]:
        s, im, g = dataset.key(i)
        obj = int(dataset.annotation(s, im, g)["obj_id"])
        out.append(
            {
                "obj_id": obj,
                "scene_id": s,
                "im_id": im,
                "gt_id": g,
                "add_s": False,
                "proj": False,
                "error": fr["error"],
            }
        )
    return out


def _jobs(run: _FrameRun, settings: EvalSettings, detections) -> list[_Job]:
    """The estimates one frame needs: one per instance (GT boxes or GT fields), one per object
    (no boxes), or one per detection."""
    fr = run.frame
    if settings.gt_fields or settings.boxes == "gt":
        return [
            _Job(run, int(inst["obj_id"]), gt_box(inst)[0], inst, None) for inst in fr["instances"]
        ]
    jobs = []
    for obj in sorted({int(inst["obj_id"]) for inst in fr["instances"]}):
        if settings.boxes == "none":
            jobs.append(_Job(run, obj, None, None, None))
            continue
        for det in (detections or {}).get((fr["scene_id"], fr["im_id"], obj), []):
            jobs.append(_Job(run, obj, det["bbox"], None, det))
            run.det_time = max(run.det_time, det["time"])
    return jobs


def _run_network(jobs: Sequence[_Job], estimators: Mapping[int, Any]) -> None:
    """Every job's estimate from its object's estimator: batched through ``estimate_many``
    (each job charged an equal share of the batch's time) where it has one."""
    by_obj: dict[int, list[_Job]] = defaultdict(list)
    for job in jobs:
        by_obj[job.obj_id].append(job)
    for obj, group in by_obj.items():
        est = estimators[obj]
        if hasattr(est, "estimate_many"):
            t0 = time.perf_counter()
            poses = est.estimate_many(
                [j.run.frame["image"] for j in group],
                [j.run.frame["K"] for j in group],
                [j.roi for j in group],
            )
            share = (time.perf_counter() - t0) / len(group)
            for job, pose in zip(group, poses, strict=True):
                job.run.spent += share
                job.run.results.append(_Result(obj, pose, job.inst, job.det))
            continue
        for job in group:
            t0 = time.perf_counter()
            try:
                pose = est.estimate(job.run.frame["image"], job.run.frame["K"], roi=job.roi)
            except ValueError as e:
                pose = e
            job.run.spent += time.perf_counter() - t0
            job.run.results.append(_Result(obj, pose, job.inst, job.det))


def _run_gt_fields(jobs: Sequence[_Job], settings: EvalSettings, kp3d) -> None:
    """Every job's estimate from ground-truth (or noisy) fields over its instance's mask."""
    noise = (float(settings.noise_sigma), float(settings.noise_outliers))
    for job in jobs:
        fr, inst = job.run.frame, job.inst
        assert inst is not None  # GT fields always have their instance
        t0 = time.perf_counter()
        try:
            seed = [settings.seed, fr["scene_id"], fr["im_id"], inst["gt_id"]]
            pose = _gt_pose(
                inst, fr["K"], kp3d[job.obj_id], settings.fields, noise, seed, settings.vote_kwargs
            )
        except ValueError as e:
            pose = e
        job.run.spent += time.perf_counter() - t0
        job.run.results.append(_Result(job.obj_id, pose, inst, None))


def evaluate(
    estimators: Mapping[int, Any] | None,
    dataset,
    *,
    limit: int | None = None,
    progress: bool = True,
    fields: str = "model",
    boxes: str = "gt",
    detections: Mapping[tuple[int, int, int], list[dict[str, Any]]] | None = None,
    keypoints_3d: Mapping[int, np.ndarray] | None = None,
    obj_ids: Iterable[int] | None = None,
    noise_sigma: float = 1.0,
    noise_outliers: float = 0.1,
    vote_kwargs: Mapping[str, Any] | None = None,
    num_workers: int = 0,
    batch_frames: int = 4,
    rank: int = 0,
    world_size: int = 1,
    estimates: list[dict[str, Any]] | None = None,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Score pose estimates on the instances of ``dataset``; one record per instance.

    Args:
        estimators: obj_id -> :class:`kdfvote.pipeline.PoseEstimator` (or anything with
            ``estimate(image, K, roi=)``; with ``estimate_many(images, Ks, rois)`` the network
            runs batched). Needed for ``fields="model"``; ignored otherwise.
        dataset: a :class:`kdfvote.data.bop.BOPDataset` (built with ``targets=`` to evaluate the
            BOP'19 targets; with ``masks=False`` for ``fields="model"``, so nothing is rendered).
        limit: instances per object at most (in the dataset's order).
        progress: a tqdm bar (rank 0 only).
        fields: "model", "gt" or "noisy" (see the module docstring).
        boxes: ``fields="model"``: "gt" (the annotation's ``bbox_visib``, else ``bbox``),
            "detections" (from ``detections``) or "none" (no box: see the module docstring).
        detections: from :func:`kdfvote.evaluation.bop_files.load_detections`, for
            ``boxes="detections"``.
        keypoints_3d: obj_id -> (K, 3) model keypoints for ``fields="gt"|"noisy"`` (default:
            ``pvnet_keypoints`` of the object's model points, 8 FPS + the box centre).
        obj_ids: the objects to evaluate (default: ``estimators``' keys for "model", all of the
            dataset's for "gt"/"noisy").
        noise_sigma, noise_outliers: the noise model of ``fields="noisy"``: Gaussian noise of
            this many pixels, and this fraction of field values replaced by uniform values in
            [0, max D]; seeded by (``seed``, scene, image, instance).
        vote_kwargs: passed to :func:`kdfvote.pipeline.pose_from_fields` for "gt"/"noisy".
        num_workers: DataLoader workers loading frames (0: in this process).
        batch_frames: frames per loader batch (their crops go through the network together).
        rank, world_size: this process's shard: frames ``rank::world_size``.
        estimates: if given, a list that receives every estimate as a BOP CSV row (dict with
            ``scene_id, im_id, obj_id, score, R, t, time``).
        seed: seeds the noise.

    Returns:
        One record per selected instance of this shard: ``obj_id``, ``scene_id``, ``im_id``,
        ``gt_id``, ``add_s``/``proj`` (bools), ``add_s_mm``, ``proj_px``, ``score``, ``R``, ``t``,
        ``time``; a failed one has ``add_s = proj = False`` and ``error`` (the reason).

    Raises:
        ValueError: an unknown ``fields`` / ``boxes``, no estimators for ``fields="model"``, no
            detections for ``boxes="detections"``, a bad shard.
    """
    settings = EvalSettings(
        fields=fields,
        boxes=boxes,
        limit=limit,
        obj_ids=None if obj_ids is None else frozenset(_ids(obj_ids)),
        noise_sigma=noise_sigma,
        noise_outliers=noise_outliers,
        vote_kwargs=dict(vote_kwargs or {}),
        num_workers=num_workers,
        batch_frames=batch_frames,
        rank=rank,
        world_size=world_size,
        seed=seed,
    )
    if not settings.gt_fields and not estimators:
        raise ValueError("estimators: fields='model' needs one estimator (checkpoint) per object")
    if not settings.gt_fields and boxes == "detections" and detections is None:
        raise ValueError("detections: boxes='detections' needs the detections (load_detections)")
    from tqdm import tqdm

    shard = _select(dataset, settings, estimators)
    frames = _Frames(
        dataset, shard, need_image=not settings.gt_fields, need_masks=settings.gt_fields
    )
    kp3d = _gt_keypoints(dataset, shard, keypoints_3d) if settings.gt_fields else {}
    records: list[dict[str, Any]] = []
    bar = tqdm(total=len(frames), disable=not progress or rank != 0, desc="eval", unit="image")
    for batch in _loader(frames, settings):
        runs = []
        for fr in batch:
            if "error" in fr:
                records += _failed_frame(fr, dataset)
            else:
                runs.append(_FrameRun(fr))
        jobs = [job for run in runs for job in _jobs(run, settings, detections)]
        if settings.gt_fields:
            _run_gt_fields(jobs, settings, kp3d)
        else:
            _run_network(jobs, estimators or {})
        gt_boxes = not settings.gt_fields and settings.boxes == "gt"
        for run in runs:
            records += _score_frame(run, dataset, estimates, gt_boxes=gt_boxes)
        bar.update(len(batch))
    bar.close()
    return records


def _ids(values: Iterable[int]) -> list[int]:
    out = []
    for v in values:
        out.append(_check_int("obj_ids", v, 0))
    return out


def _estimate_rows(run: _FrameRun, obj: int, results: Sequence[_Result], estimates) -> tuple:
    """The object's estimates in this frame as CSV rows (appended to ``estimates``):
    ``(good, errors)``, ``good`` as (score, row, instance hint), ``errors`` the failures'
    messages."""
    base = {"scene_id": int(run.frame["scene_id"]), "im_id": int(run.frame["im_id"])}
    good, errors = [], []
    for res in results:
        if isinstance(res.pose, Exception):
            errors.append(str(res.pose))
            continue
        score = _confidence(res.pose)
        row = {
            **base,
            "obj_id": obj,
            "score": score,
            "R": np.asarray(res.pose.R),
            "t": np.asarray(res.pose.t).reshape(3),
            "time": run.spent + run.det_time,
        }
        if res.det is not None:
            row["det_score"] = res.det["score"]
        if estimates is not None:
            estimates.append(row)
        good.append((score, row, res.inst))
    return good, errors


def _score_frame(
    run: _FrameRun, dataset, estimates: list | None, *, gt_boxes: bool = False
) -> list[dict[str, Any]]:
    """Match a frame's estimates to its instances and score them; CSV rows into ``estimates``.
    With ``gt_boxes`` each record names its instance's box source (``box``, see ``gt_box``).

    Greedy matching per object: the most confident estimate first, to its own instance (GT
    boxes, GT fields) if still free, else to the free instance it fits best (least ADD(-S)); an
    instance left without an estimate is a failed record (the estimate's error, or no
    detection)."""
    frame_time = run.spent + run.det_time
    K = run.frame["K"]
    base = {"scene_id": int(run.frame["scene_id"]), "im_id": int(run.frame["im_id"])}
    by_obj: dict[int, list[_Result]] = defaultdict(list)
    for res in run.results:
        by_obj[res.obj_id].append(res)
    insts_by_obj: dict[int, list] = defaultdict(list)
    for inst in run.frame["instances"]:
        insts_by_obj[int(inst["obj_id"])].append(inst)
    recs: list[dict[str, Any]] = []
    for obj in sorted(set(by_obj) | set(insts_by_obj)):
        pts, diam = dataset.model_points(obj), dataset.diameter(obj)
        sym = obj in metrics.LMO_SYMMETRIC_IDS
        good, errors = _estimate_rows(run, obj, by_obj.get(obj, []), estimates)
        free = list(insts_by_obj.get(obj, []))
        for score, row, inst in sorted(good, key=lambda g: -g[0]):
            if not free:
                break
            if inst is not None and any(f is inst for f in free):
                match = inst
                sc = _score_pose(row["R"], row["t"], match, pts, diam, sym, K)
            else:
                cands = [(_score_pose(row["R"], row["t"], f, pts, diam, sym, K), f) for f in free]
                sc, match = min(cands, key=lambda c: c[0]["add_s_mm"])
            free = [f for f in free if f is not match]
            rec = {**base, "obj_id": obj, "gt_id": int(match["gt_id"]), **sc, "score": score}
            if gt_boxes:
                rec["box"] = gt_box(match)[1]
            recs.append({**rec, "R": row["R"].tolist(), "t": row["t"].tolist(), "time": frame_time})
        for inst in free:
            reason = errors.pop(0) if errors else "no detection for this object in this image"
            recs.append(
                {
                    **base,
                    **({"box": gt_box(inst)[1]} if gt_boxes else {}),
                    "obj_id": obj,
                    "gt_id": int(inst["gt_id"]),
                    "add_s": False,
                    "proj": False,
                    "add_s_mm": None,
                    "proj_px": None,
                    "error": reason,
                    "time": frame_time,
                }
            )
    return recs


_SUMMARY_KEYS = ("add_s_accuracy", "proj_accuracy", "auc", "depth_error")


def summarize(
    records: Sequence[Mapping[str, Any]],
    objects: Sequence[int] | None = None,
    settings: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``--json`` summary: per object ``add_s_accuracy``, ``proj_accuracy``, ``auc`` (ADD(-S)
    up to 100 mm, ``metrics.auc``), all in percent, ``depth_error`` (the median of the records'
    signed relative depth errors, in percent: > 0 too far; None without any) and ``n``; their
    unweighted mean over the objects (``n``: the total); the run's ``settings``."""
    by_obj: dict[int, list] = defaultdict(list)
    for r in records:
        by_obj[int(r["obj_id"])].append(r)
    objs = sorted(by_obj) if objects is None else [int(o) for o in objects]
    out: dict[str, Any] = {}
    for o in objs:
        rs = by_obj.get(o, [])
        if not rs:
            out[str(o)] = {k: None for k in _SUMMARY_KEYS} | {"n": 0}
            continue
        err = [math.inf if r.get("add_s_mm") is None else float(r["add_s_mm"]) for r in rs]
        depth = [float(r["depth_error"]) for r in rs if r.get("depth_error") is not None]
        out[str(o)] = {
            "add_s_accuracy": 100.0 * float(np.mean([bool(r["add_s"]) for r in rs])),
            "proj_accuracy": 100.0 * float(np.mean([bool(r["proj"]) for r in rs])),
            "auc": 100.0 * metrics.auc(err, 100.0),
            "depth_error": 100.0 * float(np.median(depth)) if depth else None,
            "n": len(rs),
        }
    mean: dict[str, Any] = {"n": int(sum(v["n"] for v in out.values()))}
    for k in _SUMMARY_KEYS:
        vals = [v[k] for v in out.values() if v[k] is not None]
        mean[k] = float(np.mean(vals)) if vals else None
    return {"objects": out, "mean": mean, "settings": dict(settings or {})}
