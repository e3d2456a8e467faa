"""kdfvote.data.mesh: PLY files cut short or holding NaN, and non-finite vertices, are errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import require


def write_ply(path: Path, nan: bool = False, cut: int = 0) -> None:
    v = [[x, y, z] for x in (-20, 20) for y in (-20, 20) for z in (-20, 20)]
    if nan:
        v[3][1] = "nan"
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
    lines = [
        "ply",
        "format ascii 1.0",
        "element vertex 8",
        "property float x",
        "property float y",
        "property float z",
        "element face 6",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [f"{x} {y} {z}" for x, y, z in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines[: len(lines) - cut]) + "\n")


class TestMeshChecks:
    def test_meshes_cut_short_or_nan(self, tmp_path):
        require("trimesh")
        from kdfvote.data.mesh import Mesh, load_mesh

        write_ply(tmp_path / "cut.ply", cut=2)
        with pytest.raises(ValueError, match="declares 6 faces"):
            load_mesh(tmp_path / "cut.ply")
        write_ply(tmp_path / "nan.ply", nan=True)
        with pytest.raises(ValueError, match="finite"):
            load_mesh(tmp_path / "nan.ply")
        with pytest.raises(ValueError, match="vertices"):
            Mesh(np.array([[0, 0, np.inf]]), np.zeros((0, 3), int))
