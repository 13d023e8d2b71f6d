//! The ball-throwing task of Pinsler et al. (ICRA 2018): arm kinematics, ballistic flight over
//! the landscape, outcome, true reward, and the reward ceiling.
//!
//! A pure library (no IPC). All constants are in [`BallParams`] with the docs/TASKS.md defaults.
//!
//! * [`kinematics`]: 3-link planar arm, `p = p_base + Σ l_i (cos θ_i, sin θ_i)`, `ṗ = J q̇`,
//!   inverse kinematics.
//! * [`flight`]: ballistic flight to the first crossing `z ≤ h(x)`, found by certified
//!   stepping plus Newton (never skips a crossing).
//! * [`throw`](mod@throw): ω → [`Throw`] (release, landing, outcome `(Δp, v0)`,
//!   `R = −Δp − c1 v0² + c2`), with and without execution noise.
//! * [`relabel`]: the context-free part (p_hit, v0) of a throw ([`ContextFreeOutcome`]) and
//!   its outcome at any other context.
//! * [`ceiling`]: best achievable reward per (context, option), [`CeilingTable`], correct option.
//!
//! Units: metres, seconds, radians.

// `!(x > 0.0)` is used on purpose: it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod ceiling;
pub mod error;
pub mod flight;
pub mod kinematics;
pub mod params;
pub mod relabel;
pub mod throw;

pub use ceiling::{
    CeilingSettings, CeilingSolution, CeilingTable, ceiling_switch_point, solve_ceiling,
};
pub use error::BallError;
pub use flight::{Flight, Landing, fly};
pub use kinematics::{
    Redundancy, end_effector_velocity, forward_kinematics, inverse_kinematics, jacobian,
    link_angles, release_state,
};
pub use relabel::ContextFreeOutcome;
pub use params::{BallOption, BallParams, Landscape, SineTerm};
pub use throw::{NoisyThrow, Throw, outcome, throw, throw_from_release, throw_noisy, true_reward};
