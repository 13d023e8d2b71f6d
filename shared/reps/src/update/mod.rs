//! Contextual REPS (paper Sec. III-B.2, Eqs. 13–16) and the weighted maximum-likelihood policy
//! update, one concept per file:
//!
//! * the dual g(η, ν) of Eqs. 13–15, its evaluation at the
//!   normalised rewards and centred value features, KL(p‖q) (`dual.rs`);
//! * the value features φ(s) centred and whitened to their numerical rank (`whiten.rs`);
//! * the inner problem min_ν g(η, ν) by damped Newton (`inner.rs`);
//! * the outer problem, the temperature η with KL = ε, by bracketing and Illinois regula falsi
//!   or by safeguarded Newton on the profile's exact slope (`temperature.rs`);
//! * the weighted ML fit of W and Σ_ω (`weighted_ml.rs`) with its covariance bias correction
//!   (`correction.rs`), the entropy bound (`entropy.rs`) and the covariance floors
//!   (`floors.rs`);
//! * settings ([`RepsConfig`], `config.rs`), report ([`RepsReport`], `report.rs`), scratch
//!   ([`RepsWorkspace`], `workspace.rs`), sample checks and design matrices (`samples.rs`).
//!
//! # The dual
//!
//! Given samples {(s_i, ω_i, R_i)}_{i=1..N} with empirical distribution q_i = 1/N, REPS finds
//! the sample distribution p maximising the expected reward Σ p_i R_i (Eq. 13) subject to
//! KL(p‖q) ≤ ε (Eq. 14), the context-feature match Σ p_i φ(s_i) = φ̂ (Eq. 15, φ̂ = (1/N) Σ φ(s_i))
//! and normalisation. Its Lagrangian solution (Eq. 16) is p_i ∝ exp((R_i − νᵀφ(s_i)) / η), with
//! (η, ν) minimising the convex dual
//!
//! g(η, ν) = η ε + νᵀφ̂ + η log((1/N) Σ_i exp((R_i − νᵀφ(s_i)) / η)),  η > 0.
//!
//! Rewards are normalised first (r_i = (R_i − mean R)/std R), so ε and the tolerances mean the
//! same for any reward scale; η and ν are reported in the original reward units
//! (η = η_r · std R, ν = ν_r · std R). Value features: by default
//! ([`ValueFeatures::PolicyFeatures`]) the policy's own ψ(s) without the bias (the paper uses
//! the same ψ for Eq. 15 and the policy); [`ValueFeatures::BiasOnly`] gives episodic REPS.
//! KL ≤ ε holds exactly for the weights used (the outer search returns the bracket end with
//! KL ≤ ε).
//!
//! # Policy update
//!
//! With d_i = p_i: W = (ΨᵀDΨ + λJ)⁻¹ΨᵀDΩ (bias not shrunk), Σ_ω = Σ_i d_i r_i r_iᵀ / c, then
//! Σ_ω ← entropy bound (H(π_new) ≥ H(π_old) − γ, optional), then the floors Σ_ω ⪰ α Σ_old
//! (optional) and Σ_ω ⪰ diag(v). The file docs carry each formula.

mod config;
mod correction;
mod dual;
mod entropy;
mod exp;
mod floors;
mod inner;
mod report;
pub(crate) mod samples;
mod temperature;
mod weighted_ml;
mod whiten;
mod workspace;

/// Test data for the bit-equality tests of the vectorised loops: a xorshift64 stream of values
/// in [−0.5, 0.5) (no RNG crate, so the data never change with a dependency's version).
#[cfg(test)]
pub(crate) fn xorshift_values(mut state: u64) -> impl FnMut() -> f64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

pub use config::{CovarianceCorrection, EntropyBoundShape, RepsConfig, TemperatureSearch, ValueFeatures};
pub use dual::{kl_to_uniform, reps_dual};
pub use report::RepsReport;
pub use weighted_ml::fit_weighted_ml;
pub use workspace::RepsWorkspace;

use crate::error::Result;
use crate::features::FeatureMap;
use crate::policy::LinearGaussianPolicy;

use dual::{eval_weights, feature_mean, kl_of, normalize_rewards};
use samples::{fill_design, fill_design_given, validate_samples};
use temperature::{solve_temperature, solve_temperature_newton};
use weighted_ml::weighted_ml_core;
use whiten::{centre_value_features, whiten_value_features};

/// One rollout used by the REPS update: context s_i, parameters ω_i and (estimated) reward R_i.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Context s_i (length D_s).
    pub context: Vec<f64>,
    /// Lower-level policy parameters ω_i (length D_ω).
    pub omega: Vec<f64>,
    /// Reward R_i (in the paper R_{sω}, the reward model's estimate).
    pub reward: f64,
}

/// One contextual REPS update (allocating a fresh workspace). See the module docs.
pub fn reps_update<F: FeatureMap + Clone>(
    policy: &LinearGaussianPolicy<F>,
    samples: &[Sample],
    cfg: &RepsConfig,
) -> Result<RepsReport<F>> {
    reps_update_with(policy, samples, cfg, &mut RepsWorkspace::new())
}

/// One contextual REPS update using caller-provided scratch.
///
/// Steps: validate, normalise rewards, minimise the dual (η, ν), weights p_i ∝ exp(a_i/η),
/// weighted ML for W and Σ_ω with the covariance correction and floors (module docs).
pub fn reps_update_with<F: FeatureMap + Clone>(
    policy: &LinearGaussianPolicy<F>,
    samples: &[Sample],
    cfg: &RepsConfig,
    ws: &mut RepsWorkspace,
) -> Result<RepsReport<F>> {
    reps_update_design(policy, samples, None, cfg, ws)
}

/// [`reps_update_with`] with the design Ψ given: `psi` holds ψ(s_i) of the policy's features
/// for every sample, row-major N × F (a caller drawing many samples at a few contexts
/// evaluates ψ once per context). The same update, bit for bit, as [`reps_update_with`] when
/// `psi` is that design; an error if its length is not N · F.
pub fn reps_update_with_features<F: FeatureMap + Clone>(
    policy: &LinearGaussianPolicy<F>,
    samples: &[Sample],
    psi: &[f64],
    cfg: &RepsConfig,
    ws: &mut RepsWorkspace,
) -> Result<RepsReport<F>> {
    crate::error::check_len("design ψ (N × F)", samples.len() * policy.n_features(), psi.len())?;
    reps_update_design(policy, samples, Some(psi), cfg, ws)
}

fn reps_update_design<F: FeatureMap + Clone>(
    policy: &LinearGaussianPolicy<F>,
    samples: &[Sample],
    psi: Option<&[f64]>,
    cfg: &RepsConfig,
    ws: &mut RepsWorkspace,
) -> Result<RepsReport<F>> {
    cfg.validate()?;
    let features = policy.features();
    let ds = features.context_dim();
    let dw = policy.omega_dim();
    let f = features.n_features();
    validate_samples(samples, ds, dw)?;
    let n = samples.len();
    match psi {
        Some(psi) => fill_design_given(psi, samples, dw, ws),
        None => fill_design(features, samples, dw, ws),
    }

    // Normalised rewards.
    ws.r.resize(n, 0.0);
    let (reward_mean, reward_scale, all_equal) = normalize_rewards(samples, &mut ws.r);

    // Centred value features φ̃.
    let k = match cfg.value_features {
        ValueFeatures::PolicyFeatures => f - 1,
        ValueFeatures::BiasOnly => 0,
    };
    centre_value_features(n, f, k, ws);
    // Whitened value features z_i = Tᵀ φ̃_i (N × kw); the dual is solved in u with ν = T u.
    let kw = whiten_value_features(n, k, ws)?;
    // Their columns (kw × N), for the dual's evaluations.
    ws.phi_t.resize(n * kw, 0.0);
    for (i, row) in ws.phi.chunks_exact(kw.max(1)).enumerate() {
        for (j, x) in row.iter().enumerate() {
            ws.phi_t[j * n + i] = *x;
        }
    }
    for v in [&mut ws.a, &mut ws.p, &mut ws.p_trial, &mut ws.best_p] {
        v.resize(n, 0.0);
    }
    for v in [&mut ws.nu, &mut ws.nu_trial, &mut ws.dir, &mut ws.grad, &mut ws.best_nu] {
        v.clear();
        v.resize(kw, 0.0);
    }
    ws.hess.resize(kw * kw, 0.0);
    ws.step.resize(kw * kw, 0.0);
    // A warm start of ν: u₀ = Λ^{1/2} Vᵀ ν₀ = Λ Tᵀ ν₀ (T = V Λ^{-1/2}), the least-squares
    // solution of T u = ν₀.
    if let Some(nu0) = cfg.initial_nu.as_deref().filter(|v| v.len() == k && kw > 0) {
        for (j, (u, lam)) in ws.nu.iter_mut().zip(&ws.kept_eigenvalues).enumerate() {
            *u = lam * (0..k).map(|a| ws.transform[a * kw + j] * nu0[a]).sum::<f64>();
        }
    }

    let eps = cfg.epsilon;
    let (eta_n, best, outer, inner_total) = if all_equal {
        let ev = eval_weights(1.0, &ws.nu, &ws.r, &ws.phi_t, &mut ws.a, &mut ws.p);
        ws.best_p.copy_from_slice(&ws.p);
        (cfg.eta_bounds.0, ev, 0, 0)
    } else {
        let t = match cfg.temperature_search {
            TemperatureSearch::Bracket => solve_temperature(cfg, kw, ws)?,
            TemperatureSearch::Newton => solve_temperature_newton(cfg, kw, ws)?,
        };
        (t.eta_n, t.best, t.outer, t.inner)
    };

    // Diagnostics of the dual at the solution, in the original value features.
    let mut resid = vec![0.0; k];
    feature_mean(&ws.best_p, &ws.phi_c, k, &mut resid);
    let feature_residual = resid.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    // ν = T u.
    let nu_n: Vec<f64> = (0..k)
        .map(|a| (0..kw).map(|j| ws.transform[a * kw + j] * ws.best_nu[j]).sum::<f64>())
        .collect();
    let kl = kl_of(&ws.best_p);
    let sum_p2: f64 = ws.best_p.iter().map(|p| p * p).sum();
    let ess = 1.0 / sum_p2;
    let dual_n = eta_n * eps + best.f;

    let weights = ws.best_p.clone();
    let (new_policy, correction, floor_active, entropy_active) =
        weighted_ml_core(features, samples.len(), dw, &weights, cfg, Some(policy), ws)?;
    let entropy = new_policy.entropy();
    Ok(RepsReport {
        policy: new_policy,
        eta: eta_n * reward_scale,
        eta_normalized: eta_n,
        nu: nu_n.iter().map(|v| v * reward_scale).collect(),
        nu_normalized: nu_n,
        kl,
        kl_bound_active: !all_equal && kl >= eps * (1.0 - cfg.kl_tolerance),
        dual: reward_mean + reward_scale * dual_n,
        feature_residual,
        effective_sample_size: ess,
        entropy,
        previous_entropy: policy.entropy(),
        weights,
        reward_mean,
        reward_scale,
        covariance_correction: correction,
        covariance_floor_active: floor_active,
        entropy_bound_active: entropy_active,
        outer_iterations: outer,
        inner_iterations: inner_total,
    })
}
