"""``kdfvote export``: a checkpoint to ONNX (``--onnx``) or to a compact float16 / int8 weights
file (``--weights-only``), by :mod:`kdfvote.export`. Both take seconds: no progress bar."""

from __future__ import annotations

import argparse

from . import _extras
from ._args import add_no_progress

EXTRAS = ("torch",)  # the checkpoint's network; --onnx needs the export extra too


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="a kdfvote checkpoint (.pt)")
    p.add_argument("--onnx", default=None, help="write an ONNX model (dynamic batch and size)")
    p.add_argument(
        "--weights-only",
        default=None,
        help="write a compact float16 weights file without optimizer states",
    )
    p.add_argument(
        "--int8",
        action="store_true",
        help="with --weights-only: large tensors as per-channel int8 (smaller)",
    )
    p.add_argument("--opset", type=int, default=17)
    # accepted as by every long command (scripts pass it to all); export has no bar to hide
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    from ..export import export_onnx, export_weights

    if not args.onnx and not args.weights_only:
        raise SystemExit("kdfvote export: give --onnx OUT.onnx and/or --weights-only OUT.pt")
    if args.onnx:
        _extras.check("export --onnx", ("export", "onnx"))
    if args.onnx:
        path = export_onnx(args.checkpoint, args.onnx, opset=args.opset)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    if args.weights_only:
        path = export_weights(args.checkpoint, args.weights_only, int8=args.int8)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0
