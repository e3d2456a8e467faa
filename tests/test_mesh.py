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


class TestFaceIndices:
    """Face indices are integers: floats with a fractional part were truncated (1.7 -> 1)."""

    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])

    @pytest.mark.parametrize(
        "faces",
        [
            np.array([[0, 1, 2.7]]),
            np.array([[0, 1, np.nan]]),
            np.array([[0, 1, np.inf]]),
            [[0.5, 1, 2]],
        ],
    )
    def test_fractional_or_non_finite_floats(self, faces):
        from kdfvote.data.mesh import Mesh

        with pytest.raises(TypeError, match="faces: expected integer vertex indices"):
            Mesh(self.V, faces)

    @pytest.mark.parametrize(
        "faces",
        [
            np.array([[True, False, True]]),
            np.array([[0, 1, 2]]) + 0j,
            np.array([[0, 1, None]], object),
            np.array([[0, 1, 2]], object),
            np.array([["0", "1", "2"]]),
        ],
    )
    def test_bool_complex_object_and_strings(self, faces):
        from kdfvote.data.mesh import Mesh

        with pytest.raises(TypeError, match="faces: expected \\(F, 3\\) integer indices"):
            Mesh(self.V, faces)

    @pytest.mark.parametrize(
        "faces",
        [
            [[0, 1, 2], [0, 2, 3]],
            np.array([[0, 1, 2], [0, 2, 3]], np.uint16),
            np.array([[0, 1, 2.0], [0, 2, 3]]),
        ],
    )
    def test_integers_and_whole_floats(self, faces):
        from kdfvote.data.mesh import Mesh

        m = Mesh(self.V, faces)  # whole-number floats (some readers give those) are exact
        assert m.faces.dtype == np.int64
        np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3]])

    def test_complex_or_object_vertices_and_colors(self):
        from kdfvote.data.mesh import Mesh

        faces = [[0, 1, 2]]
        with pytest.raises(TypeError, match="vertices: expected \\(V, 3\\) real numbers"):
            Mesh(self.V + 1j, faces)  # the imaginary part was dropped
        with pytest.raises(TypeError, match="vertices"):
            Mesh(np.array([[0, 0, None]] * 4, object), faces)
        with pytest.raises(TypeError, match="colors"):
            Mesh(self.V, faces, np.zeros((4, 3)) + 0j)
