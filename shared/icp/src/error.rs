//! Errors of the crate: one enum, [`IcpError`], for every fallible entry point.
//!
//! Inputs are validated (finite coordinates, matching lengths, parameter ranges) and reported
//! here instead of panicking.

/// Every error this crate returns.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IcpError {
    /// A cloud (or a selection of it) that must hold points holds none.
    #[error("empty point cloud")]
    EmptyCloud,
    /// A coordinate or normal component is NaN or infinite.
    #[error("non-finite value at point {0}")]
    NonFinite(usize),
    /// A flat `x y z x y z …` buffer whose length is not a multiple of 3.
    #[error("flat xyz buffer length {0} is not a multiple of 3")]
    BadFlatLength(usize),
    /// Two sequences that must have the same length do not.
    #[error("{what}: expected length {expected}, got {got}")]
    LengthMismatch {
        /// What was being compared.
        what: &'static str,
        /// The required length.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A parameter outside its documented range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// Why it was rejected.
        reason: String,
    },
    /// Point-to-plane ICP (or an operation needing normals) on a cloud without normals.
    #[error("the cloud has no normals (point-to-plane ICP needs target normals)")]
    MissingNormals,
    /// Fewer inlier correspondences than the solver needs.
    #[error("too few inlier correspondences: {found} < {required}")]
    TooFewCorrespondences {
        /// Inliers found.
        found: usize,
        /// Inliers required.
        required: usize,
    },
    /// Fewer points than an operation needs (e.g. k-NN normals with k ≥ 3).
    #[error("too few points: {found} < {required}")]
    TooFewPoints {
        /// Points available.
        found: usize,
        /// Points required.
        required: usize,
    },
    /// A grasp type index outside the database's range.
    #[error("grasp type {grasp_type} out of range (the database has {num_types} types)")]
    BadGraspType {
        /// The index given.
        grasp_type: usize,
        /// The database's number of grasp types K.
        num_types: usize,
    },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, IcpError>;

/// Checks that `value` lies in `(0, ∞)` (and is finite unless `allow_inf`).
pub(crate) fn check_positive(name: &'static str, value: f64, allow_inf: bool) -> Result<()> {
    let ok = value > 0.0 && (allow_inf || value.is_finite()) && !value.is_nan();
    if ok {
        Ok(())
    } else {
        Err(IcpError::InvalidParameter {
            name,
            reason: format!("must be > 0{}, got {value}", if allow_inf { "" } else { " and finite" }),
        })
    }
}
