//! The votes' error type: each variant names the argument at fault so that bindings can turn it
//! into a precise exception. (The renderer has its own, `render::error::RenderError`.)

use crate::alloc::AllocError;
use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum VoteError {
    /// An array's length or shape does not match what the other arguments imply.
    Shape {
        arg: &'static str,
        expected: String,
        got: String,
    },
    /// A scalar parameter is out of its valid range.
    Parameter {
        arg: &'static str,
        expected: &'static str,
        got: String,
    },
    /// A distance that is NaN, infinite or negative.
    InvalidDistance {
        arg: &'static str,
        index: Vec<usize>,
        value: f64,
    },
    /// A mask with no object pixel.
    EmptyMask { batch_index: usize },
    /// An index (e.g. in a triplet) outside the array it points into.
    IndexOutOfRange {
        arg: &'static str,
        index: i64,
        len: usize,
    },
    /// The thread pool could not be created.
    ThreadPool(String),
    /// An allocation of `bytes` bytes that the argument `arg` asks for failed.
    OutOfMemory { arg: &'static str, bytes: usize },
}

impl fmt::Display for VoteError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            VoteError::Shape { arg, expected, got } => {
                write!(f, "{arg}: expected {expected}, got {got}")
            }
            VoteError::Parameter { arg, expected, got } => {
                write!(f, "{arg}: expected {expected}, got {got}")
            }
            VoteError::InvalidDistance { arg, index, value } => write!(
                f,
                "{arg}: distances must be finite and >= 0, found {value} at index {index:?}"
            ),
            VoteError::EmptyMask { batch_index } => write!(
                f,
                "mask: expected at least one nonzero (object) pixel, mask {batch_index} is empty"
            ),
            VoteError::IndexOutOfRange { arg, index, len } => {
                write!(f, "{arg}: index {index} out of range for {len} points")
            }
            VoteError::ThreadPool(msg) => write!(f, "num_threads: cannot start thread pool: {msg}"),
            VoteError::OutOfMemory { arg, bytes } => AllocError { arg, bytes: *bytes }.fmt(f),
        }
    }
}

impl std::error::Error for VoteError {}

impl From<AllocError> for VoteError {
    fn from(AllocError { arg, bytes }: AllocError) -> Self {
        VoteError::OutOfMemory { arg, bytes }
    }
}
