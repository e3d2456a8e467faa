//! Arguments converted strictly, with errors that name the argument.
//!
//! - Array-likes: a wrong number of dimensions is a `ValueError` stating the expected and the
//!   given shape; data of the wrong kind a `TypeError` (numpy's own messages, e.g.
//!   "'ndarray' object is not an instance of 'ndarray'", name nothing). Nothing is coerced: an
//!   integer array (triplets) must hold integers, not floats (numpy would truncate them), and a
//!   real array integers or floats, not complex numbers (numpy would drop the imaginary part),
//!   bools, strings or objects (numpy turns `None` into NaN).
//! - Scalars: an integer is a Python or NumPy integer (not a bool, not a float); a real number
//!   is a `numbers.Real` (not a bool, not a complex number).
//! - Distances (radii) are finite and >= 0, as the vote's fields are.

use kdfvote_core::alloc::try_vec;
use kdfvote_core::Point;
use numpy::PyArrayMethods;
use numpy::{AllowTypeChange, Element, IntoPyArray, PyArray2, PyArrayLike1, PyArrayLike2};
use pyo3::exceptions::{PyMemoryError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBool;

/// The element types an array-like argument converts to, and the numpy dtype kinds each accepts
/// (`i` signed, `u` unsigned integers, `f` floats): no other kind is cast.
pub trait Strict {
    const KINDS: &'static str;
    const WHAT: &'static str;
}

impl Strict for f64 {
    const KINDS: &'static str = "iuf";
    const WHAT: &'static str = "real numbers";
}

impl Strict for i64 {
    const KINDS: &'static str = "iu";
    const WHAT: &'static str = "integers";
}

/// `numpy.asarray(obj)`, when numpy can make an array of it at all.
fn as_array<'py>(obj: &Bound<'py, PyAny>) -> Option<Bound<'py, PyAny>> {
    obj.py()
        .import("numpy")
        .ok()?
        .call_method1("asarray", (obj,))
        .ok()
}

/// `numpy.asarray(obj)`'s ndim and shape.
fn ndim_and_shape(obj: &Bound<'_, PyAny>) -> Option<(usize, String)> {
    let a = as_array(obj)?;
    let ndim: usize = a.getattr("ndim").ok()?.extract().ok()?;
    let shape = a.getattr("shape").ok()?.str().ok()?.to_string();
    Some((ndim, shape))
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// A `TypeError` when numpy makes an array of `obj` whose dtype is not one of `T::KINDS`.
fn check_kind<T: Strict>(obj: &Bound<'_, PyAny>, arg: &str, want: &str) -> PyResult<()> {
    let Some(a) = as_array(obj) else {
        return Ok(()); // not an array at all: the conversion below says so
    };
    let dtype = a.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if kind.chars().all(|k| T::KINDS.contains(k)) {
        return Ok(());
    }
    Err(PyTypeError::new_err(format!(
        "{arg}: expected an array-like of {} of shape {want}, got dtype {}",
        T::WHAT,
        dtype.str()?
    )))
}

fn conversion_error<T: Strict>(
    obj: &Bound<'_, PyAny>,
    arg: &str,
    ndim: usize,
    want: &str,
    err: PyErr,
) -> PyErr {
    match ndim_and_shape(obj) {
        Some((got, shape)) if got != ndim => {
            PyValueError::new_err(format!("{arg}: expected shape {want}, got shape {shape}"))
        }
        _ => {
            let e = PyTypeError::new_err(format!(
                "{arg}: expected an array-like of {} of shape {want}, got {}",
                T::WHAT,
                type_name(obj)
            ));
            e.set_cause(obj.py(), Some(err));
            e
        }
    }
}

/// A 2-D array-like of `T` (integer, or for `f64` also float, dtypes; any strides).
pub fn array_like2<'py, T>(
    obj: &Bound<'py, PyAny>,
    arg: &str,
    want: &str,
) -> PyResult<PyArrayLike2<'py, T, AllowTypeChange>>
where
    T: Element + Strict + 'py,
    for<'a> Vec<T>: FromPyObject<'a, 'py>,
{
    check_kind::<T>(obj, arg, want)?;
    obj.extract()
        .map_err(|e| conversion_error::<T>(obj, arg, 2, want, e))
}

/// A 1-D array-like of `T` (integer, or for `f64` also float, dtypes; any strides).
pub fn array_like1<'py, T>(
    obj: &Bound<'py, PyAny>,
    arg: &str,
    want: &str,
) -> PyResult<PyArrayLike1<'py, T, AllowTypeChange>>
where
    T: Element + Strict + 'py,
    for<'a> Vec<T>: FromPyObject<'a, 'py>,
{
    check_kind::<T>(obj, arg, want)?;
    obj.extract()
        .map_err(|e| conversion_error::<T>(obj, arg, 1, want, e))
}

/// `ValueError` unless every distance is finite and >= 0 (names the first bad one).
pub fn distances(values: &[f64], arg: &str) -> PyResult<()> {
    match values.iter().position(|d| !(d.is_finite() && *d >= 0.0)) {
        None => Ok(()),
        Some(i) => Err(PyValueError::new_err(format!(
            "{arg}: expected finite distances >= 0, found {} at index {i}",
            values[i]
        ))),
    }
}

/// True for Python's and NumPy's bools (an `int` to Python, but never a count here).
fn is_bool(obj: &Bound<'_, PyAny>) -> bool {
    obj.is_instance_of::<PyBool>() || type_name(obj) == "bool" || type_name(obj) == "bool_"
}

/// `isinstance(obj, numbers.<abc>)`.
fn is_number(obj: &Bound<'_, PyAny>, abc: &str) -> PyResult<bool> {
    obj.is_instance(&obj.py().import("numbers")?.getattr(abc)?)
}

/// A real number argument: a `numbers.Real`, not a bool (`TypeError` naming it otherwise; PyO3's
/// own conversion takes bools and NumPy's complex numbers, dropping the imaginary part).
pub fn real(obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<f64> {
    if is_bool(obj) || !is_number(obj, "Real")? {
        return Err(PyTypeError::new_err(format!(
            "{arg}: expected a real number, got {}",
            type_name(obj)
        )));
    }
    obj.extract::<f64>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{arg}: expected a real number, got {}",
            type_name(obj)
        ))
    })
}

/// None or a real number.
pub fn optional_real(obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<Option<f64>> {
    if obj.is_none() {
        return Ok(None);
    }
    real(obj, arg).map(Some)
}

/// A non-negative integer argument that fits a `T` (`u64`, `usize`): a `numbers.Integral`, not a
/// bool or a float (`TypeError`), in range (`ValueError`, instead of PyO3's bare
/// `OverflowError`).
pub fn integer<'py, T>(obj: &Bound<'py, PyAny>, arg: &str) -> PyResult<T>
where
    T: for<'a> FromPyObject<'a, 'py>,
{
    if is_bool(obj) || !is_number(obj, "Integral")? {
        return Err(PyTypeError::new_err(format!(
            "{arg}: expected an integer >= 0, got {}",
            type_name(obj)
        )));
    }
    obj.extract::<T>().map_err(|_| {
        let shown = obj
            .repr()
            .map(|r| r.to_string())
            .unwrap_or_else(|_| "?".into());
        PyValueError::new_err(format!(
            "{arg}: expected an integer >= 0 that fits {} bits, got {shown}",
            8 * std::mem::size_of::<T>()
        ))
    })
}

/// `num_threads`: None or a non-negative integer that fits a `usize` (an error naming it
/// otherwise); the core checks the range.
pub fn threads(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<usize>> {
    match obj {
        None => Ok(None),
        Some(o) if o.is_none() => Ok(None),
        Some(o) => {
            if is_bool(o) || !is_number(o, "Integral")? {
                return Err(PyTypeError::new_err(format!(
                    "num_threads: expected None or an integer >= 1, got {}",
                    type_name(o)
                )));
            }
            o.extract::<usize>().map(Some).map_err(|_| {
                let shown = o
                    .repr()
                    .map(|r| r.to_string())
                    .unwrap_or_else(|_| "?".into());
                PyValueError::new_err(format!(
                    "num_threads: expected None or an integer >= 1, got {shown}"
                ))
            })
        }
    }
}

/// Rows of an (N, C) array as `[T; C]` values, in a buffer that fails with a `MemoryError`
/// naming `arg` instead of aborting when the memory is not there.
pub fn rows<T: Element + Copy, const C: usize>(
    arr: &PyArrayLike2<'_, T, AllowTypeChange>,
    arg: &'static str,
) -> PyResult<Vec<[T; C]>> {
    let a = arr.as_array();
    let mut out: Vec<[T; C]> = try_vec(a.nrows(), arg).map_err(memory_error)?;
    out.extend(a.rows().into_iter().map(|r| std::array::from_fn(|j| r[j])));
    Ok(out)
}

/// (N, 2) points as a NumPy array, through a buffer that fails as [`rows`] does.
pub fn points_to_numpy<'py>(
    py: Python<'py>,
    points: Vec<Point>,
    arg: &'static str,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let n = points.len();
    let mut flat: Vec<f64> = try_vec(2 * n, arg).map_err(memory_error)?;
    flat.extend(points.into_iter().flatten());
    flat.into_pyarray(py).reshape([n, 2])
}

fn memory_error(e: kdfvote_core::alloc::AllocError) -> PyErr {
    PyMemoryError::new_err(e.to_string())
}
