"""Maintainers: write the torch-free form of each shipped model, ``pretrained/<name>.onnx``.

    python tools/export_pretrained.py            # every model of kdfvote.weights.PRETRAINED
    python tools/export_pretrained.py swab       # one

Each ``<name>.pt`` is exported with :func:`kdfvote.export.export_onnx` (the metadata, the tuned
vote settings, the weights stored losslessly as int8 / float16 as in the ``.pt``), then checked:
the fields of both on random images agree to 1e-4 in t, and the ONNX file stores no more than
the ``.pt`` does plus 10 %. Then the ``.pt`` is slimmed (:func:`kdfvote.weights.slim_weights`):
it keeps the metadata and the few tensors the ONNX file does not hold under their names, and
reads the rest from the ``.onnx`` beside it, checked bit for bit, so each model's numbers ship
once. Run it after ``tools/ship_*.py`` writes a new ``.pt``. ``tests/test_pretrained.py``
checks the poses (keypoints within 0.1 px of the torch path) on held-out scenes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def export_one(name: str, pt: Path | None = None) -> Path:
    """Export ``pt`` (default: the package's ``<name>.pt``) to the ``.onnx`` beside it, check
    it, and slim ``pt``."""
    from kdfvote.export import OnnxKDFNet, export_onnx
    from kdfvote.model import load_model
    from kdfvote.weights import pretrained_path, slim_weights

    pt = Path(pretrained_path(name)) if pt is None else Path(pt)
    out = export_onnx(pt, pt.with_suffix(".onnx"))
    torch_net, onnx_net = load_model(pt), OnnxKDFNet(out)
    size = tuple((torch_net.checkpoint_meta.get("input_size") or [256, 256])[:2])
    images = np.random.default_rng(0).integers(0, 256, size=(2, *size, 3), dtype=np.uint8)
    err = 0.0
    # a network of several objects: each object's fields and class mask
    for obj_id in torch_net.obj_ids if torch_net.num_objects > 1 else [None]:
        kw = {} if obj_id is None else {"obj_id": obj_id}
        a = torch_net.predict_fields(images, bf16=False, **kw)
        b = onnx_net.predict_fields(images, **kw)
        err = max(err, float(np.abs(np.asarray(a.mask) - b.mask).max()))
        if a.t is not None:
            err = max(err, float(np.abs(np.asarray(a.t) - b.t).max()))
    if err > 1e-4:
        raise SystemExit(f"{name}: the ONNX fields differ from torch's by {err:.2e}")
    full = pt.stat().st_size if not _is_slim(pt) else out.stat().st_size
    ratio = out.stat().st_size / full
    if ratio > 1.1:
        raise SystemExit(f"{name}: {out.name} is {ratio:.2f}x the .pt (weights not compacted?)")
    slim_weights(pt, out)  # the numbers once: the .pt reads its large tensors from the .onnx
    if load_model(pt).state_dict().keys() != torch_net.state_dict().keys():
        raise SystemExit(f"{name}: the slim {pt.name} does not load as before")
    print(
        f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, {ratio:.2f}x the .pt); "
        f"fields within {err:.1e}"
    )
    return out


def _is_slim(pt: Path) -> bool:
    import torch

    return bool(torch.load(pt, map_location="cpu", weights_only=True).get("onnx_tensors"))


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
