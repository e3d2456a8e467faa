//! `kdfvote._core`: thin PyO3 wrappers over `kdfvote-core`. They only convert arrays, release the
//! GIL and map errors; validation and the algorithm live in the core crate and `kdfvote.voting`.

mod args;
mod defaults;
mod direction;
mod errors;
mod render;

use errors::{run_detached, CoreError};
use kdfvote_core::refine::Refinement;
use kdfvote_core::{FieldShape, Point, Strategy, VoteParams};
use numpy::{
    AllowTypeChange, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArray4, PyArrayLike2,
    PyArrayMethods, PyReadonlyArray3, PyReadonlyArray4, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// (N, 2) rows of any array-like (lists, other dtypes, any strides) as points.
fn points_from(
    arr: &PyArrayLike2<'_, f64, AllowTypeChange>,
    arg: &'static str,
) -> PyResult<Vec<Point>> {
    let a = arr.as_array();
    if a.ncols() != 2 {
        return Err(PyValueError::new_err(format!(
            "{arg}: expected shape (P, 2), got ({}, {})",
            a.nrows(),
            a.ncols()
        )));
    }
    args::rows(arr, arg)
}

/// Three hypotheses per triplet: (P, 2) points, (P,) radii, (N, 3) triplets -> (3N, 2).
/// Like `kdfvote.voting.reference.hypotheses`: array-likes of integers or floats (triplets of
/// integers), radii finite and >= 0; nothing is coerced (see `args.rs`).
#[pyfunction]
fn hypotheses<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    radii: &Bound<'py, PyAny>,
    triplets: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let points = args::array_like2::<f64>(points, "points", "(P, 2)")?;
    let radii = args::array_like1::<f64>(radii, "radii", "(P,)")?;
    let triplets = args::array_like2::<i64>(triplets, "triplets", "(N, 3)")?;
    let pts = points_from(&points, "points")?;
    let r = radii.as_array().to_vec();
    args::distances(&r, "radii")?;
    let t = triplets.as_array();
    if t.ncols() != 3 {
        return Err(PyValueError::new_err(format!(
            "triplets: expected shape (N, 3), got ({}, {})",
            t.nrows(),
            t.ncols()
        )));
    }
    let t: Vec<[i64; 3]> = args::rows(&triplets, "triplets")?;
    let hyps = py
        .detach(|| kdfvote_core::hypotheses::hypotheses(&pts, &r, &t))
        .map_err(CoreError::Vote)?;
    args::points_to_numpy(py, hyps, "triplets")
}

/// Inlier counts: (M, 2) hypotheses, (P, 2) points, (P,) radii -> (M,) int64.
#[pyfunction]
#[pyo3(signature = (hyps, points, radii, threshold, *, num_threads=None))]
fn score<'py>(
    py: Python<'py>,
    hyps: &Bound<'py, PyAny>,
    points: &Bound<'py, PyAny>,
    radii: &Bound<'py, PyAny>,
    threshold: &Bound<'py, PyAny>,
    num_threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let threshold = args::real(threshold, "threshold")?;
    let num_threads = args::threads(num_threads)?;
    let hyps = args::array_like2::<f64>(hyps, "hyps", "(M, 2)")?;
    let points = args::array_like2::<f64>(points, "points", "(P, 2)")?;
    let radii = args::array_like1::<f64>(radii, "radii", "(P,)")?;
    let h = points_from(&hyps, "hyps")?;
    let pts = points_from(&points, "points")?;
    let r = radii.as_array().to_vec();
    args::distances(&r, "radii")?;
    let out = run_detached(py, num_threads, || {
        kdfvote_core::score::score(&h, &pts, &r, threshold)
    })?;
    Ok(out.into_pyarray(py))
}

type VoteArrays<'py> = (
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<i64>>,
    Bound<'py, PyArray2<i64>>,
    Option<Bound<'py, PyArray4<f64>>>,
);

/// The full vote on (B, K, H, W) float32 fields and a (B, H, W) uint8 mask, both C-contiguous.
/// Returns keypoints (B, K, 2), scores (B, K), n_voters (B, K), covariance (B, K, 2, 2) or None.
#[pyfunction]
#[pyo3(signature = (kdf, mask, *, n_voters, n_triplets, threshold, max_distance, refine, seed, num_threads, strategy="exhaustive"))]
#[allow(clippy::too_many_arguments)]
fn vote<'py>(
    py: Python<'py>,
    kdf: PyReadonlyArray4<'py, f32>,
    mask: PyReadonlyArray3<'py, u8>,
    n_voters: &Bound<'py, PyAny>,
    n_triplets: &Bound<'py, PyAny>,
    threshold: &Bound<'py, PyAny>,
    max_distance: &Bound<'py, PyAny>,
    refine: &str,
    seed: &Bound<'py, PyAny>,
    num_threads: &Bound<'py, PyAny>,
    strategy: &str,
) -> PyResult<VoteArrays<'py>> {
    let n_voters: usize = args::integer(n_voters, "n_voters")?;
    let n_triplets: usize = args::integer(n_triplets, "n_triplets")?;
    let threshold = args::real(threshold, "threshold")?;
    let max_distance = args::optional_real(max_distance, "max_distance")?;
    let seed: u64 = args::integer(seed, "seed")?;
    let num_threads = args::threads(Some(num_threads))?;
    let s = kdf.shape();
    let shape = FieldShape {
        batch: s[0],
        keypoints: s[1],
        height: s[2],
        width: s[3],
    };
    let m = mask.shape();
    if m != [s[0], s[2], s[3]] {
        return Err(PyValueError::new_err(format!(
            "mask: expected shape ({}, {}, {}) to match kdf, got {:?}",
            s[0], s[2], s[3], m
        )));
    }
    let params = VoteParams {
        n_voters,
        n_triplets,
        threshold,
        max_distance,
        refine: Refinement::parse(refine).map_err(CoreError::Vote)?,
        seed,
        strategy: Strategy::parse(strategy).map_err(CoreError::Vote)?,
    };
    let field = kdf.as_slice()?;
    let object = mask.as_slice()?;
    let results = run_detached(py, num_threads, || {
        kdfvote_core::vote(field, object, shape, &params)
    })?;

    let (b, k) = (shape.batch, shape.keypoints);
    let keypoints: Vec<f64> = results.iter().flat_map(|r| r.keypoint).collect();
    let scores: Vec<i64> = results.iter().map(|r| r.score).collect();
    let counts: Vec<i64> = results.iter().map(|r| r.n_voters).collect();
    let covariance = if params.refine.is_on() {
        let c: Vec<f64> = results
            .iter()
            .flat_map(|r| {
                r.covariance
                    .unwrap_or([[f64::NAN; 2]; 2])
                    .into_iter()
                    .flatten()
            })
            .collect();
        Some(c.into_pyarray(py).reshape([b, k, 2, 2])?)
    } else {
        None
    };
    Ok((
        keypoints.into_pyarray(py).reshape([b, k, 2])?,
        scores.into_pyarray(py).reshape([b, k])?,
        counts.into_pyarray(py).reshape([b, k])?,
        covariance,
    ))
}

/// Threads a vote uses when `num_threads` is None.
#[pyfunction]
fn default_threads() -> usize {
    kdfvote_core::parallel::default_threads()
}

/// Registered with `os.register_at_fork(after_in_child=...)`: drop the parent's thread pools.
#[pyfunction]
fn _after_fork_in_child() {
    kdfvote_core::parallel::forget_pools_after_fork();
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    defaults::add(m)?;
    m.add_function(wrap_pyfunction!(hypotheses, m)?)?;
    m.add_function(wrap_pyfunction!(score, m)?)?;
    m.add_function(wrap_pyfunction!(vote, m)?)?;
    m.add_function(wrap_pyfunction!(default_threads, m)?)?;
    m.add_function(wrap_pyfunction!(_after_fork_in_child, m)?)?;
    m.add_function(wrap_pyfunction!(direction::direction_vote, m)?)?;
    m.add_function(wrap_pyfunction!(render::rasterize, m)?)?;
    Ok(())
}
