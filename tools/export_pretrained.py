"""Maintainers: write the torch-free form of each shipped model, ``pretrained/<name>.onnx``.

    python tools/export_pretrained.py            # every model of kdfvote.weights.PRETRAINED
    python tools/export_pretrained.py swab       # one

Each ``<name>.pt`` is exported with :func:`kdfvote.export.export_onnx` (the metadata, the tuned
vote settings, the weights stored losslessly as int8 / float16 as in the ``.pt``), then checked:
the fields of both on random images agree to 1e-4 in t, and the ONNX file stores no more than
the ``.pt`` does plus 10 %. ``tests/test_pretrained.py`` checks the poses (keypoints within
0.1 px of the torch path) on held-out scenes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def export_one(name: str) -> Path:
    from kdfvote.export import OnnxKDFNet, export_onnx
    from kdfvote.model import load_model
    from kdfvote.weights import pretrained_path

    pt = Path(pretrained_path(name))
    out = export_onnx(pt, pt.with_suffix(".onnx"))
    torch_net, onnx_net = load_model(pt), OnnxKDFNet(out)
    size = tuple((torch_net.checkpoint_meta.get("input_size") or [256, 256])[:2])
    images = np.random.default_rng(0).integers(0, 256, size=(2, *size, 3), dtype=np.uint8)
    a, b = torch_net.predict_fields(images, bf16=False), onnx_net.predict_fields(images)
    err = float(np.abs(np.asarray(a.mask) - b.mask).max())
    if a.t is not None:
        err = max(err, float(np.abs(np.asarray(a.t) - b.t).max()))
    if err > 1e-4:
        raise SystemExit(f"{name}: the ONNX fields differ from torch's by {err:.2e}")
    ratio = out.stat().st_size / pt.stat().st_size
    if ratio > 1.1:
        raise SystemExit(f"{name}: {out.name} is {ratio:.2f}x the .pt (weights not compacted?)")
    print(
        f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, {ratio:.2f}x the .pt); "
        f"fields within {err:.1e}"
    )
    return out


def main(argv: list[str] | None = None) -> int:
    from kdfvote.weights import PRETRAINED

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help=f"models (default: all of {sorted(PRETRAINED)})")
    args = ap.parse_args(argv)
    for name in args.names or sorted(PRETRAINED):
        export_one(name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
