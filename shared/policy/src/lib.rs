//! The lower-level policies as the pipeline passes them around: their wire format ([`wire`]:
//! a [`prefhrl_reps::LinearGaussianPolicy`] in a `PolicySet` message and back, with the
//! capacities of both checked at compile time) and the initial policies of a run ([`initial`]).
//!
//! The learner publishes policies, gating reads them: both use this crate, so neither process
//! crate depends on the other.

pub mod ballistic;
pub mod initial;
pub mod surrogate;
pub mod tabulated;
pub mod wire;

pub use initial::{grasp_initial_policies, initial_policies};

use prefhrl_grasp::GraspType;

/// Why a run's initial policies cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A grasp type has no demonstrations to start its policy from.
    #[error("no demonstrations of the {0:?} grasp type (grasp.demonstrations_per_type = 0?)")]
    NoDemonstrations(GraspType),
    /// The features or the policy could not be built.
    #[error(transparent)]
    Reps(#[from] prefhrl_reps::RepsError),
}
