//! The one place core errors become Python exceptions, and the one helper every binding uses to
//! run core work with the GIL released.

use kdfvote_core::render::error::RenderError;
use kdfvote_core::VoteError;
use pyo3::exceptions::{PyIndexError, PyMemoryError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;

/// An error of the core: the votes' or the renderer's.
pub enum CoreError {
    Vote(VoteError),
    Render(RenderError),
}

impl From<VoteError> for CoreError {
    fn from(e: VoteError) -> Self {
        CoreError::Vote(e)
    }
}

impl From<RenderError> for CoreError {
    fn from(e: RenderError) -> Self {
        CoreError::Render(e)
    }
}

impl From<CoreError> for PyErr {
    fn from(e: CoreError) -> PyErr {
        match e {
            CoreError::Vote(e) => {
                let msg = e.to_string();
                match e {
                    VoteError::IndexOutOfRange { .. } => PyIndexError::new_err(msg),
                    VoteError::ThreadPool(_) => PyRuntimeError::new_err(msg),
                    VoteError::OutOfMemory { .. } => PyMemoryError::new_err(msg),
                    VoteError::Shape { .. }
                    | VoteError::Parameter { .. }
                    | VoteError::InvalidDistance { .. }
                    | VoteError::EmptyMask { .. } => PyValueError::new_err(msg),
                }
            }
            CoreError::Render(e) => {
                let msg = e.to_string();
                match e {
                    RenderError::OutOfMemory { .. } => PyMemoryError::new_err(msg),
                    RenderError::Shape { .. } | RenderError::Parameter { .. } => {
                        PyValueError::new_err(msg)
                    }
                }
            }
        }
    }
}

/// Run `f` on a pool of `num_threads` threads with the GIL released. The pool is looked up while
/// the GIL is held, so a Python `fork()` never finds the pool registry locked.
pub fn run_detached<T: Send, E: Send>(
    py: Python<'_>,
    num_threads: Option<usize>,
    f: impl FnOnce() -> Result<T, E> + Send,
) -> PyResult<T>
where
    CoreError: From<E>,
{
    let pool = kdfvote_core::parallel::pool(num_threads).map_err(CoreError::Vote)?;
    py.detach(|| pool.install(f))
        .map_err(|e| CoreError::from(e).into())
}
