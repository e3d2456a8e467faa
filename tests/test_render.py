"""kdfvote.data.render / mesh: the Rust z-buffer rasterizer against analytic geometry."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from kdfvote.data.mesh import Mesh, load_mesh
from kdfvote.data.render import RenderResult, project_points, render, render_batch

from conftest import REPO, require, require_data

K = np.array([[500.0, 0.0, 159.5], [0.0, 500.0, 119.5], [0.0, 0.0, 1.0]])
W, H = 320, 240
EYE = np.eye(3)


def cube(a: float = 1.0, colors: bool = False) -> Mesh:
    """Axis-aligned cube [-a, a]^3, 12 triangles (mixed winding on purpose)."""
    v = np.array([[x, y, z] for x in (-a, a) for y in (-a, a) for z in (-a, a)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = []
    for i, (p, q, r, s) in enumerate(quads):
        f += [(p, q, r), (p, r, s)] if i % 2 else [(p, r, q), (p, s, r)]
    c = (v / (2 * a) + 0.5).astype(np.float32) if colors else None
    return Mesh(v, np.array(f), c)


def square(s: float) -> Mesh:
    v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], float)
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]))


def rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


class TestDepth:
    def test_fronto_parallel_plane(self):
        r = render(square(20.0), (EYE, [0, 0, 400.0]), K, W, H)
        assert isinstance(r, RenderResult)
        assert r.rgb.shape == (H, W, 3) and r.rgb.dtype == np.uint8
        assert r.depth.dtype == np.float32 and r.instance.dtype == np.int32
        m = r.mask(0)
        np.testing.assert_allclose(r.depth[m], 400.0, rtol=1e-6)
        assert np.all(r.depth[~m] == 0) and np.all(r.instance[~m] == 0)
        # x in [159.5 - 25, 159.5 + 25] -> columns 135..184
        cols = np.flatnonzero(m.any(0))
        rows = np.flatnonzero(m.any(1))
        assert (cols[0], cols[-1], rows[0], rows[-1]) == (135, 184, 95, 144)

    @pytest.mark.parametrize("deg", [20.0, 55.0])
    def test_slanted_plane_is_perspective_correct(self, deg):
        R = rot([1, 1, 0], deg)
        t = np.array([3.0, -2.0, 300.0])
        r = render(square(40.0), (R, t), K, W, H)
        ys, xs = np.nonzero(r.mask(0))
        assert len(xs) > 1000
        rays = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], 1)
        n = R[:, 2]  # plane normal in the camera frame, through t
        z = (n @ t) / (rays @ n)
        np.testing.assert_allclose(r.depth[ys, xs], z, rtol=2e-6)

    def test_cube_front_face(self):
        r = render(cube(10.0), (EYE, [0, 0, 200.0]), K, W, H)
        m = r.mask(0)
        np.testing.assert_allclose(r.depth[m], 190.0, rtol=1e-6)
        # rotated 45 deg about y: the nearest edge is at 200 - 10 sqrt(2) on the centre column
        r = render(cube(10.0), (rot([0, 1, 0], 45), [0, 0, 200.0]), K, 320, 240)
        # pixel column 159 is 0.5 px left of the edge: ray x = -0.001 z meets z = z_edge - x
        z_edge = 200 - 10 * np.sqrt(2)
        assert r.depth[119, 159] == pytest.approx(z_edge / (1 - 0.001), rel=1e-6)
        assert r.depth[119, 160] == pytest.approx(z_edge / (1 - 0.001), rel=1e-6)


class TestOcclusion:
    def test_nearer_mesh_wins_whatever_the_order(self):
        a, b = cube(10.0), square(30.0)
        near, far = (EYE, [0, 0, 150.0]), (EYE, [0, 0, 300.0])
        r1 = render([a, b], [near, far], K, W, H)
        r2 = render([b, a], [far, near], K, W, H)
        assert r1.instance[119, 159] == 1 and r2.instance[119, 159] == 2
        np.testing.assert_array_equal(r1.depth, r2.depth)
        np.testing.assert_array_equal(r1.instance == 1, r2.instance == 2)
        # the square shows around the cube, at its own depth
        ring = r1.instance == 2
        assert ring.sum() > 0
        np.testing.assert_allclose(r1.depth[ring], 300.0, rtol=1e-6)
        np.testing.assert_allclose(r1.depth[r1.instance == 1], 140.0, rtol=1e-6)

    def test_interpenetrating_planes(self):
        # two planes crossing: each wins on its nearer half
        r = render(
            [square(30.0), square(30.0)],
            [(rot([0, 1, 0], 30), [0, 0, 300.0]), (rot([0, 1, 0], -30), [0, 0, 300.0])],
            K,
            W,
            H,
        )
        left, right = r.instance[119, 120], r.instance[119, 200]
        assert {left, right} == {1, 2}


class TestSilhouette:
    def test_bbox_matches_projected_vertices(self):
        rng = np.random.default_rng(0)
        mesh = cube(15.0)
        for _ in range(5):
            R = rot(rng.standard_normal(3), rng.uniform(0, 180))
            t = np.array([*rng.uniform(-20, 20, 2), rng.uniform(250, 400)])
            r = render(mesh, (R, t), K, W, H)
            p = project_points(mesh.vertices, K, R, t)
            ys, xs = np.nonzero(r.mask(0))
            got = np.array([xs.min(), ys.min(), xs.max(), ys.max()])
            want = np.concatenate([p.min(0), p.max(0)])
            # pixel centres are sampled: a sharp corner may miss the last row/column it pokes into
            assert np.all(np.abs(got - want) <= 1.5), (got, want)

    def test_lmo_model_bbox(self):
        require("trimesh")
        mesh = load_mesh(require_data("lmo", "models", "obj_000005.ply"))
        K2 = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
        R, t = rot([1, 2, 3], 70), np.array([20.0, -30.0, 900.0])
        r = render(mesh, (R, t), K2, 640, 480)
        p = project_points(mesh.vertices, K2, R, t)
        ys, xs = np.nonzero(r.mask(0))
        got = np.array([xs.min(), ys.min(), xs.max(), ys.max()])
        want = np.concatenate([p.min(0), p.max(0)])
        assert np.all(np.abs(got - want) <= 1.0), (got, want)
        assert r.rgb[r.mask(0)].mean() > 60  # shaded with the model's (pale) vertex colours


class TestShading:
    def test_colors_and_light(self):
        sq = square(20.0)
        head_on = render(sq, (EYE, [0, 0, 400.0]), K, W, H, colors=(1.0, 0.0, 0.0), ambient=0.2)
        px = head_on.rgb[119, 159]
        assert tuple(px) == (255, 0, 0)
        side = render(
            sq,
            (EYE, [0, 0, 400.0]),
            K,
            W,
            H,
            colors=(1.0, 0.0, 0.0),
            ambient=0.2,
            light=(1.0, 0.0, 0.0),
        )
        assert side.rgb[119, 159, 0] == round(0.2 * 255)
        grey = render(sq, (EYE, [0, 0, 400.0]), K, W, H, default_color=(0.5, 0.5, 0.5))
        assert set(grey.rgb[119, 159]) <= {127, 128}
        assert np.all(head_on.rgb[0, 0] == 0)

    def test_vertex_colors_interpolate(self):
        r = render(cube(10.0, colors=True), (EYE, [0, 0, 200.0]), K, W, H, ambient=1.0)
        row = r.rgb[119][r.mask(0)[119]].astype(int)
        assert row[0, 0] < 10 and row[-1, 0] > 245  # x: 0 -> 1 across the face
        assert np.all(np.diff(row[:, 0]) >= 0)

    def test_backface_culling_optional(self):
        sq = square(20.0)  # counter-clockwise about +z: faces away from the camera
        assert render(sq, (EYE, [0, 0, 400.0]), K, W, H).foreground.any()
        assert not render(sq, (EYE, [0, 0, 400.0]), K, W, H, cull_backfaces=True).foreground.any()
        flipped = (rot([1, 0, 0], 180), [0, 0, 400.0])
        assert render(sq, flipped, K, W, H, cull_backfaces=True).foreground.any()

    def test_highlight(self):
        """``specular`` adds a white Blinn-Phong lobe: brightest where the normal halves light and
        view (here the image centre, light from the camera), narrower for a larger exponent, and
        nothing at all where the light does not reach."""
        big, pose = square(400.0), (EYE, [0, 0, 400.0])
        matte = render(big, pose, K, W, H, colors=(0.5, 0.2, 0.2)).rgb.astype(int)
        assert np.array_equal(
            matte, render(big, pose, K, W, H, colors=(0.5, 0.2, 0.2), specular=0.0).rgb
        )
        soft, sharp = (
            render(big, pose, K, W, H, colors=(0.5, 0.2, 0.2), specular=0.4, shininess=n).rgb
            for n in (4.0, 2000.0)
        )
        lift = [x.astype(int) - matte for x in (soft, sharp)]
        for d in lift:  # white: the same on every channel, most at the centre
            assert abs(d[119, 159, 0] - round(0.4 * 255)) <= 1
            assert np.abs(d[..., 0] - d[..., 1]).max() <= 1  # rounding
            assert d[119, 159, 0] >= d[..., 0].max() - 1
        assert lift[0][119, 10, 0] > 40 and lift[1][119, 10, 0] == 0  # 150 px off the axis
        lit_from_behind = {"light": (0.0, 0.0, 1.0), "specular": 0.4, "ambient": 0.5}
        dark = render(big, (rot([1, 0, 0], 180), [0, 0, 400.0]), K, W, H, **lit_from_behind)
        assert dark.rgb.max() <= round(0.7 * 0.5 * 255)

    def test_near_plane_drops_triangles(self):
        r = render(square(20.0), (EYE, [0, 0, 5.0]), K, W, H, near=10.0)
        assert not r.foreground.any()
        r = render(square(20.0), (EYE, [0, 0, 5.0]), K, W, H, near=1.0)
        assert r.foreground.all()


class TestBatch:
    def test_batch_equals_single(self):
        rng = np.random.default_rng(1)
        meshes = [cube(10.0, colors=True), square(25.0), cube(5.0)]
        poses, ids, Ks = [], [], []
        for i in range(6):
            sel = [j for j in range(3) if rng.random() < 0.7] or [0]
            ids.append(sel)
            poses.append(
                [
                    (
                        rot(rng.standard_normal(3), rng.uniform(0, 180)),
                        [*rng.uniform(-30, 30, 2), rng.uniform(200, 400)],
                    )
                    for _ in sel
                ]
            )
            Ks.append(K * [[1 + 0.1 * i], [1], [1]])
        Ks = np.array(Ks)
        Ks[:, 2] = [0, 0, 1]
        batch = render_batch(meshes, poses, Ks, W, H, mesh_ids=ids)
        for i in range(6):
            single = render([meshes[j] for j in ids[i]], poses[i], Ks[i], W, H)
            np.testing.assert_array_equal(batch[i].rgb, single.rgb)
            np.testing.assert_array_equal(batch[i].depth, single.depth)
            np.testing.assert_array_equal(batch[i].instance, single.instance)

    def test_threads_do_not_change_the_result(self):
        mesh = cube(12.0, colors=True)
        poses = [[(rot([1, 2, 0.5], 10 * i), [0, 0, 250.0])] for i in range(4)]
        a = render_batch(mesh, poses, K, W, H, num_threads=1)
        b = render_batch(mesh, poses, K, W, H, num_threads=2)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x.rgb, y.rgb)
            np.testing.assert_array_equal(x.depth, y.depth)

    def test_empty_batch_and_pose_forms(self):
        assert render_batch(cube(), [], K, W, H) == []
        P = np.eye(4)
        P[:3, 3] = [0, 0, 100]
        a = render(cube(5.0), P, K, W, H)
        b = render(cube(5.0), (EYE, [0, 0, 100]), K, W, H)
        c = render([cube(5.0)], P[None], K, W, H)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.depth, c.depth)


class TestErrors:
    @pytest.mark.parametrize(
        "kwargs, match",
        [
            ({"width": 0}, "width"),
            ({"height": -1}, "height"),
            ({"K": np.eye(2)}, "K"),
            ({"K": np.diag([1.0, 1.0, 2.0])}, "K"),
            ({"ambient": 1.5}, "ambient"),
            ({"light": (0, 0, 0)}, "light"),
            ({"near": 0.0}, "near"),
            ({"specular": 1.5}, "specular"),
            ({"specular": -0.1}, "specular"),
            ({"shininess": 0.0}, "shininess"),
            ({"shininess": np.inf}, "shininess"),
            ({"poses": [(EYE, [0, 0, 1]), (EYE, [0, 0, 2])]}, "poses"),
            ({"poses": (EYE, [0, 0, np.nan])}, "poses"),
            ({"poses": np.zeros((3, 3))}, "poses"),
            ({"colors": [(1, 0)]}, "colors"),
        ],
    )
    def test_bad_arguments_name_themselves(self, kwargs, match):
        args = {"meshes": cube(), "poses": (EYE, [0, 0, 100.0]), "K": K, "width": W, "height": H}
        args.update(kwargs)
        with pytest.raises(ValueError, match=match):
            render(**args)

    def test_bad_meshes(self):
        with pytest.raises(ValueError, match="faces"):
            Mesh(np.zeros((3, 3)), np.array([[0, 1, 3]]))
        with pytest.raises(ValueError, match="vertices"):
            Mesh(np.zeros((3, 2)), np.array([[0, 1, 2]]))
        with pytest.raises(ValueError, match="colors"):
            Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((2, 3)))
        bad = (np.array([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]]), np.array([[0, 1, 2]]))
        with pytest.raises(ValueError, match="vertices"):
            Mesh(*bad)  # refused when the mesh is made (issue 11), before any render
        with pytest.raises(ValueError, match="vertices"):
            render(bad, (EYE, [0, 0, 100.0]), K, W, H)
        with pytest.raises(ValueError, match="mesh_ids"):
            render_batch(cube(), [[(EYE, [0, 0, 100.0])]], K, W, H, mesh_ids=[[1]])
        with pytest.raises(TypeError, match="meshes"):
            render([object()], [(EYE, [0, 0, 100.0])], K, W, H)

    @pytest.mark.parametrize(
        "scalars, match",
        [
            ({"width": True}, "width: expected an integer"),
            ({"height": 4.0}, "height: expected an integer"),
            ({"ambient": True}, "ambient: expected a real number"),
            ({"near": "1"}, "near: expected a real number"),
            ({"specular": True}, "specular: expected a real number"),
            ({"num_threads": True}, "num_threads: expected None or an integer"),
        ],
    )
    def test_the_binding_checks_its_scalars(self, scalars, match):
        """``_core.rasterize`` called directly (not through ``render``) refuses a bool or a
        float where it takes a count, as the vote's bindings do, instead of reading True as 1."""
        from kdfvote import _core

        m = cube()
        args = {"width": 8, "height": 8, "ambient": 0.3, "near": 1.0, "num_threads": None,
                "specular": None}  # fmt: skip
        args.update(scalars)
        with pytest.raises(TypeError, match=match):
            _core.rasterize(
                [m.vertices], [m.faces], [m.colors], np.zeros(1, np.int64),
                np.hstack([EYE, [[0], [0], [100.0]]])[None], np.full((1, 3), np.nan, np.float32),
                np.ones(1, np.int64), K[None], args["width"], args["height"],
                light=[0.0, 0.0, 1.0], ambient=args["ambient"], near=args["near"],
                cull_backfaces=False, default_color=[1.0, 1.0, 1.0],
                specular=args["specular"], num_threads=args["num_threads"],
            )  # fmt: skip

    def test_too_much_output_is_refused_before_allocating(self):
        poses = [[(EYE, [0, 0, 100.0])]] * 300
        with pytest.raises(ValueError, match="bytes of output"):
            render_batch(cube(), poses, K, 16384, 16384)
        with pytest.raises(ValueError, match="width"):
            render(cube(), (EYE, [0, 0, 100.0]), K, 16385, 10)


class TestLoadMesh:
    def test_ply_colors_and_obj(self, tmp_path):
        require("trimesh")
        ply = tmp_path / "tri.ply"
        ply.write_text(
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
            "0 0 0 255 0 0\n1 0 0 0 255 0\n0 1 0 0 0 255\n3 0 1 2\n"
        )
        m = load_mesh(ply)
        np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
        np.testing.assert_array_equal(m.faces, [[0, 1, 2]])
        np.testing.assert_allclose(m.colors, np.eye(3))
        obj = tmp_path / "tri.obj"
        obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
        m = load_mesh(obj)
        assert m.vertices.shape == (4, 3) and m.faces.shape == (2, 3) and m.colors is None

    def test_errors_name_the_file(self, tmp_path):
        require("trimesh")
        with pytest.raises(FileNotFoundError, match="nope.ply"):
            load_mesh(tmp_path / "nope.ply")
        bad = tmp_path / "bad.ply"
        bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\ngarbage\n")
        with pytest.raises(ValueError, match="bad.ply"):
            load_mesh(bad)


class TestCoverageOracle:
    """Pixel [i, j] is drawn exactly when (x=j, y=i) lies inside the projected triangle."""

    @pytest.mark.parametrize("seed", range(4))
    def test_random_triangles_match_point_in_triangle(self, seed):
        rng = np.random.default_rng(seed)
        yy, xx = np.mgrid[0:H, 0:W].astype(float)

        def edge(a, b):
            return (b[0] - a[0]) * (yy - a[1]) - (b[1] - a[1]) * (xx - a[0])

        for _ in range(10):
            v = np.column_stack([rng.uniform(-60, 60, (3, 2)), rng.uniform(250, 500, 3)])
            tri = Mesh(v, np.array([[0, 1, 2]]))
            r = render(tri, (EYE, np.zeros(3)), K, W, H)
            p = project_points(v, K, EYE, np.zeros(3))
            e = np.stack([edge(p[1], p[2]), edge(p[2], p[0]), edge(p[0], p[1])])
            area = (p[1, 0] - p[0, 0]) * (p[2, 1] - p[0, 1]) - (p[2, 0] - p[0, 0]) * (
                p[1, 1] - p[0, 1]
            )
            b = e / area
            inside = (b >= 0).all(0)
            clear = (np.abs(b) > 1e-6).all(0)  # away from the edges, where rounding decides
            np.testing.assert_array_equal(r.mask(0)[clear], inside[clear])
            # depth: 1 / z interpolates linearly in the image
            iz = (b * (1.0 / v[:, 2])[:, None, None]).sum(0)
            m = r.mask(0)
            np.testing.assert_allclose(r.depth[m], 1.0 / iz[m], rtol=1e-6)


def test_trimesh_and_tuple_inputs():
    trimesh = require("trimesh")
    box = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    a = render(box, (EYE, [0, 0, 200.0]), K, W, H)
    b = render((np.asarray(box.vertices), np.asarray(box.faces)), (EYE, [0, 0, 200.0]), K, W, H)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_allclose(a.depth[a.mask(0)], 190.0, rtol=1e-6)


# --------------------------------------------- limits and argument checks (from test_hardening.py)
def _run_python_limited(code: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "python"), RAYON_NUM_THREADS="2")
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


class TestLimits:
    def test_render_16384_squared_under_an_address_space_limit_raises(self):
        # the outputs alone take 11 B/px = 2.8 GiB: more than the limit leaves
        r = _run_python_limited("""
            import resource
            import numpy as np
            from kdfvote.data.render import render
            cube = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
            K = np.array([[100.0, 0, 8], [0, 100, 8], [0, 0, 1]])
            pose = (np.eye(3), np.array([0, 0, 100.0]))
            render(cube, pose, K, 16, 16)  # starts the thread pool before the limit
            used = int(open("/proc/self/statm").read().split()[0]) * resource.getpagesize()
            limit = used + (1 << 30)
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            try:
                render(cube, pose, K, 16384, 16384)
            except MemoryError as e:
                assert "width" in str(e), e
                print("MemoryError")
        """)
        assert r.returncode == 0, r.stderr[-2000:]
        assert "MemoryError" in r.stdout

    def test_render_size_bounds(self):
        tri = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
        K = np.array([[100.0, 0, 8], [0, 100, 8], [0, 0, 1]])
        with pytest.raises(ValueError, match="width"):
            render(tri, (np.eye(3), [0, 0, 100.0]), K, 16385, 16)

    @pytest.mark.parametrize("value", ["no", 1, None, np.array([True, False])])
    def test_render_cull_backfaces_must_be_a_bool(self, value):
        tri = (np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), np.array([[0, 1, 2]]))
        K = np.array([[100.0, 0, 8], [0, 100, 8], [0, 0, 1]])
        with pytest.raises(TypeError, match="cull_backfaces"):
            render(tri, (np.eye(3), [0, 0, 100.0]), K, 16, 16, cull_backfaces=value)
        with pytest.raises(ValueError, match="num_threads"):
            render(tri, (np.eye(3), [0, 0, 100.0]), K, 16, 16, num_threads=-1)
