"""Atomic file writes: a temporary file in the target's folder, then ``os.replace``.

A reader never sees a half-written file, and a failed write leaves the old file (or none).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO


@contextmanager
def atomic_open(path: str | os.PathLike, *, mode: int = 0o644) -> Iterator[BinaryIO]:
    """The streaming form: a binary file to write ``path`` through (e.g. ``torch.save(obj, f)``).
    It replaces ``path`` (fsynced, permissions ``mode``) only when the block ends without an
    exception; otherwise the temporary file is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike, data: bytes | str, *, mode: int = 0o644) -> Path:
    """Write ``data`` (bytes, or str as UTF-8) to ``path``; its folder is created. Returns it."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_open(path, mode=mode) as f:
        f.write(raw)
    return Path(path)
