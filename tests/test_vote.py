"""kdfvote.vote: the public API, shapes, dtypes, validation and backends."""

from __future__ import annotations

import numpy as np
import pytest

import kdfvote
from kdfvote.data.scenes import corrupt, disc, exact_field
from kdfvote.voting import prepare_inputs

from conftest import require

H, W = 48, 64
KPS = np.array([[20.5, 10.25], [70.0, -15.0], [31.0, 30.0]])


@pytest.fixture
def scene():
    return exact_field(KPS, H, W), disc(H, W, (32, 24), 14)


class TestVoteSmoke:
    def test_result_fields(self, scene):
        kdf, mask = scene
        r = kdfvote.vote(kdf, mask)
        assert r.keypoints.shape == (3, 2) and r.keypoints.dtype == np.float64
        assert r.scores.shape == (3,) and r.scores.dtype == np.int64
        assert r.n_voters.shape == (3,) and r.n_voters.dtype == np.int64
        assert r.inlier_ratio.dtype == np.float64
        np.testing.assert_allclose(r.inlier_ratio, r.scores / r.n_voters)
        assert r.covariance is None
        np.testing.assert_allclose(r.keypoints, KPS, atol=0.01)

    def test_batched(self, scene):
        kdf, mask = scene
        kdf2 = np.stack([kdf, kdf[::-1].copy()])
        r = kdfvote.vote(kdf2, np.stack([mask, mask]))
        assert r.keypoints.shape == (2, 3, 2) and r.scores.shape == (2, 3)
        np.testing.assert_allclose(r.keypoints[0], KPS, atol=0.01)
        np.testing.assert_allclose(r.keypoints[1], KPS[::-1], atol=0.01)

    def test_refine_gives_covariance(self, scene):
        kdf, mask = scene
        noisy = corrupt(kdf, np.random.default_rng(0), outliers=0.0)
        r = kdfvote.vote(noisy, mask, refine=True)
        assert r.covariance.shape == (3, 2, 2)
        np.testing.assert_allclose(r.covariance, np.swapaxes(r.covariance, 1, 2))
        assert np.all(np.linalg.eigvalsh(r.covariance) > 0)

    def test_log_refinement(self, scene):
        """refine="log": exact on exact fields; on relative noise (D e^eps, a network regressing
        ln D) closer than the distance refinement, and it needs no inlier band."""
        kdf, mask = scene
        r = kdfvote.vote(kdf, mask, refine="log")
        np.testing.assert_allclose(r.keypoints, KPS, atol=1e-6)
        assert r.covariance.shape == (3, 2, 2)
        err = {"distance": [], "log": []}
        for seed in range(8):
            rng = np.random.default_rng(seed)
            noisy = (kdf * np.exp(rng.normal(0, 0.05, kdf.shape))).astype(np.float32)
            out = rng.random(mask.shape) < 0.1  # outlier pixels: any distance
            noisy[:, out] = rng.uniform(0, 80, (3, int(out.sum())))
            for mode in err:
                res = kdfvote.vote(noisy, mask, refine=mode, threshold=1.0, seed=seed)
                err[mode].append(np.linalg.norm(res.keypoints[[0, 2]] - KPS[[0, 2]], axis=1))
                cov = res.covariance[[0, 2]]
                assert np.all(np.linalg.eigvalsh(cov) > 0), mode
        assert np.mean(err["log"]) < 0.8 * np.mean(err["distance"]), err
        assert np.max(err["log"]) < 0.3, err

    def test_mask_dtypes_agree(self, scene):
        kdf, mask = scene
        ref = kdfvote.vote(kdf, mask).keypoints
        for m in (mask.astype(np.uint8), mask.astype(np.int32) * 7, mask.astype(np.float32)):
            np.testing.assert_array_equal(kdfvote.vote(kdf, m).keypoints, ref)

    def test_other_float_dtypes_and_layouts(self, scene):
        kdf, mask = scene
        ref = kdfvote.vote(kdf, mask).keypoints
        np.testing.assert_array_equal(kdfvote.vote(kdf.astype(np.float64), mask).keypoints, ref)
        fortran = np.asfortranarray(kdf)
        np.testing.assert_array_equal(kdfvote.vote(fortran, mask).keypoints, ref)

    def test_float32_input_is_not_copied(self, scene):
        kdf, mask = scene
        inp = prepare_inputs(kdf, mask)
        assert np.shares_memory(inp.kdf, kdf)
        assert np.shares_memory(inp.mask, mask)


class TestVoteTorch:
    def test_cpu_tensors_without_copy(self, scene):
        torch = require("torch")
        kdf, mask = scene
        tk, tm = torch.from_numpy(kdf), torch.from_numpy(mask)
        inp = prepare_inputs(tk, tm)
        assert inp.kdf.ctypes.data == tk.data_ptr()
        r = kdfvote.vote(tk, tm)
        np.testing.assert_array_equal(r.keypoints, kdfvote.vote(kdf, mask).keypoints)

    def test_torch_backend_matches_native(self, scene):
        torch = require("torch")
        kdf, mask = scene
        noisy = corrupt(kdf, np.random.default_rng(1))
        for refine in (False, True, "log"):
            a = kdfvote.vote(noisy, mask, refine=refine, n_voters=300, n_triplets=200)
            b = kdfvote.vote(
                torch.from_numpy(noisy),
                torch.from_numpy(mask),
                refine=refine,
                n_voters=300,
                n_triplets=200,
                backend="torch",
            )
            np.testing.assert_allclose(b.keypoints, a.keypoints, atol=1e-6)
            np.testing.assert_array_equal(b.scores, a.scores)
            np.testing.assert_array_equal(b.n_voters, a.n_voters)

    def test_requires_grad_tensor_is_accepted(self, scene):
        torch = require("torch")
        kdf, mask = scene
        t = torch.from_numpy(kdf).clone().requires_grad_(True)
        r = kdfvote.vote(t, torch.from_numpy(mask))
        np.testing.assert_allclose(r.keypoints, KPS, atol=0.01)


class TestVoteCardinality:
    def test_few_voters_give_nan_not_error(self):
        kdf = exact_field(np.array([[5.0, 5.0], [500.0, 500.0]]), 16, 16)
        mask = np.ones((16, 16), bool)
        r = kdfvote.vote(kdf, mask, max_distance=20.0)
        assert np.all(np.isfinite(r.keypoints[0]))
        assert np.all(np.isnan(r.keypoints[1]))
        assert r.scores[1] == 0 and r.n_voters[1] == 0 and r.inlier_ratio[1] == 0.0

    def test_max_distance_limits_voters(self):
        kdf = exact_field(np.array([[8.0, 8.0]]), 32, 32)
        mask = np.ones((32, 32), bool)
        r = kdfvote.vote(kdf, mask, max_distance=6.0)
        assert r.n_voters[0] == int((kdf[0] < 6.0).sum())
        np.testing.assert_allclose(r.keypoints[0], [8.0, 8.0], atol=0.01)

    def test_n_voters_subsamples(self, scene):
        kdf, mask = scene
        r = kdfvote.vote(kdf, mask, n_voters=100)
        assert np.all(r.n_voters == 100)
        r = kdfvote.vote(kdf, mask, n_voters=10**6)
        assert np.all(r.n_voters == mask.sum())

    def test_three_voter_minimum(self):
        kdf = exact_field(np.array([[3.0, 4.0]]), 8, 8)
        mask = np.zeros((8, 8), bool)
        mask[0, 0] = mask[0, 7] = mask[7, 0] = True
        r = kdfvote.vote(kdf, mask)
        assert r.n_voters[0] == 3
        np.testing.assert_allclose(r.keypoints[0], [3.0, 4.0], atol=1e-3)


class TestVoteExceptions:
    @pytest.mark.parametrize(
        "kwargs, exc, word",
        [
            (dict(n_voters=2), ValueError, "n_voters"),
            (dict(n_voters=3.5), TypeError, "n_voters"),
            (dict(n_triplets=0), ValueError, "n_triplets"),
            (dict(n_triplets=2**24 + 1), ValueError, "n_triplets"),
            (dict(threshold=0.0), ValueError, "threshold"),
            (dict(threshold=-1), ValueError, "threshold"),
            (dict(threshold=float("nan")), ValueError, "threshold"),
            (dict(threshold="1"), TypeError, "threshold"),
            (dict(max_distance=0), ValueError, "max_distance"),
            (dict(seed=-1), ValueError, "seed"),
            (dict(num_threads=0), ValueError, "num_threads"),
            (dict(refine="yes"), ValueError, "refine"),
            (dict(refine=1.0), TypeError, "refine"),
            (dict(backend="cuda"), ValueError, "backend"),
        ],
    )
    def test_bad_settings(self, scene, kwargs, exc, word):
        kdf, mask = scene
        with pytest.raises(exc, match=word):
            kdfvote.vote(kdf, mask, **kwargs)

    @pytest.mark.parametrize("backend", ["native", "reference"])
    def test_bad_values(self, scene, backend):
        kdf, mask = scene
        for bad in (np.nan, np.inf, -1.0):
            k = kdf.copy()
            k[1, 2, 3] = bad
            with pytest.raises(ValueError, match=r"kdf.*\[0, 1, 2, 3\]"):
                kdfvote.vote(k, mask, backend=backend)
        with pytest.raises(ValueError, match="mask.*empty"):
            kdfvote.vote(kdf, np.zeros_like(mask), backend=backend)

    @pytest.mark.parametrize("backend", ["native", "reference"])
    def test_the_first_bad_distance_is_named_before_an_empty_mask(self, scene, backend):
        kdf, mask = scene
        k = np.stack([kdf, kdf])  # (2, K, H, W): the core checks each field in its own task
        m = np.stack([np.zeros_like(mask), mask])
        k[1, 1, 4, 5] = -3.0
        k[1, 0, 7, 2] = np.nan  # earlier in (b, k, y, x) order
        with pytest.raises(ValueError, match=r"kdf.*\[1, 0, 7, 2\]"):
            kdfvote.vote(k, m, backend=backend)
        k[1, 0, 7, 2] = k[1, 1, 4, 5] = 1.0
        with pytest.raises(ValueError, match="mask.*0 is empty"):
            kdfvote.vote(k, m, backend=backend)

    def test_bad_shapes(self, scene):
        kdf, mask = scene
        with pytest.raises(ValueError, match="kdf.*ndim"):
            kdfvote.vote(kdf[0, 0], mask)
        with pytest.raises(ValueError, match="mask"):
            kdfvote.vote(kdf, mask[:-1])
        with pytest.raises(ValueError, match="mask"):
            kdfvote.vote(kdf, mask[None])
        with pytest.raises(ValueError, match="kdf.*K = 0"):
            kdfvote.vote(kdf[:0], mask)
        with pytest.raises(ValueError, match="mask"):
            kdfvote.vote(np.stack([kdf, kdf]), np.stack([mask, mask, mask]))

    def test_bad_types(self, scene):
        kdf, mask = scene
        with pytest.raises(TypeError, match="kdf"):
            kdfvote.vote(kdf.astype(np.complex64), mask)
        with pytest.raises(TypeError, match="kdf"):
            kdfvote.vote(np.full(kdf.shape, "a"), mask)
        with pytest.raises(TypeError, match="kdf"):
            kdfvote.vote("field", mask)
        with pytest.raises(TypeError, match="mask"):
            kdfvote.vote(kdf, mask.astype(object))

    def test_empty_mask_in_batch_names_index(self, scene):
        kdf, mask = scene
        with pytest.raises(ValueError, match="mask 1 is empty"):
            kdfvote.vote(np.stack([kdf, kdf]), np.stack([mask, np.zeros_like(mask)]))


class TestNothingIsCoerced:
    """Issue 20 §4: integers given as floats, bools, complex numbers, None or objects are refused
    (not truncated, not turned into NaN) at every entry point of the vote."""

    BAD_INTEGERS = [4096.0, np.float64(8), True, np.bool_(True), 8 + 0j, "8", np.array([8])]

    @pytest.mark.parametrize("name", ["n_voters", "n_triplets", "seed", "num_threads"])
    @pytest.mark.parametrize("backend", ["native", "reference"])
    def test_integer_settings(self, scene, name, backend):
        kdf, mask = scene
        bad_values = self.BAD_INTEGERS + ([] if name == "num_threads" else [None])
        for bad in bad_values:
            with pytest.raises(TypeError, match=f"^{name}: expected"):
                kdfvote.vote(kdf, mask, backend=backend, **{name: bad})
        kdfvote.vote(kdf, mask, backend=backend, **{name: np.int32(4)})  # NumPy integers are fine

    @pytest.mark.parametrize("name", ["threshold", "max_distance"])
    def test_real_settings(self, scene, name):
        kdf, mask = scene
        for bad in (True, 0.4 + 0j, np.complex128(0.4), "0.4", np.array([0.4])):
            with pytest.raises(TypeError, match=f"^{name}"):
                kdfvote.vote(kdf, mask, **{name: bad})

    @pytest.mark.parametrize("dtype", [np.complex64, object])
    def test_fields_and_masks_of_other_kinds(self, scene, dtype):
        kdf, mask = scene
        with pytest.raises(TypeError, match="^kdf"):
            kdfvote.vote(kdf.astype(dtype), mask)
        with pytest.raises(TypeError, match="^mask"):
            kdfvote.vote(kdf, mask.astype(dtype))
        with pytest.raises(TypeError, match="^kdf"):
            kdfvote.vote(np.where(kdf > 1, kdf, None), mask)  # None in a field: object dtype

    def test_the_core_vote_itself(self, scene):
        from kdfvote import _core

        kdf, mask = scene
        k = np.ascontiguousarray(kdf[None], np.float32)
        m = np.ascontiguousarray(mask[None], np.uint8)
        ok = dict(
            n_voters=64,
            n_triplets=8,
            threshold=0.4,
            max_distance=None,
            refine="none",
            seed=0,
            num_threads=None,
        )
        assert _core.vote(k, m, **ok)[0].shape == (1, 3, 2)
        for name in ("n_voters", "n_triplets", "seed", "num_threads"):
            for bad in (64.0, True, np.bool_(False), 1j):
                with pytest.raises(TypeError, match=f"^{name}: expected"):
                    _core.vote(k, m, **{**ok, name: bad})
        for name in ("threshold", "max_distance"):
            for bad in (True, 0.4j, np.complex128(0.4), "0.4"):
                with pytest.raises(TypeError, match=f"^{name}: expected a real number"):
                    _core.vote(k, m, **{**ok, name: bad})
        with pytest.raises(ValueError, match="^seed: expected an integer >= 0"):
            _core.vote(k, m, **{**ok, "seed": -1})

    def test_the_core_direction_vote(self):
        from kdfvote import _core
        from kdfvote.voting.direction import direction_field, direction_vote

        d = direction_field(np.array([[5.0, 6.0]]), 16, 16)[None]
        m = np.ones((1, 16, 16), np.uint8)
        ok = dict(n_voters=64, n_hypotheses=16, cos_threshold=0.99, seed=0, num_threads=None)
        assert _core.direction_vote(d, m, **ok)[0].shape == (1, 1, 2)
        for name in ("n_voters", "n_hypotheses", "seed", "num_threads"):
            for bad in (16.0, True, 1j):
                with pytest.raises(TypeError, match=f"^{name}: expected"):
                    _core.direction_vote(d, m, **{**ok, name: bad})
                with pytest.raises(TypeError, match=f"^{name}: expected"):
                    direction_vote(d[0], m[0], **{name: bad})
        for bad in (True, 0.99j):
            with pytest.raises(TypeError, match="^cos_threshold"):
                _core.direction_vote(d, m, **{**ok, "cos_threshold": bad})
            with pytest.raises(TypeError, match="^cos_threshold"):
                direction_vote(d[0], m[0], cos_threshold=bad)


class TestTransposedFields:
    def test_channels_last_is_named(self, scene):
        kdf, mask = scene
        with pytest.raises(
            ValueError, match=r"looks transposed.*\(H, W, K\).*transpose\(2, 0, 1\)"
        ):
            kdfvote.vote(kdf.transpose(1, 2, 0), mask)
        with pytest.raises(ValueError, match=r"looks transposed.*transpose\(0, 3, 1, 2\)"):
            kdfvote.vote(kdf.transpose(1, 2, 0)[None], mask[None])
        with pytest.raises(ValueError, match=r"^mask: expected shape") as e:
            kdfvote.vote(kdf, mask[:-1])  # a plain mismatch says nothing of transposing
        assert "transposed" not in str(e.value)
        r = kdfvote.vote(np.ascontiguousarray(kdf.transpose(1, 2, 0).transpose(2, 0, 1)), mask)
        np.testing.assert_allclose(r.keypoints, kdfvote.vote(kdf, mask).keypoints)


class TestDefaults:
    def test_written_once_and_equal_to_the_core(self):
        import inspect

        from kdfvote import _core
        from kdfvote.voting import defaults
        from kdfvote.voting.direction import direction_vote
        from kdfvote.voting.reference import vote as reference_vote  # noqa: F401

        assert _core.VOTE_DEFAULTS == {
            "n_voters": defaults.N_VOTERS,
            "n_triplets": defaults.N_TRIPLETS,
            "threshold": defaults.THRESHOLD,
            "seed": defaults.SEED,
        }
        assert (_core.MAX_TRIPLETS, _core.MAX_THREADS) == (
            defaults.MAX_TRIPLETS,
            defaults.MAX_THREADS,
        )
        want = {
            "n_voters": defaults.N_VOTERS,
            "n_triplets": defaults.N_TRIPLETS,
            "threshold": defaults.THRESHOLD,
            "seed": defaults.SEED,
        }
        for fn in (kdfvote.vote, prepare_inputs):
            params = inspect.signature(fn).parameters
            assert {k: params[k].default for k in want} == want, fn
        params = inspect.signature(direction_vote).parameters
        assert params["n_hypotheses"].default == defaults.N_HYPOTHESES
        assert params["cos_threshold"].default == defaults.COS_THRESHOLD

    def test_no_default_is_written_out_again(self):
        """No signature or dataclass field in the package gives a vote setting a literal
        number: they read kdfvote.voting.defaults."""
        import ast
        from pathlib import Path

        names = {"n_voters", "n_triplets", "n_hypotheses", "cos_threshold", "threshold"}
        root = Path(kdfvote.__file__).parent
        found = []
        for path in sorted(root.rglob("*.py")):
            if path.name == "defaults.py":
                continue
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                pairs = []
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    a = node.args
                    pos = a.posonlyargs + a.args
                    pairs += list(zip(pos[len(pos) - len(a.defaults) :], a.defaults, strict=True))
                    pairs += [(k, d) for k, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d]
                    pairs = [(arg.arg, d) for arg, d in pairs]
                elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                    if node.value is not None:
                        pairs.append((node.target.id, node.value))
                for name, value in pairs:
                    if (
                        name in names
                        and isinstance(value, ast.Constant)
                        and value.value in (4096, 1024, 0.4, 0.99)
                    ):
                        found.append(
                            f"{path.relative_to(root)}:{value.lineno} {name}={value.value}"
                        )
        assert found == []


def _random_scene(k: int = 3, size: int = 32, seed: int = 0):
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[:size, :size].astype(np.float64)
    kps = rng.uniform(4, size - 4, (k, 2))
    kdf = np.hypot(xs[None] - kps[:, 0, None, None], ys[None] - kps[:, 1, None, None])
    mask = np.hypot(xs - size / 2, ys - size / 2) < size / 3
    return kdf.astype(np.float32), mask, kps


class TestNoSilentWrongResults:
    """Issue 11's regressions of the vote (from test_hardening.py)."""

    def test_torch_backend_compares_max_distance_in_float64(self):
        require("torch")
        kdf = np.full((1, 16, 16), 10.0, np.float32)
        kdf[0, :8] = 3.0
        mask = np.ones((16, 16), bool)
        md = 10.000000001  # float32(md) == 10.0: a float32 comparison drops the 10.0 pixels
        native = kdfvote.vote(kdf, mask, max_distance=md)
        for backend in ("torch", "reference"):
            other = kdfvote.vote(kdf, mask, max_distance=md, backend=backend)
            assert other.n_voters.tolist() == native.n_voters.tolist() == [256]

    def test_bool_fields_and_nan_mask_pixels_are_refused(self):
        kdf, mask, _ = _random_scene()
        with pytest.raises(TypeError, match="kdf"):
            kdfvote.vote(kdf > 5, mask)
        m = mask.astype(np.float32)
        m[0, 0] = np.nan
        for backend in ("native", "reference"):
            with pytest.raises(ValueError, match="mask.*NaN"):
                kdfvote.vote(kdf, m, backend=backend)

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"n_voters": 2**64}, "n_voters"),
            ({"seed": 2**64}, "seed"),
            ({"num_threads": -1}, "num_threads"),
            ({"n_triplets": 2**70}, "n_triplets"),
        ],
    )
    def test_overflowing_integers(self, kw, name):
        kdf, mask, _ = _random_scene()
        with pytest.raises(ValueError, match=f"^{name}"):
            kdfvote.vote(kdf, mask, **kw)

    def test_half_precision_torch_fields_are_converted(self):
        torch = require("torch")
        kdf, mask, _ = _random_scene()
        want = kdfvote.vote(kdf.astype(np.float16).astype(np.float32), mask)
        got = kdfvote.vote(torch.from_numpy(kdf).half(), torch.from_numpy(mask))
        np.testing.assert_array_equal(got.keypoints, want.keypoints)
        bf = torch.from_numpy(kdf).bfloat16()
        got = kdfvote.vote(bf, mask)
        np.testing.assert_array_equal(
            got.keypoints, kdfvote.vote(bf.float().numpy(), mask).keypoints
        )
