//! Typed errors of the preference GP.

/// Everything that can go wrong when building, fitting or querying a [`crate::PreferenceGp`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PrefGpError {
    /// The outcome space must have at least one dimension.
    #[error("the outcome dimension must be at least 1")]
    ZeroDimension,
    /// An outcome (or query point) has the wrong number of components.
    #[error("outcome has {got} components, expected {expected}")]
    DimensionMismatch {
        /// The model's outcome dimension `D`.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// An outcome component is NaN or infinite.
    #[error("outcome component {component} is not finite ({value})")]
    NonFiniteOutcome {
        /// Index of the offending component.
        component: usize,
        /// Its value.
        value: f64,
    },
    /// A preference or query refers to an outcome index that does not exist.
    #[error("outcome index {index} is out of range: only {count} outcomes exist")]
    UnknownOutcome {
        /// The index that was passed.
        index: usize,
        /// Number of outcomes in the model.
        count: usize,
    },
    /// A preference (or query pair) compares an outcome with itself.
    #[error("outcome {index} cannot be compared with itself")]
    SelfPair {
        /// The repeated index.
        index: usize,
    },
    /// A hyper-parameter is not finite and strictly positive.
    #[error("hyper-parameter {name} = {value} must be finite and > 0")]
    InvalidHyper {
        /// Which hyper-parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The number of length-scales differs from the outcome dimension.
    #[error("{got} length-scales given for outcome dimension {expected}")]
    LengthscaleCount {
        /// The outcome dimension `D`.
        expected: usize,
        /// Number of length-scales passed.
        got: usize,
    },
    /// Preferences were added after the last [`crate::PreferenceGp::fit`]; the operation needs
    /// the current posterior.
    #[error("{pending} preference(s) were added since the last fit: call fit() first")]
    Stale {
        /// Preferences not yet included in the posterior.
        pending: usize,
    },
    /// The Cholesky factorisation of `B = I + Λ^½ C Λ^½` failed even after jitter escalation
    /// (only possible with non-finite or astronomically scaled inputs).
    #[error("Cholesky factorisation of B failed (size {size}) even with jitter {jitter:e}")]
    Factorization {
        /// Matrix size.
        size: usize,
        /// Largest jitter tried.
        jitter: f64,
    },
    /// A non-finite value appeared in the Newton iteration or the evidence.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// An option is out of its valid range.
    #[error("invalid option: {0}")]
    InvalidOption(&'static str),
}
