//! Relabelling: one real throw's outcome at any other context.
//!
//! The hit point p_hit and the release speed v0 of a throw depend only on the executed ω (and
//! the option's base), never on the context s, which enters the outcome only through the goal
//! p_goal(s) = (s, h(s)). So the context-free part c = (p_hit, v0) of one real throw gives the
//! outcome it would have had at any context s′:
//!
//! o′(s′) = (Δp′, v0),  Δp′ = ‖p_goal(s′) − p_hit‖₂,
//!
//! and the same ω thrown at s′ would have produced exactly o′ (the physics is deterministic
//! given the executed ω). This is the outcome relabelling of the authors' follow-up (Pinsler et
//! al., ICRA 2019, "Factored contextual policy search with Bayesian optimization"): every real
//! throw becomes a sample (s′, ω, R(o′(s′))) at every context s′, scored by whatever scores
//! outcomes (the true reward here, the preference model's R̄(o′) in the pipeline).

use serde::{Deserialize, Serialize};

use crate::error::{BallError, finite};
use crate::params::BallParams;
use crate::throw::Throw;

/// The context-free part of a throw's outcome: where the ball hit and how fast it was released.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContextFreeOutcome {
    /// Hit point p_hit (m).
    pub p_hit: [f64; 2],
    /// Release speed v0 = ‖ṗ‖ (m/s).
    pub v0: f64,
}

impl ContextFreeOutcome {
    /// Checks that every entry is finite (and v0 ≥ 0): the type is also built from messages.
    pub fn new(p_hit: [f64; 2], v0: f64) -> Result<Self, BallError> {
        finite("p_hit.x", p_hit[0])?;
        finite("p_hit.z", p_hit[1])?;
        finite("v0", v0)?;
        if v0 < 0.0 {
            return Err(BallError::InvalidParameter { name: "v0", reason: format!("must be >= 0, got {v0}") });
        }
        Ok(Self { p_hit, v0 })
    }

    /// The context-free part of a simulated throw.
    pub fn of_throw(t: &Throw) -> Self {
        Self { p_hit: t.hit, v0: t.release_velocity[0].hypot(t.release_velocity[1]) }
    }

    /// The outcome o′ = (‖p_goal(s′) − p_hit‖₂, v0) at context s′ (m).
    pub fn outcome_at(&self, params: &BallParams, context: f64) -> Result<[f64; 2], BallError> {
        finite("context", context)?;
        let g = params.goal(context);
        Ok([(g[0] - self.p_hit[0]).hypot(g[1] - self.p_hit[1]), self.v0])
    }
}

