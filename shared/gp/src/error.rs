//! Typed errors of the crate.
//!
//! Every fallible operation that depends on caller data returns [`GpError`]; nothing derived
//! from input data is `unwrap()`ed.

use crate::optimize::OptimizeError;

/// Errors of GP regression, factorisation, hyper-parameter fitting and acquisition.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpError {
    /// A slice had the wrong length for the model's input dimension (or the data size).
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which argument was wrong.
        what: &'static str,
        /// Length required.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// An input or target was NaN or infinite.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which argument contained it.
        what: &'static str,
        /// Flat index of the offending value.
        index: usize,
    },
    /// A hyper-parameter was not a positive finite number.
    #[error("invalid hyper-parameter {name} = {value} (must be positive and finite)")]
    InvalidHyper {
        /// Parameter name (`sigma_f`, `sigma_n`, `lengthscale[d]`, ...).
        name: String,
        /// Offending value.
        value: f64,
    },
    /// `K + σ_n² I + jitter·I` could not be factorised even with the largest jitter tried.
    #[error("matrix not positive definite even with jitter {jitter:e}")]
    NotPositiveDefinite {
        /// Largest jitter tried (absolute, added to the diagonal).
        jitter: f64,
    },
    /// The operation needs at least one observation.
    #[error("the operation needs at least one training point")]
    EmptyData,
    /// An empty set of samples was given where at least one is needed.
    #[error("{what} must not be empty")]
    EmptyInput {
        /// Which argument was empty.
        what: &'static str,
    },
    /// Invalid option value.
    #[error("invalid option {name}: {reason}")]
    InvalidOption {
        /// Option name.
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// The optimiser rejected the problem.
    #[error("optimiser: {0}")]
    Optimize(#[from] OptimizeError),
    /// Every restart of the hyper-parameter fit failed.
    #[error("hyper-parameter fitting failed on all {restarts} restarts: {last}")]
    FitFailed {
        /// Number of restarts attempted.
        restarts: usize,
        /// Description of the last failure.
        last: String,
    },
}
