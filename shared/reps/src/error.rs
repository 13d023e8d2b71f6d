//! Errors of the REPS crate.
//!
//! Every failure that can be caused by data (wrong lengths, non-finite values, matrices that are
//! not positive definite) is reported as a [`RepsError`]; nothing in the crate panics on data.

use thiserror::Error;

/// Everything that can go wrong when building features/policies or running a REPS update.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RepsError {
    /// A vector or matrix had the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    DimensionMismatch {
        /// What was being checked.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A dimension exceeded what the pipeline's fixed-size messages can carry.
    #[error("{what} = {got} exceeds the limit {limit}")]
    TooLarge {
        /// Which dimension.
        what: &'static str,
        /// The limit.
        limit: usize,
        /// The requested value.
        got: usize,
    },
    /// A value that must be finite was NaN or infinite.
    #[error("{what} at index {index} is not finite ({value})")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
        /// Index (sample or entry) of the offending value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A parameter was outside its valid range.
    #[error("invalid {what}: {reason}")]
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// A matrix that must be symmetric positive definite is not.
    #[error("{what} is not symmetric positive definite")]
    NotPositiveDefinite {
        /// Which matrix.
        what: &'static str,
    },
    /// A REPS update was asked for with no samples.
    #[error("no samples")]
    NoSamples,
    /// Fewer context samples than feature centres were requested.
    #[error("cannot draw {requested} distinct centres from {available} context samples")]
    TooFewContexts {
        /// Requested number of centres M.
        requested: usize,
        /// Number of available context samples.
        available: usize,
    },
    /// An eigendecomposition used by the covariance floor failed.
    #[error("eigendecomposition failed in {what}")]
    Eigen {
        /// Where.
        what: &'static str,
    },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, RepsError>;

/// Checks that every entry of `v` is finite.
pub(crate) fn check_finite(what: &'static str, v: &[f64]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => Err(RepsError::NonFinite { what, index, value: v[index] }),
    }
}

/// Checks that `got == expected`.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got { Ok(()) } else { Err(RepsError::DimensionMismatch { what, expected, got }) }
}
