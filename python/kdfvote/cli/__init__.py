"""The ``kdfvote`` command: ``kdfvote demo | bench | train | toy | toy-table | eval | predict |
export``, also ``python -m kdfvote``.

One module per command (``kdfvote.cli.demo``, ``kdfvote.cli.train``, ...), loaded only when its
command runs; :mod:`kdfvote.cli.main` wires them up. This package is the only place in kdfvote that
imports argparse: the library modules take plain arguments (``progress: bool``, paths, configs)
and log through ``logging.getLogger("kdfvote")``.
"""

from __future__ import annotations

from .._usage import UsageError
from ._args import positive_int
from .main import build_parser, main

__all__ = ["UsageError", "build_parser", "main", "positive_int"]
