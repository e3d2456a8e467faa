"""Evaluate pose estimators on a BOP dataset: ADD(-S), 2D projection, AUC; BOP results CSV.

``kdfvote eval [CHECKPOINT...] --bop ROOT`` (:mod:`kdfvote.cli.eval`) scores the instances of a
BOP split (or exactly those of ``--targets test_targets_bop19.json``) and writes:

- the paper's Occlusion LINEMOD table (:mod:`kdfvote.evaluation.report`) as Markdown and JSON
  (``--out``), its caption saying which fields and which boxes were used;
- ``--json OUT``: ``{"objects": {"<obj_id>": {"add_s_accuracy", "proj_accuracy", "auc", "n"}},
  "mean": {...}, "settings": {...}}`` (accuracies and AUC in percent);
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
detections (best-scoring per image and object, or all with ``--all-detections``); ``none`` runs the
network on the whole image.

Scale: frames load in DataLoader workers (``--workers``), the network runs on batches of crops
(``PoseEstimator.estimate_many``), masks are rendered only for ``--fields gt|noisy``, and under
``torchrun`` the frames are sharded by rank and the per-rank CSVs merged by rank 0.

Time (the CSV's ``time``, seconds per image): the image's share of the batched network time (a
batch's time split evenly over its crops), plus its votes and PnP, plus the detector's ``time``
for that image when detections are used; the same value for every estimate of the image.
The CSV's ``score`` is the vote's support: the mean inlier ratio of the keypoints PnP used.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Any, cast

import numpy as np

from .._checks import is_int
from . import metrics

__all__ = ["FIELD_SOURCES", "evaluate", "evaluate_item", "summarize"]

#: Where the fields come from: the network, ground truth, ground truth plus noise.
FIELD_SOURCES = ("model", "gt", "noisy")


def _score_pose(R, t, inst: Mapping[str, Any], points, diameter, symmetric, K) -> dict[str, Any]:
    e_add = float(metrics.add_s(R, t, inst["R"], inst["t"], points, symmetric=symmetric))
    e_proj = float(metrics.proj(R, t, inst["R"], inst["t"], K, points))
    return {
        "add_s": e_add < 0.1 * diameter,
        "proj": e_proj < 5.0,
        "add_s_mm": e_add,
        "proj_px": e_proj,
    }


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
    roi = item.get("bbox_visib", item.get("bbox"))
    try:
        pose = estimator.estimate(item["image"], item["K"], roi=roi)
    except ValueError as e:
        return {**rec, "add_s": False, "proj": False, "error": str(e)}
    scored = _score_pose(pose.R, pose.t, item, points, diameter, symmetric, item["K"])
    return {**rec, **scored, "R": pose.R.tolist(), "t": pose.t.tolist()}


def _support(pose) -> float:
    used = np.asarray(pose.used, bool)
    ratio = np.asarray(pose.inlier_ratio, dtype=np.float64)
    return float(ratio[used].mean()) if used.any() else 0.0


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
            inst = {k: it[k] for k in ("obj_id", "gt_id", "R", "t", "bbox") if k in it}
            if "bbox_visib" in it:
                inst["bbox_visib"] = it["bbox_visib"]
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
            "detections" (from ``detections``) or "none" (the whole image).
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
    if limit is not None and (
        not is_int(limit) or limit < 1
    ):
        raise ValueError(f"limit: expected None or an integer >= 1, got {limit!r}")
    if fields not in FIELD_SOURCES:
        raise ValueError(f"fields: expected one of {FIELD_SOURCES}, got {fields!r}")
    if boxes not in ("gt", "detections", "none"):
        raise ValueError(f"boxes: expected 'gt', 'detections' or 'none', got {boxes!r}")
    if fields == "model" and not estimators:
        raise ValueError("estimators: fields='model' needs one estimator (checkpoint) per object")
    if fields == "model" and boxes == "detections" and detections is None:
        raise ValueError("detections: boxes='detections' needs the detections (load_detections)")
    if not (0 <= int(rank) < int(world_size)):
        raise ValueError(f"rank: expected 0 <= rank < world_size={world_size}, got {rank}")
    if fields == "noisy" and not (noise_sigma >= 0 and 0 <= noise_outliers <= 1):
        raise ValueError(
            f"noise_sigma / noise_outliers: expected >= 0 and in [0, 1], got "
            f"{noise_sigma}, {noise_outliers}"
        )
    from tqdm import tqdm

    wanted = None if obj_ids is None else {int(o) for o in obj_ids}
    if wanted is None and fields == "model":
        wanted = {int(o) for o in estimators or {}}
    # select the instances (limit per object), grouped by frame in the dataset's order
    counts: dict[int, int] = defaultdict(int)
    groups: dict[tuple[int, int], list[int]] = {}
    for i in range(len(dataset)):
        s, im, g = dataset.key(i)
        obj = int(dataset._annotation(s, im, g)["obj_id"])
        if (wanted is not None and obj not in wanted) or (
            limit is not None and counts[obj] >= limit
        ):
            continue
        counts[obj] += 1
        groups.setdefault((s, im), []).append(i)
    shard = list(groups.items())[int(rank) :: int(world_size)]
    frames = _Frames(dataset, shard, need_image=fields == "model", need_masks=fields != "model")
    kp3d = dict(keypoints_3d or {})
    if fields != "model":
        from ..keypoints import pvnet_keypoints

        for obj in {dataset._annotation(*dataset.key(i))["obj_id"] for _, ix in shard for i in ix}:
            kp3d.setdefault(int(obj), pvnet_keypoints(dataset.model_points(obj), n_fps=8))
    vote_kw = dict(vote_kwargs or {})

    if num_workers > 0:
        from torch.utils.data import DataLoader

        loader: Iterable[list[dict]] = DataLoader(
            cast(Any, frames),  # a map-style dataset; torch's stubs want a Dataset subclass
            batch_size=max(1, batch_frames),
            num_workers=num_workers,
            collate_fn=_as_list,
            shuffle=False,
        )
    else:
        loader = (
            [frames[j] for j in range(b, min(b + batch_frames, len(frames)))]
            for b in range(0, len(frames), max(1, batch_frames))
        )

    records: list[dict[str, Any]] = []
    bar = tqdm(total=len(frames), disable=not progress or rank != 0, desc="eval", unit="image")
    for batch in loader:
        jobs: list[tuple[Any, ...]] = []  # (frame, obj_id, roi, inst or None, det)
        for fr in batch:
            if "error" in fr:
                for i in fr["indices"]:
                    s, im, g = dataset.key(i)
                    obj = int(dataset._annotation(s, im, g)["obj_id"])
                    records.append(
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
                continue
            fr["spent"] = 0.0
            fr["det_time"] = 0.0
            fr["results"] = []  # (obj_id, pose or error, inst hint or None, det score)
            if fields != "model" or boxes == "gt":
                for inst in fr["instances"]:
                    roi = inst.get("bbox_visib", inst.get("bbox"))
                    jobs.append((fr, inst["obj_id"], roi, inst, None))
            else:
                for obj in sorted({inst["obj_id"] for inst in fr["instances"]}):
                    if boxes == "none":
                        jobs.append((fr, obj, None, None, None))
                        continue
                    dets = (detections or {}).get((fr["scene_id"], fr["im_id"], obj), [])
                    for det in dets:
                        jobs.append((fr, obj, det["bbox"], None, det))
                        fr["det_time"] = max(fr["det_time"], det["time"])
        if fields == "model":
            by_obj: dict[int, list] = defaultdict(list)
            for job in jobs:
                by_obj[job[1]].append(job)
            for obj, group in by_obj.items():
                est = (estimators or {})[obj]
                if hasattr(est, "estimate_many"):
                    t0 = time.perf_counter()
                    poses = est.estimate_many(
                        [j[0]["image"] for j in group],
                        [j[0]["K"] for j in group],
                        [j[2] for j in group],
                    )
                    share = (time.perf_counter() - t0) / len(group)
                    for job, pose in zip(group, poses, strict=True):
                        job[0]["spent"] += share
                        job[0]["results"].append((obj, pose, job[3], job[4]))
                    continue
                for job in group:
                    t0 = time.perf_counter()
                    try:
                        pose = est.estimate(job[0]["image"], job[0]["K"], roi=job[2])
                    except ValueError as e:
                        pose = e
                    job[0]["spent"] += time.perf_counter() - t0
                    job[0]["results"].append((obj, pose, job[3], job[4]))
        else:
            for fr, obj, _, inst, _ in jobs:
                t0 = time.perf_counter()
                try:
                    pose = _gt_pose(
                        inst,
                        fr["K"],
                        kp3d[obj],
                        fields,
                        (noise_sigma, noise_outliers),
                        [seed, fr["scene_id"], fr["im_id"], inst["gt_id"]],
                        vote_kw,
                    )
                except ValueError as e:
                    pose = e
                fr["spent"] += time.perf_counter() - t0
                fr["results"].append((obj, pose, inst, None))
        for fr in batch:
            if "error" not in fr:
                records += _score_frame(fr, dataset, estimates)
        bar.update(len(batch))
    bar.close()
    return records


def _score_frame(fr: dict, dataset, estimates: list | None) -> list[dict[str, Any]]:
    """Match a frame's estimates to its instances and score them; CSV rows into ``estimates``."""
    frame_time = fr["spent"] + fr["det_time"]
    K = fr["K"]
    recs: list[dict[str, Any]] = []
    base = {"scene_id": int(fr["scene_id"]), "im_id": int(fr["im_id"])}
    by_obj: dict[int, list] = defaultdict(list)
    for obj, pose, inst, det in fr["results"]:
        by_obj[obj].append((pose, inst, det))
    insts_by_obj: dict[int, list] = defaultdict(list)
    for inst in fr["instances"]:
        insts_by_obj[int(inst["obj_id"])].append(inst)
    for obj in sorted(set(by_obj) | set(insts_by_obj)):
        pts, diam = dataset.model_points(obj), dataset.diameter(obj)
        sym = obj in metrics.LMO_SYMMETRIC_IDS
        good, errors = [], []
        for pose, inst, det in by_obj.get(obj, []):
            if isinstance(pose, Exception):
                errors.append(str(pose))
                continue
            score = _support(pose)
            row = {
                **base,
                "obj_id": obj,
                "score": score,
                "R": np.asarray(pose.R),
                "t": np.asarray(pose.t).reshape(3),
                "time": frame_time,
            }
            if det is not None:
                row["det_score"] = det["score"]
            if estimates is not None:
                estimates.append(row)
            good.append((score, row, inst))
        # greedy matching: best-supported estimate first, to the unmatched instance it fits best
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
            recs.append(
                {
                    **base,
                    "obj_id": obj,
                    "gt_id": int(match["gt_id"]),
                    **sc,
                    "score": score,
                    "R": row["R"].tolist(),
                    "t": row["t"].tolist(),
                    "time": frame_time,
                }
            )
        for inst in free:
            reason = errors.pop(0) if errors else "no detection for this object in this image"
            recs.append(
                {
                    **base,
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


def summarize(
    records: Sequence[Mapping[str, Any]],
    objects: Sequence[int] | None = None,
    settings: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``--json`` summary: per object ``add_s_accuracy``, ``proj_accuracy``, ``auc`` (ADD(-S)
    up to 100 mm, ``metrics.auc``), all in percent, and ``n``; their unweighted mean over the
    objects (``n``: the total); the run's ``settings``."""
    by_obj: dict[int, list] = defaultdict(list)
    for r in records:
        by_obj[int(r["obj_id"])].append(r)
    objs = sorted(by_obj) if objects is None else [int(o) for o in objects]
    out: dict[str, Any] = {}
    for o in objs:
        rs = by_obj.get(o, [])
        if not rs:
            out[str(o)] = {"add_s_accuracy": None, "proj_accuracy": None, "auc": None, "n": 0}
            continue
        err = [math.inf if r.get("add_s_mm") is None else float(r["add_s_mm"]) for r in rs]
        out[str(o)] = {
            "add_s_accuracy": 100.0 * float(np.mean([bool(r["add_s"]) for r in rs])),
            "proj_accuracy": 100.0 * float(np.mean([bool(r["proj"]) for r in rs])),
            "auc": 100.0 * metrics.auc(err, 100.0),
            "n": len(rs),
        }
    mean: dict[str, Any] = {"n": int(sum(v["n"] for v in out.values()))}
    for k in ("add_s_accuracy", "proj_accuracy", "auc"):
        vals = [v[k] for v in out.values() if v[k] is not None]
        mean[k] = float(np.mean(vals)) if vals else None
    return {"objects": out, "mean": mean, "settings": dict(settings or {})}
