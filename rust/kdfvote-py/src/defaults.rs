//! The core's vote defaults and limits as module attributes of `kdfvote._core`
//! (`VOTE_DEFAULTS`, `MAX_TRIPLETS`, `MAX_THREADS`), so that a test holds
//! `kdfvote.voting.defaults`, where the Python side reads them, equal to them.

use kdfvote_core::input::MAX_TRIPLETS;
use kdfvote_core::parallel::MAX_THREADS;
use kdfvote_core::VoteParams;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Adds the constants to the module `m`.
pub fn add(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let d = VoteParams::default();
    let defaults = PyDict::new(m.py());
    defaults.set_item("n_voters", d.n_voters)?;
    defaults.set_item("n_triplets", d.n_triplets)?;
    defaults.set_item("threshold", d.threshold)?;
    defaults.set_item("seed", d.seed)?;
    m.add("VOTE_DEFAULTS", defaults)?;
    m.add("MAX_TRIPLETS", MAX_TRIPLETS)?;
    m.add("MAX_THREADS", MAX_THREADS)?;
    Ok(())
}
