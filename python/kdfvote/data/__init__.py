"""Data: a headless CPU renderer, the swab-stick toy set, BOP and TOD readers, synthetic
training data for BOP objects, and augmentation.

The functions ``render`` and ``augment`` share their submodule's name, so import them from it
(``from kdfvote.data.render import render``). Submodules import their heavier dependencies
(OpenCV, trimesh) only when used:

- :mod:`kdfvote.data.render` -- ``render``, ``render_batch``, ``RenderResult`` (Rust z-buffer)
- :mod:`kdfvote.data.mesh` -- ``load_mesh``, ``Mesh``
- :mod:`kdfvote.data.toy` -- ``SwabDataset``, ``swab_mesh``
- :mod:`kdfvote.data.bop` -- ``BOPDataset``
- :mod:`kdfvote.data.tod` -- ``TODDataset``, ``parse_pbtxt``
- :mod:`kdfvote.data.synth` -- ``SynthDataset``
- :mod:`kdfvote.data.augment` -- ``crop_around``, ``photometric``, ``augment``
- :mod:`kdfvote.data.scenes` -- ``exact_field``, ``corrupt``, ``disc``, ``stick``, ``blob``,
  ``synthetic_scene`` (synthetic fields and masks, NumPy only)
"""

from __future__ import annotations

import importlib
from typing import Any

_SUBMODULES = ("render", "mesh", "toy", "bop", "tod", "synth", "augment", "scenes")

_EXPORTS = {
    "render_batch": "render",
    "RenderResult": "render",
    "Mesh": "mesh",
    "load_mesh": "mesh",
    "SwabDataset": "toy",
    "swab_mesh": "toy",
    "BOPDataset": "bop",
    "TODDataset": "tod",
    "parse_pbtxt": "tod",
    "SynthDataset": "synth",
    "crop_around": "augment",
    "photometric": "augment",
    "synthetic_scene": "scenes",
}

__all__ = sorted(set(_SUBMODULES) | set(_EXPORTS))


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'kdfvote.data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
