"""The usage-error type library code raises for a bad command-line value, without importing the
command line: :mod:`kdfvote.cli` prints a :class:`UsageError` as one line and exits with status
2. (The argparse argument types live in :mod:`kdfvote.cli._args`.)"""

from __future__ import annotations

__all__ = ["UsageError"]


class UsageError(ValueError):
    """A bad command-line value: ``kdfvote`` prints it as one line and exits with status 2."""
