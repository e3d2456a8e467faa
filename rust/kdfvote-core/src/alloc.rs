//! Fallible buffers: a vector that a caller's argument makes large is reserved with
//! [`try_vec`], so a machine without the memory gets an error naming that argument instead of
//! the abort of `Vec::with_capacity`. The error is [`AllocError`]; each error type of the crate
//! (`VoteError`, `RenderError`) converts it, so `?` works in either.

use std::fmt;

/// An allocation of `bytes` bytes that the argument `arg` asks for failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AllocError {
    pub arg: &'static str,
    pub bytes: usize,
}

impl fmt::Display for AllocError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let AllocError { arg, bytes } = self;
        write!(
            f,
            "{arg}: cannot allocate {:.1} MB; ask for less (a smaller {arg})",
            *bytes as f64 / 1e6
        )
    }
}

impl std::error::Error for AllocError {}

/// An empty Vec with room for `n` items, or an error naming `arg` when the memory is not there.
pub fn try_vec<T>(n: usize, arg: &'static str) -> Result<Vec<T>, AllocError> {
    let mut v = Vec::new();
    let bytes = n.saturating_mul(std::mem::size_of::<T>());
    v.try_reserve_exact(n)
        .map_err(|_| AllocError { arg, bytes })?;
    Ok(v)
}

/// A Vec of `n` copies of `T::default()` (zeros for numbers), allocated as [`try_vec`] does.
pub fn try_zeroed<T: Copy + Default>(n: usize, arg: &'static str) -> Result<Vec<T>, AllocError> {
    let mut v = try_vec(n, arg)?;
    v.resize(n, T::default());
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_impossible_allocation_is_an_error_naming_its_argument() {
        let e = try_vec::<f32>(usize::MAX / 2, "width").unwrap_err();
        assert_eq!(e.arg, "width");
        assert_eq!(e.bytes, (usize::MAX / 2).saturating_mul(4));
        assert!(try_zeroed::<u64>(usize::MAX / 4, "n_triplets").is_err());
        assert_eq!(try_zeroed::<i32>(5, "width").unwrap(), vec![0; 5]);
        let v = try_vec::<u8>(7, "x").unwrap();
        assert!(v.is_empty() && v.capacity() >= 7);
    }
}
