"""``kdfvote toy-table``: the paper's Table I, distance vs direction voting on the swab set
(:mod:`kdfvote.evaluation.toy_table` measures; this prints the table beside the paper's)."""

from __future__ import annotations

import argparse

from . import _extras
from ._args import add_no_progress

EXTRAS = ("geometry",)  # the toy renders and the metrics; --fields trained loads torch too


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..evaluation.toy_table import ToySettings

    d = ToySettings()
    p.add_argument(
        "--fields",
        choices=("noisy", "trained"),
        default="noisy",
        help="noisy analytic fields (no network) or two trained checkpoints",
    )
    p.add_argument(
        "--distance", dest="distance_ckpt", help="distance checkpoint or shipped name (trained)"
    )
    p.add_argument(
        "--direction", dest="direction_ckpt", help="direction checkpoint or shipped name (trained)"
    )
    p.add_argument("--n", type=int, default=d.n, help=f"validation scenes (default {d.n})")
    p.add_argument("--seed", type=int, default=None, help="scenes' seed (default: val split)")
    p.add_argument("--sigma", type=float, default=d.sigma, help="noisy: px of displacement")
    p.add_argument(
        "--sigma-rel",
        type=float,
        default=d.sigma_rel,
        help="noisy: displacement as a fraction of the distance",
    )
    p.add_argument("--outliers", type=float, default=d.outliers, help="noisy: garbage pixels")
    p.add_argument("--cos-threshold", type=float, default=d.cos_threshold)
    p.add_argument("--tight-cos-threshold", type=float, default=d.tight_cos_threshold)
    p.add_argument(
        "--max-distance",
        type=float,
        default=None,
        help="distance vote's limit (default: none for noisy, the checkpoint's)",
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="distance vote's inlier px (default: 0.4 for noisy, the network's tuned one)",
    )
    p.add_argument("--no-refine", dest="refine", action="store_false")
    p.add_argument(
        "--unweighted",
        dest="weighted",
        action="store_false",
        help="axis pose without the votes' covariances",
    )
    p.add_argument(
        "--no-onto-axis",
        dest="onto_axis",
        action="store_false",
        help="pose from the voted keypoints, without moving them onto the mask's axis",
    )
    p.add_argument("--json", dest="json_out", help="write the result as JSON here")
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    """Measure, print the table beside the paper's, write ``--json``."""
    if args.fields == "trained":
        _extras.check("toy-table --fields trained", ("torch",))
    from .._io import atomic_write
    from ..evaluation.toy_table import ToySettings, dumps, format_table, toy_table

    settings = ToySettings(
        fields=args.fields,
        n=args.n,
        seed=args.seed,
        sigma=args.sigma,
        sigma_rel=args.sigma_rel,
        outliers=args.outliers,
        cos_threshold=args.cos_threshold,
        tight_cos_threshold=args.tight_cos_threshold,
        threshold=args.threshold,
        max_distance=args.max_distance,
        refine=args.refine,
        weighted=args.weighted,
        onto_axis=args.onto_axis,
        distance_ckpt=args.distance_ckpt,
        direction_ckpt=args.direction_ckpt,
    )
    result = toy_table(settings, progress=args.progress)
    print(format_table(result))
    if args.json_out:
        atomic_write(args.json_out, dumps(result))
        print(f"wrote {args.json_out}")
    return 0
