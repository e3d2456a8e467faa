"""Fuzz kdfvote's public entry points with hypothesis (run by tests/test_robustness.py).

Every call must give a result or raise ValueError / TypeError / MemoryError (IndexError for an
out-of-range triplet index) whose message names one of the call's arguments; any other exception,
or an abort of the interpreter, is a failure. Run as a script (in a subprocess, so that an abort
fails the test instead of killing pytest):

    python tests/fuzz_entry_points.py [--group numpy|torch] [--examples N]

Exit status 0 when every target passed; otherwise the falsifying examples are printed, status 1.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

ALLOWED = (ValueError, TypeError, MemoryError)

DTYPES = [np.float32, np.float64, np.float16, np.int64, np.int8, np.uint8, np.bool_]


def arrays(max_dims: int = 4, max_side: int = 5, min_dims: int = 0) -> st.SearchStrategy:
    """Small arrays of any dtype and shape, with NaN, inf and extreme values."""
    return st.sampled_from(DTYPES).flatmap(
        lambda dt: hnp.arrays(
            dt,
            hnp.array_shapes(min_dims=min_dims, max_dims=max_dims, min_side=0, max_side=max_side),
        )
    )


def shaped(shape: tuple[int, ...], dtype=np.float64, finite: bool = False) -> st.SearchStrategy:
    el = st.floats(-1e3, 1e3) if finite else None
    return hnp.arrays(dtype, shape, elements=el)


def junk() -> st.SearchStrategy:
    return st.one_of(
        st.none(),
        st.text(max_size=3),
        st.integers(-5, 5),
        st.floats(),
        st.lists(st.integers(-3, 3), max_size=4),
    )


def maybe_array(**kw) -> st.SearchStrategy:
    return st.one_of(arrays(**kw), junk())


def ints(lo: int = -5, hi: int = 64) -> st.SearchStrategy:
    """Integers around the valid range, plus overflowing ones, bools, floats, None."""
    return st.one_of(
        st.integers(lo, hi),
        st.integers(2**63, 2**70),
        st.integers(-(2**70), -1),
        st.booleans(),
        st.floats(-10, 10),
        st.none(),
    )


def reals() -> st.SearchStrategy:
    return st.one_of(st.floats(), st.integers(-3, 3), st.none(), st.text(max_size=2))


def check(exc: BaseException, names: tuple[str, ...], allowed=ALLOWED) -> None:
    """An expected error: of an allowed type and naming one of ``names``."""
    if not isinstance(exc, allowed):
        raise AssertionError(f"unexpected {type(exc).__name__}: {exc}") from exc
    msg = str(exc)
    if not any(n in msg for n in names):
        raise AssertionError(f"{type(exc).__name__} names none of {names}: {msg!r}") from exc


def call(fn, names: tuple[str, ...], *args, allowed=ALLOWED, **kw):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn(*args, **kw)
    except BaseException as e:  # noqa: BLE001 - classified by check
        check(e, names, allowed)
        return None


# ---------------------------------------------------------------------------------- targets
VOTE_NAMES = (
    "kdf",
    "mask",
    "n_voters",
    "n_triplets",
    "threshold",
    "max_distance",
    "refine",
    "seed",
    "num_threads",
    "backend",
)


def fields() -> st.SearchStrategy:
    """Mostly well-shaped (K, H, W) fields with random values, sometimes anything."""
    good = st.tuples(st.integers(1, 3), st.integers(1, 6), st.integers(1, 6)).flatmap(
        lambda s: hnp.arrays(st.sampled_from([np.float32, np.float64, np.float16]), s)
    )
    return st.one_of(good, maybe_array(max_dims=5))


def target_vote(examples: int):
    import kdfvote

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(kdf=fields(), mask=maybe_array(max_dims=3, max_side=6), data=st.data())
    def run(kdf, mask, data):
        kw = dict(
            n_voters=data.draw(ints(), "n_voters"),
            n_triplets=data.draw(st.one_of(ints(-2, 32), st.just(2**24 + 1)), "n_triplets"),
            threshold=data.draw(reals(), "threshold"),
            max_distance=data.draw(reals(), "max_distance"),
            refine=data.draw(st.one_of(st.booleans(), junk()), "refine"),
            seed=data.draw(st.one_of(ints(), st.just(2**64 - 1)), "seed"),
            num_threads=data.draw(
                st.one_of(st.none(), st.integers(-2, 2), st.just(2**64)), "num_threads"
            ),
        )
        backend = data.draw(st.sampled_from(["native", "reference"]), "backend")
        if (
            isinstance(kdf, np.ndarray)
            and kdf.ndim == 3
            and isinstance(mask, np.ndarray)
            and data.draw(st.booleans(), "matching mask")
        ):
            mask = np.asarray(data.draw(hnp.arrays(mask.dtype, kdf.shape[1:]), "mask2"))
        res = call(kdfvote.vote, VOTE_NAMES, kdf, mask, backend=backend, **kw)
        if res is not None:
            assert res.keypoints.shape[-1] == 2

    return run


def target_core_twins(examples: int):
    from kdfvote import _core
    from kdfvote.voting import reference

    names = ("points", "radii", "triplets", "hyps", "threshold", "num_threads")

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        points=st.one_of(shaped((4, 2)), maybe_array(max_dims=3)),
        radii=st.one_of(shaped((4,)), maybe_array(max_dims=2)),
        triplets=st.one_of(
            hnp.arrays(np.int64, (3, 3), elements=st.integers(-2, 5)), maybe_array(max_dims=3)
        ),
        threshold=reals(),
    )
    def run(points, radii, triplets, threshold):
        allowed = (*ALLOWED, IndexError)
        for mod in (_core, reference):
            h = call(mod.hypotheses, names, points, radii, triplets, allowed=allowed)
            if h is not None:
                assert h.ndim == 2 and h.shape[1] == 2
                call(mod.score, names, h, points, radii, threshold, allowed=allowed)
            call(mod.score, names, triplets, points, radii, threshold, allowed=allowed)

    return run


def target_direction(examples: int):
    from kdfvote.voting.direction import direction_vote

    names = (
        "directions",
        "mask",
        "n_voters",
        "n_hypotheses",
        "cos_threshold",
        "seed",
        "num_threads",
    )
    good = st.tuples(st.integers(1, 2), st.integers(1, 5), st.integers(1, 5)).flatmap(
        lambda s: hnp.arrays(np.float32, (s[0], 2, s[1], s[2]))
    )

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        d=st.one_of(good, maybe_array(max_dims=5)),
        mask=maybe_array(max_dims=3, max_side=5),
        n_voters=ints(),
        n_hyp=ints(-2, 16),
        cos=reals(),
        seed=ints(),
        threads=st.one_of(st.none(), st.integers(-2, 2), st.just(2**64)),
    )
    def run(d, mask, n_voters, n_hyp, cos, seed, threads):
        call(
            direction_vote,
            names,
            d,
            mask,
            n_voters=n_voters,
            n_hypotheses=n_hyp,
            cos_threshold=cos,
            seed=seed,
            num_threads=threads,
        )

    return run


def target_metrics(examples: int):
    from kdfvote.evaluation import metrics

    names = (
        "R_est",
        "t_est",
        "R_gt",
        "t_gt",
        "pts",
        "K",
        "model_info",
        "max_sym_disc_step",
        "errors",
        "threshold",
    )
    rot = st.one_of(shaped((3, 3)), maybe_array(max_dims=3, max_side=4))
    vec = st.one_of(shaped((3,)), maybe_array(max_dims=2, max_side=4))
    sym = st.fixed_dictionaries(
        {},
        optional={
            "symmetries_discrete": st.one_of(st.lists(maybe_array(max_dims=2), max_size=2), junk()),
            "symmetries_continuous": st.one_of(
                st.lists(
                    st.fixed_dictionaries({}, optional={"axis": vec, "offset": vec}), max_size=2
                ),
                junk(),
            ),
        },
    )

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        Re=rot,
        te=vec,
        Rg=rot,
        tg=vec,
        pts=maybe_array(max_dims=2, max_side=5),
        K=st.one_of(shaped((3, 3)), maybe_array(max_dims=2, max_side=3)),
        info=sym,
        step=st.one_of(st.floats(1e-3, 10), reals()),
    )
    def run(Re, te, Rg, tg, pts, K, info, step):
        call(metrics.re, names, Re, Rg)
        call(metrics.te, names, te, tg)
        call(metrics.add, names, Re, te, Rg, tg, pts)
        call(metrics.adi, names, Re, te, Rg, tg, pts)
        call(metrics.proj, names, Re, te, Rg, tg, K, pts)
        call(metrics.get_symmetry_transformations, names, info, step)

    return run


def target_pbtxt(examples: int):
    from kdfvote.data.tod import parse_pbtxt

    alphabet = st.sampled_from(list("{}<>[]:,;#\"' \nab1.-eE") + ["kp", "true", "0x1F"])

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(parts=st.lists(alphabet, max_size=40), depth=st.integers(0, 3000))
    def run(parts, depth):
        call(parse_pbtxt, ("fuzz.pbtxt",), "".join(parts), source="fuzz.pbtxt")
        call(parse_pbtxt, ("fuzz.pbtxt",), "a {" * depth + "}" * depth, source="fuzz.pbtxt")

    return run


def target_render(examples: int):
    from kdfvote.data.render import render

    names = (
        "meshes",
        "vertices",
        "faces",
        "colors",
        "poses",
        "K",
        "width",
        "height",
        "light",
        "ambient",
        "near",
        "cull_backfaces",
        "default_color",
        "num_threads",
        "mesh_ids",
    )
    verts = st.one_of(shaped((4, 3), finite=True), maybe_array(max_dims=3, max_side=4))
    faces = st.one_of(
        hnp.arrays(np.int64, (2, 3), elements=st.integers(-1, 4)),
        maybe_array(max_dims=2, max_side=4),
    )
    K = st.one_of(
        st.just(np.array([[50.0, 0, 8], [0, 50, 8], [0, 0, 1]])),
        shaped((3, 3)),
        maybe_array(max_dims=3, max_side=3),
    )
    pose = st.one_of(
        st.just((np.eye(3), np.array([0, 0, 100.0]))),
        shaped((3, 4)),
        shaped((4, 4)),
        maybe_array(max_dims=3, max_side=4),
    )

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        v=verts,
        f=faces,
        pose=pose,
        K=K,
        w=st.one_of(st.integers(-2, 24), st.just(2**40), junk()),
        h=st.one_of(st.integers(-2, 24), st.just(16385), junk()),
        ambient=st.one_of(st.floats(0, 1), reals()),
        near=st.one_of(st.floats(1, 50), reals()),
        cull=st.one_of(st.booleans(), junk()),
        threads=st.one_of(st.none(), st.integers(-2, 2), st.just(2**64)),
    )
    def run(v, f, pose, K, w, h, ambient, near, cull, threads):
        call(
            render,
            names,
            (v, f),
            pose,
            K,
            w,
            h,
            ambient=ambient,
            near=near,
            cull_backfaces=cull,
            num_threads=threads,
        )

    return run


def target_geometry(examples: int):
    from kdfvote import geometry

    names = (
        "object_points",
        "image_points",
        "K",
        "weights",
        "method",
        "ransac_threshold",
        "ransac_iterations",
        "ransac_confidence",
        "src",
        "dst",
        "R",
        "t",
        "points",
        "uv_left",
        "uv_right",
        "fx",
        "fy",
        "cx",
        "cy",
        "baseline",
        "covariances",
    )
    K = st.one_of(
        st.just(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])),
        shaped((3, 3)),
        maybe_array(max_dims=2, max_side=3),
    )

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        n=st.integers(0, 7),
        data=st.data(),
        K=K,
        method=st.sampled_from(["epnp", "sqpnp", "ap3p", "iterative", "nope"]),
        ransac=st.booleans(),
        conf=st.one_of(st.floats(0.5, 0.999), reals()),
        weights=st.booleans(),
    )
    def run(n, data, K, method, ransac, conf, weights):
        obj = data.draw(
            st.one_of(shaped((n, 3), finite=True), shaped((n, 3)), maybe_array(max_dims=2)), "obj"
        )
        img = data.draw(
            st.one_of(shaped((n, 2), finite=True), shaped((n, 2)), maybe_array(max_dims=2)), "img"
        )
        w = (
            data.draw(st.one_of(shaped((n, 2, 2)), maybe_array(max_dims=3)), "w")
            if weights
            else None
        )
        allowed = (*ALLOWED, RuntimeError)  # RuntimeError: OpenCV found no pose (documented)
        call(
            geometry.solve_pnp,
            (*names, "solve_pnp"),
            obj,
            img,
            K,
            method=method,
            ransac=ransac,
            ransac_confidence=conf,
            weights=w,
            allowed=allowed,
        )
        call(geometry.project, names, obj, K, np.eye(3), np.array([0, 0, 100.0]))
        call(geometry.procrustes, names, obj, obj)
        call(geometry.triangulate_stereo, names, img, img, 500.0, 500.0, 320.0, 240.0, conf)

    return run


def target_torch_vote(examples: int):
    import torch

    import kdfvote

    dtypes = [torch.float32, torch.float16, torch.bfloat16, torch.float64, torch.int32, torch.bool]

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        kdf=fields(),
        mask=maybe_array(max_dims=3, max_side=6),
        kd=st.sampled_from(dtypes),
        md=st.sampled_from(dtypes),
        backend=st.sampled_from(["native", "torch"]),
    )
    def run(kdf, mask, kd, md, backend):
        if isinstance(kdf, np.ndarray) and kdf.dtype != np.float16:
            kdf = torch.from_numpy(np.ascontiguousarray(kdf)).to(kd)
        if isinstance(mask, np.ndarray):
            mask = torch.from_numpy(np.ascontiguousarray(mask)).to(md)
        call(kdfvote.vote, VOTE_NAMES, kdf, mask, backend=backend, n_triplets=8)

    return run


def target_checkpoint(examples: int):
    import os
    import tempfile

    from kdfvote.checkpoint import load_checkpoint

    folder = tempfile.mkdtemp()

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(data=st.binary(max_size=300))
    def run(data):
        path = os.path.join(folder, "fuzz.pt")
        with open(path, "wb") as f:
            f.write(data)
        call(load_checkpoint, ("fuzz.pt",), path)

    return run


GROUPS = {
    "numpy": [
        target_vote,
        target_core_twins,
        target_direction,
        target_metrics,
        target_pbtxt,
        target_render,
    ],
    "torch": [target_torch_vote, target_checkpoint, target_geometry],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--group", choices=sorted(GROUPS), default="numpy")
    ap.add_argument("--examples", type=int, default=60)
    args = ap.parse_args(argv)
    failed = []
    for make in GROUPS[args.group]:
        name = make.__name__.removeprefix("target_")
        try:
            make(args.examples)()
        except BaseException:  # noqa: BLE001 - report every target's failure, then exit 1
            failed.append(name)
            print(f"FAIL {name}", flush=True)
            traceback.print_exc(file=sys.stdout)
        else:
            print(f"ok {name}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
