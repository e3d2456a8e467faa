"""Optional extras: which ``pip install 'kdfvote[...]'`` brings a missing module.

A command that needs a missing extra fails with one line naming it, e.g.
``kdfvote: error: 'kdfvote train' needs torch: pip install 'kdfvote[torch]'`` (exit status 1),
whether the command declares the extra up front (its module's ``EXTRAS``) or an import deep in the
library finds the module missing (:func:`missing_extra` maps the ``ModuleNotFoundError``).
"""

from __future__ import annotations

import importlib.util

__all__ = ["EXTRAS", "MissingExtra", "check", "missing_extra", "network_extras"]

#: extra -> the top-level modules it installs (pyproject's [project.optional-dependencies]).
EXTRAS: dict[str, tuple[str, ...]] = {
    "torch": ("torch", "torchvision"),
    # before geometry: a module in both is named by geometry's (the larger) in messages
    "onnx": ("onnxruntime", "cv2", "tqdm", "trimesh"),
    "geometry": ("cv2", "scipy", "trimesh", "tqdm", "PIL"),
    "export": ("onnx",),
}

# module -> what to call it in the message (the import name means little to a user for some)
_NAMES = {"cv2": "OpenCV (cv2)", "PIL": "Pillow (PIL)"}

_EXTRA_OF = {module: extra for extra, modules in EXTRAS.items() for module in modules}


class MissingExtra(Exception):
    """A command needs a module of an optional extra that is not installed."""

    def __init__(self, command: str, module: str, extra: str) -> None:
        name = _NAMES.get(module, module)
        super().__init__(f"'kdfvote {command}' needs {name}: pip install 'kdfvote[{extra}]'")
        self.command, self.module, self.extra = command, module, extra


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken install, or a finder that refuses it
        return False


def check(command: str, extras: tuple[str, ...]) -> None:
    """Raise :class:`MissingExtra` for the first module of ``extras`` that is not installed
    (nothing is imported: ``find_spec`` only looks)."""
    for extra in extras:
        for module in EXTRAS[extra]:
            if not _installed(module):
                raise MissingExtra(command, module, extra)


def network_extras() -> tuple[str, ...]:
    """The extras a command that runs a shipped or ONNX network needs: ``("torch",)`` where
    torch is installed (its models run there), else ``("onnx",)`` (onnxruntime, no torch)."""
    return ("torch",) if _installed("torch") else ("onnx",)


def missing_extra(command: str, error: ModuleNotFoundError) -> MissingExtra | None:
    """The :class:`MissingExtra` behind ``error``, or None if its module is in no extra."""
    top = (error.name or "").partition(".")[0]
    extra = _EXTRA_OF.get(top)
    return None if extra is None else MissingExtra(command, top, extra)
