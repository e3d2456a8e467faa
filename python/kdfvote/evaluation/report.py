"""Per-object accuracy tables in the layout of the paper's Occlusion LINEMOD table.

Rows are objects (on LM-O: ape, can, cat, driller, duck, eggbox, glue, holepuncher) and then
"average", the unweighted mean over the object rows (as in the paper); columns are accuracies in
percent (ADD(-S) and 2D projection by default)::

    records = [{"obj_id": 1, "add_s": True, "proj": False}, ...]   # one per prediction
    rep = build_report(records)
    print(to_markdown(rep))
    write_report(rep, "results/lmo")   # results/lmo.md and results/lmo.json, written atomically
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import _check_int, is_int
from .._io import atomic_write

__all__ = ["LMO_OBJECTS", "build_report", "to_markdown", "write_report"]

#: LM-O object names by BOP object id, in the paper's row order.
LMO_OBJECTS: dict[int, str] = {
    1: "ape",
    5: "can",
    6: "cat",
    8: "driller",
    9: "duck",
    10: "eggbox",
    11: "glue",
    12: "holepuncher",
}

#: Column titles of the known metrics; any other metric key is its own title.
METRIC_TITLES: dict[str, str] = {
    "add_s": "ADD(-S)",
    "add": "ADD",
    "proj": "2D Projection",
    "cm_degree": "5cm 5°",
    "auc": "AUC",
}


def _flag(value: Any, where: str) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ValueError(f"{where} must be a bool (correct or not), got {value!r}")


def _key(rec: Mapping[str, Any], i: int, names: Mapping[int, str]) -> tuple[int | None, str]:
    obj_id = rec.get("obj_id")
    name = rec.get("name")
    if obj_id is None and name is None:
        raise ValueError(f"records[{i}] needs an 'obj_id' or a 'name'")
    if obj_id is not None:
        if not is_int(obj_id):
            raise ValueError(f"records[{i}]['obj_id'] must be an int, got {obj_id!r}")
        obj_id = int(obj_id)
        if name is None:
            name = names.get(obj_id, f"obj_{obj_id:06d}")
    else:
        by_name = {v: k for k, v in names.items()}
        obj_id = by_name.get(str(name))
    return obj_id, str(name)


def build_report(
    records: Iterable[Mapping[str, Any]],
    *,
    metrics: Sequence[str] = ("add_s", "proj"),
    objects: Sequence[int | str] | None = None,
    names: Mapping[int, str] | None = None,
    title: str | None = None,
) -> dict[str, Any]:
    """Aggregate per-prediction correctness into per-object accuracies and their mean.

    Args:
        records: one mapping per prediction with ``"obj_id"`` (int) and/or ``"name"`` and a bool
            per metric, e.g. ``{"obj_id": 10, "add_s": True, "proj": False}``. A record without
            a metric's key does not count for that metric.
        metrics: the bool keys to report, in column order.
        objects: the rows (ids or names) in order; rows without records get ``None``.
            Default: every object seen, by id (the LM-O ids give the paper's order).
        names: object names by id (default: :data:`LMO_OBJECTS`).
        title: optional caption stored in the report.

    Returns:
        A JSON-ready dict: ``{"title", "metrics", "columns", "rows", "average"}``; each row is
        ``{"obj_id", "name", "n", <metric>: percent or None, "<metric>_correct": count}`` and
        ``"average"`` holds each metric's mean over the rows that have it (percent) and the
        total ``n``.

    Raises:
        ValueError: a record without an object, a metric value that is not a bool, no metrics.
    """
    names = dict(LMO_OBJECTS if names is None else names)
    metrics = list(metrics)
    if not metrics or not all(isinstance(m, str) for m in metrics):
        raise ValueError(f"metrics must be a non-empty sequence of record keys, got {metrics!r}")
    groups: dict[tuple[int | None, str], dict[str, Any]] = {}
    for i, rec in enumerate(records):
        if not isinstance(rec, Mapping):
            raise ValueError(f"records[{i}] must be a mapping, got {type(rec).__name__}")
        key = _key(rec, i, names)
        g = groups.setdefault(key, {"n": 0, **{m: [0, 0] for m in metrics}})
        g["n"] += 1
        for m in metrics:
            if m in rec:
                g[m][0] += _flag(rec[m], f"records[{i}][{m!r}]")
                g[m][1] += 1

    if objects is None:
        keys = sorted(groups, key=lambda k: (k[0] is None, k[0] if k[0] is not None else 0, k[1]))
    else:
        keys = []
        for o in objects:
            if isinstance(o, str):
                match = [k for k in groups if k[1] == o]
                by_name = {v: k for k, v in names.items()}
                keys.append(match[0] if match else (by_name.get(o), o))
            else:
                oid = _check_int("objects[]", o, 0)
                match = [k for k in groups if k[0] == oid]
                keys.append(match[0] if match else (oid, names.get(oid, f"obj_{oid:06d}")))

    rows = []
    for obj_id, name in keys:
        g = groups.get((obj_id, name), {"n": 0, **{m: [0, 0] for m in metrics}})
        row: dict[str, Any] = {"obj_id": obj_id, "name": name, "n": int(g["n"])}
        for m in metrics:
            correct, count = g[m]
            row[m] = 100.0 * correct / count if count else None
            row[f"{m}_correct"] = int(correct)
            row[f"{m}_n"] = int(count)
        rows.append(row)

    average: dict[str, Any] = {"name": "average", "n": int(sum(r["n"] for r in rows))}
    for m in metrics:
        vals = [r[m] for r in rows if r[m] is not None]
        average[m] = float(np.mean(vals)) if vals else None
    return {
        "title": title,
        "metrics": metrics,
        "columns": {m: METRIC_TITLES.get(m, m) for m in metrics},
        "rows": rows,
        "average": average,
    }


def _fmt(v: float | None, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{digits}f}"


def to_markdown(report: Mapping[str, Any], *, digits: int = 1) -> str:
    """The report as a Markdown table: objects, then "average"; accuracies in percent.

    Args:
        report: a dict from :func:`build_report` (or its JSON loaded back).
        digits: decimals shown.

    Returns:
        The table (with the title as a caption line above it when set), ending in a newline.
    """
    try:
        metrics = list(report["metrics"])
        columns = report["columns"]
        rows = report["rows"]
        average = report["average"]
    except (KeyError, TypeError) as exc:
        raise ValueError("report must be a dict from build_report()") from exc
    head = ["object"] + [columns.get(m, m) for m in metrics]
    lines = []
    if report.get("title"):
        lines += [f"{report['title']}", ""]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|:--|" + "--:|" * len(metrics))
    for r in [*rows, {**average, "name": "average"}]:
        cells = [str(r["name"])] + [_fmt(r[m], digits) for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(report: Mapping[str, Any], path_stem: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``<path_stem>.md`` and ``<path_stem>.json`` atomically (temp file + ``os.replace``).

    Args:
        report: a dict from :func:`build_report`.
        path_stem: the output path without suffix; its folder is created if missing.

    Returns:
        (markdown path, JSON path).
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    md_path = stem.with_name(stem.name + ".md")
    json_path = stem.with_name(stem.name + ".json")
    md = to_markdown(report)
    js = json.dumps(report, indent=2, allow_nan=False) + "\n"
    atomic_write(md_path, md)
    atomic_write(json_path, js)
    return md_path, json_path
