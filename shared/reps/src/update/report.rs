//! What one REPS update reports ([`RepsReport`]): the new policy, the dual's solution (η, ν) in
//! reward and normalised units, KL(p‖q), the effective sample size, entropies and which of the
//! corrections, bounds and floors acted.

use crate::policy::LinearGaussianPolicy;

/// Result of one REPS update.
#[derive(Debug, Clone, PartialEq)]
pub struct RepsReport<F> {
    /// The updated policy.
    pub policy: LinearGaussianPolicy<F>,
    /// Temperature η in reward units.
    pub eta: f64,
    /// η in normalised-reward units (rewards with unit standard deviation).
    pub eta_normalized: f64,
    /// Value-function weights ν in reward units (one per value feature).
    pub nu: Vec<f64>,
    /// ν in normalised-reward units.
    pub nu_normalized: Vec<f64>,
    /// KL(p‖q) = Σ p_i log(N p_i) of the sample weights used (≤ ε).
    pub kl: f64,
    /// Whether the KL bound is active, ε (1 − `kl_tolerance`) ≤ KL ≤ ε. False when all rewards
    /// are equal, or when ε is larger than the KL any feasible p can reach (KL ≤ log N, and the
    /// context-feature constraint may bound it further: with N ≤ K + 1 samples in general
    /// position p is pinned to uniform); the solver then stops at small η with KL < ε.
    pub kl_bound_active: bool,
    /// The dual g(η, ν) at the solution, in reward units.
    pub dual: f64,
    /// Max-norm of the ν-gradient of the dual at the solution (feature-match residual).
    pub feature_residual: f64,
    /// Effective sample size 1 / Σ p_i².
    pub effective_sample_size: f64,
    /// Entropy of the new policy's π(·|s) (nats).
    pub entropy: f64,
    /// Entropy of the policy before the update.
    pub previous_entropy: f64,
    /// Normalised sample weights p_i (Σ p_i = 1).
    pub weights: Vec<f64>,
    /// Mean of the rewards (normalisation offset).
    pub reward_mean: f64,
    /// Standard deviation of the rewards (normalisation scale; 1 if all rewards are equal).
    pub reward_scale: f64,
    /// The covariance correction factor c used.
    pub covariance_correction: f64,
    /// Whether a covariance floor raised Σ_ω.
    pub covariance_floor_active: bool,
    /// Whether the entropy bound (`max_entropy_decrease`) scaled Σ_ω up.
    pub entropy_bound_active: bool,
    /// Outer (η) iterations.
    pub outer_iterations: usize,
    /// Total inner Newton iterations.
    pub inner_iterations: usize,
}
