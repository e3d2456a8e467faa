//! Binding of the PVNet-style direction vote (the baseline of the toy experiment).

use crate::args;
use crate::errors::run_detached;
use kdfvote_core::direction::{direction_vote as vote_directions, DirectionParams};
use kdfvote_core::FieldShape;
use numpy::{
    IntoPyArray, PyArray2, PyArray3, PyArray4, PyArrayMethods, PyReadonlyArray3, PyReadonlyArray5,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// Direction vote on (B, K, 2, H, W) float32 unit-vector fields and a (B, H, W) uint8 mask.
/// Returns keypoints (B, K, 2), scores (B, K), n_voters (B, K), covariance (B, K, 2, 2) or None.
#[pyfunction]
#[pyo3(signature = (directions, mask, *, n_voters, n_hypotheses, cos_threshold, seed, num_threads, refine=false))]
#[allow(clippy::too_many_arguments)]
#[allow(clippy::type_complexity)]
pub fn direction_vote<'py>(
    py: Python<'py>,
    directions: PyReadonlyArray5<'py, f32>,
    mask: PyReadonlyArray3<'py, u8>,
    n_voters: &Bound<'py, PyAny>,
    n_hypotheses: &Bound<'py, PyAny>,
    cos_threshold: &Bound<'py, PyAny>,
    seed: &Bound<'py, PyAny>,
    num_threads: &Bound<'py, PyAny>,
    refine: bool,
) -> PyResult<(
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<i64>>,
    Bound<'py, PyArray2<i64>>,
    Option<Bound<'py, PyArray4<f64>>>,
)> {
    let n_voters: usize = args::integer(n_voters, "n_voters")?;
    let n_hypotheses: usize = args::integer(n_hypotheses, "n_hypotheses")?;
    let cos_threshold = args::real(cos_threshold, "cos_threshold")?;
    let seed: u64 = args::integer(seed, "seed")?;
    let num_threads = args::threads(Some(num_threads))?;
    let s = directions.shape();
    if s[2] != 2 {
        return Err(PyValueError::new_err(format!(
            "directions: expected shape (B, K, 2, H, W), got {s:?}"
        )));
    }
    let shape = FieldShape {
        batch: s[0],
        keypoints: s[1],
        height: s[3],
        width: s[4],
    };
    if mask.shape() != [s[0], s[3], s[4]] {
        return Err(PyValueError::new_err(format!(
            "mask: expected shape ({}, {}, {}) to match directions, got {:?}",
            s[0],
            s[3],
            s[4],
            mask.shape()
        )));
    }
    let params = DirectionParams {
        n_voters,
        n_hypotheses,
        cos_threshold,
        seed,
        refine,
    };
    let (d, m) = (directions.as_slice()?, mask.as_slice()?);
    let res = run_detached(py, num_threads, || vote_directions(d, m, shape, &params))?;
    let (b, k) = (shape.batch, shape.keypoints);
    let kps: Vec<f64> = res.iter().flat_map(|r| r.keypoint).collect();
    let scores: Vec<i64> = res.iter().map(|r| r.score).collect();
    let counts: Vec<i64> = res.iter().map(|r| r.n_voters).collect();
    let covariance = if refine {
        let flat: Vec<f64> = res
            .iter()
            .flat_map(|r| {
                let c = r.covariance.unwrap_or([[f64::NAN; 2]; 2]);
                [c[0][0], c[0][1], c[1][0], c[1][1]]
            })
            .collect();
        Some(flat.into_pyarray(py).reshape([b, k, 2, 2])?)
    } else {
        None
    };
    Ok((
        kps.into_pyarray(py).reshape([b, k, 2])?,
        scores.into_pyarray(py).reshape([b, k])?,
        counts.into_pyarray(py).reshape([b, k])?,
        covariance,
    ))
}
