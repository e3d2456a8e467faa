"""kdfvote._io: the one atomic writer, whole (atomic_write) and streaming (atomic_open)."""

from __future__ import annotations

import os

import pytest

from kdfvote._io import atomic_open, atomic_write


def test_streaming_write_replaces_only_on_success(tmp_path):
    path = tmp_path / "sub" / "ckpt.pt"
    with atomic_open(path) as f:
        f.write(b"first")
    assert path.read_bytes() == b"first"
    assert (path.stat().st_mode & 0o777) == 0o644
    with pytest.raises(RuntimeError, match="boom"), atomic_open(path) as f:
        f.write(b"half of the second")
        raise RuntimeError("boom")
    assert path.read_bytes() == b"first"  # the old file is untouched
    assert sorted(os.listdir(path.parent)) == ["ckpt.pt"]  # no temporary file left


def test_whole_write_text_and_bytes(tmp_path):
    p = atomic_write(tmp_path / "a.txt", "héllo\n")
    assert p.read_text(encoding="utf-8") == "héllo\n"
    atomic_write(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
