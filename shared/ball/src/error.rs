//! Errors of the ball-throwing crate.

use thiserror::Error;

/// Everything that can go wrong when a caller hands this crate bad input.
///
/// The simulation itself never fails on valid, finite input: every throw lands somewhere.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BallError {
    /// An option index other than 0 (left base) or 1 (right base).
    #[error("option index {0} is not a ball-throwing option (0 = left base, 1 = right base)")]
    InvalidOption(usize),
    /// A NaN or infinite number where a finite one is required.
    #[error("{what} must be finite, got {value}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A parameter outside its admissible range.
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        /// Parameter name as in [`crate::BallParams`].
        name: &'static str,
        /// Human-readable reason.
        reason: String,
    },
    /// The requested release point is out of the arm's reach.
    #[error(
        "point at distance {distance} m from the base is outside the arm's reach [{min}, {max}] m"
    )]
    Unreachable {
        /// Distance of the point from the arm base (m).
        distance: f64,
        /// Smallest reachable distance (m).
        min: f64,
        /// Largest reachable distance (m).
        max: f64,
    },
    /// The Jacobian is singular at the chosen configuration, so not every end-effector
    /// velocity can be produced.
    #[error("Jacobian is singular at q = {q:?} (det(J Jᵀ) = {det})")]
    SingularJacobian {
        /// The joint angles (rad).
        q: [f64; 3],
        /// det(J Jᵀ) (m⁴).
        det: f64,
    },
    /// Inverse kinematics did not reproduce the target.
    #[error("inverse kinematics failed: residual {residual} m")]
    IkFailed {
        /// Distance between the target and the forward kinematics of the solution (m).
        residual: f64,
    },
    /// The ceiling search found no throw that hits the goal.
    #[error("no unblocked throw hits the goal at context {context} from option {option}")]
    NoFeasibleThrow {
        /// The context s (m).
        context: f64,
        /// The option index.
        option: usize,
    },
    /// A ceiling table needs at least two contexts.
    #[error("a ceiling table needs at least 2 contexts, got {0}")]
    TooFewContexts(usize),
}

/// Checks that `value` is finite.
pub(crate) fn finite(what: &'static str, value: f64) -> Result<f64, BallError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(BallError::NonFinite { what, value })
    }
}
