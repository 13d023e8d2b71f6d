//! A throw: ω → release state → flight → outcome and true reward.
//!
//! Outcome `o = (Δp, v0)` with `Δp = ‖p_goal − p_hit‖₂` (m), `p_goal = (s, h(s))`, and
//! `v0 = ‖ṗ‖` (m/s) at release. True reward `R = −Δp − c1 v0² + c2`.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{BallError, finite};
use crate::flight::{Landing, fly};
use crate::kinematics::release_state;
use crate::params::{BallOption, BallParams};

/// Everything about one throw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Throw {
    /// Release point (end effector) (m).
    pub release: [f64; 2],
    /// Release velocity ṗ = J(q) q̇ (m/s).
    pub release_velocity: [f64; 2],
    /// Landing point p_hit (m).
    pub hit: [f64; 2],
    /// Time of flight (s).
    pub flight_time: f64,
    /// Which landing rule applied.
    pub landing: Landing,
    /// Outcome (Δp, v0) (m, m/s).
    pub outcome: [f64; 2],
    /// True reward R = −Δp − c1 v0² + c2.
    pub true_reward: f64,
}

/// A noisy throw: the ω actually executed (commanded q̇ plus noise) and its throw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoisyThrow {
    /// Executed ω = (q, q̇ + ε), ε ~ N(0, σ² I₃).
    pub executed_omega: [f64; 6],
    /// The throw of the executed ω.
    pub throw: Throw,
}

/// Outcome `(Δp, v0)` of a ball landing at `hit` after release with `velocity`, context s.
pub fn outcome(params: &BallParams, hit: [f64; 2], velocity: [f64; 2], s: f64) -> [f64; 2] {
    let g = params.goal(s);
    [
        (g[0] - hit[0]).hypot(g[1] - hit[1]),
        velocity[0].hypot(velocity[1]),
    ]
}

/// True reward `R = −Δp − c1 v0² + c2` of an outcome `[Δp, v0]`.
pub fn true_reward(params: &BallParams, outcome: [f64; 2]) -> f64 {
    -outcome[0] - params.c1 * outcome[1] * outcome[1] + params.c2
}

/// Throw from an explicit release state (m, m/s) — the arm left out. Used by the ceiling
/// search; [`throw`] is this after forward kinematics.
pub fn throw_from_release(
    params: &BallParams,
    release: [f64; 2],
    velocity: [f64; 2],
    s: f64,
) -> Result<Throw, BallError> {
    for (what, x) in [
        ("release.x", release[0]),
        ("release.z", release[1]),
        ("velocity.x", velocity[0]),
        ("velocity.z", velocity[1]),
        ("context", s),
    ] {
        finite(what, x)?;
    }
    let flight = fly(params, release, velocity);
    let o = outcome(params, flight.hit, velocity, s);
    Ok(Throw {
        release,
        release_velocity: velocity,
        hit: flight.hit,
        flight_time: flight.time,
        landing: flight.landing,
        outcome: o,
        true_reward: true_reward(params, o),
    })
}

/// Noise-free throw of ω = (q1, q2, q3, q̇1, q̇2, q̇3) (rad, rad/s) from `option`'s base at
/// context s (m).
pub fn throw(
    params: &BallParams,
    option: BallOption,
    omega: &[f64; 6],
    s: f64,
) -> Result<Throw, BallError> {
    for &w in omega {
        finite("omega", w)?;
    }
    let (p, v) = release_state(params, option, omega);
    throw_from_release(params, p, v, s)
}

/// Throw with execution noise: each commanded joint velocity gets independent
/// `N(0, qdot_noise_std²)` noise before the (otherwise noise-free) throw.
pub fn throw_noisy<R: Rng + ?Sized>(
    params: &BallParams,
    option: BallOption,
    omega: &[f64; 6],
    s: f64,
    rng: &mut R,
) -> Result<NoisyThrow, BallError> {
    let sigma = params.qdot_noise_std;
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(BallError::InvalidParameter {
            name: "qdot_noise_std",
            reason: format!("must be finite and >= 0, got {sigma}"),
        });
    }
    let mut executed = *omega;
    for w in executed.iter_mut().skip(3) {
        let e: f64 = StandardNormal.sample(rng);
        *w += sigma * e;
    }
    Ok(NoisyThrow {
        executed_omega: executed,
        throw: throw(params, option, &executed, s)?,
    })
}
