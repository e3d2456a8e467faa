//! The renderer's error type: each variant names the argument at fault, so that bindings can
//! turn it into a precise exception (the messages read as the votes' do).

use crate::alloc::AllocError;
use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum RenderError {
    /// An array's length or shape does not match what the other arguments imply.
    Shape {
        arg: &'static str,
        expected: String,
        got: String,
    },
    /// A value out of its valid range (a size, a setting, a NaN, an index).
    Parameter {
        arg: &'static str,
        expected: &'static str,
        got: String,
    },
    /// An allocation of `bytes` bytes that the argument `arg` asks for failed.
    OutOfMemory { arg: &'static str, bytes: usize },
}

impl RenderError {
    /// The argument at fault.
    pub fn arg(&self) -> &'static str {
        match self {
            RenderError::Shape { arg, .. }
            | RenderError::Parameter { arg, .. }
            | RenderError::OutOfMemory { arg, .. } => arg,
        }
    }
}

impl fmt::Display for RenderError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RenderError::Shape { arg, expected, got } => {
                write!(f, "{arg}: expected {expected}, got {got}")
            }
            RenderError::Parameter { arg, expected, got } => {
                write!(f, "{arg}: expected {expected}, got {got}")
            }
            RenderError::OutOfMemory { arg, bytes } => AllocError { arg, bytes: *bytes }.fmt(f),
        }
    }
}

impl std::error::Error for RenderError {}

impl From<AllocError> for RenderError {
    fn from(AllocError { arg, bytes }: AllocError) -> Self {
        RenderError::OutOfMemory { arg, bytes }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_argument() {
        let e = RenderError::Parameter {
            arg: "width",
            expected: "1 <= width <= 16384",
            got: "0".into(),
        };
        assert_eq!(e.to_string(), "width: expected 1 <= width <= 16384, got 0");
        let e: RenderError = AllocError {
            arg: "width",
            bytes: 3_000_000,
        }
        .into();
        assert_eq!(e.arg(), "width");
        assert_eq!(
            e.to_string(),
            "width: cannot allocate 3.0 MB; ask for less (a smaller width)"
        );
    }
}
