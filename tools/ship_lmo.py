"""Maintainers: turn an LM-O training checkpoint (one network, eight objects, trained on renders
of their meshes only) into the shipped ``pretrained/lmo.pt`` and ``lmo.onnx``.

    python tools/ship_lmo.py runs/lmo/checkpoint.pt --log runs/lmo/metrics.jsonl

1. writes the weights (:func:`kdfvote.weights.save_weights`, float16; the network has no tensor
   large enough for int8) with the training facts in ``meta["trained"]`` (steps, images, wall time
   from the log, the data: meshes, photographs, pose ranges);
2. exports the same numbers to ONNX (``tools/export_pretrained.py``), checked against torch.

No LM-O frame is read here: the vote keeps the limit the network was trained with. The shipped
model is measured on the frames by ``kdfvote eval --pretrained lmo`` (docs/evaluation.md).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def training_facts(meta: dict, log: Path | None) -> dict:
    rows = []
    if log is not None and log.is_file():
        rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    config = meta.get("config") or {}
    images = config.get("batch_size", 0) * int(meta.get("step") or 0)
    return {
        "steps": int(meta.get("step") or 0),
        "images": images,
        "wall_h": round(
            sum(
                r.get("window", 0) * config.get("batch_size", 0) / r["images_per_s"]
                for r in rows
                if r.get("images_per_s")
            )
            / 3600,
            2,
        ),  # fmt: skip
        "data": "renders of the eight LM-O meshes (models/) over 160 real photographs "
        "(shared/data/backgrounds), poses from stated ranges; no LM-O or LINEMOD frame",
        "distance_mm": config.get("distance"),
        "input_size": config.get("input_size"),
        "machine": f"{platform.machine()}, 2 CPU cores, float32",
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--log", type=Path, default=None)
    p.add_argument("--out", type=Path, default=ROOT / "python/kdfvote/pretrained/lmo.pt")
    args = p.parse_args(argv)
    from kdfvote.model import load_model
    from kdfvote.weights import save_weights

    model = load_model(args.checkpoint)
    meta = dict(model.checkpoint_meta)
    meta["object"] = dict(meta["object"], name="lmo")
    meta["trained"] = training_facts(meta, args.log)
    save_weights(args.out, model, meta, int8=False)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")
    json.dump(meta["trained"], sys.stdout, indent=1)
    sys.stdout.write("\n")
    sys.path.insert(0, str(ROOT / "tools"))
    from export_pretrained import export_one

    print("wrote", export_one("lmo"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
