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

/// `avx2_dispatch!(fn name(args) => generic);` defines `name`, which calls `generic` through a
/// build of it with AVX2 enabled where the CPU has it (runtime detection), else `generic` itself:
/// the same code, so the same sums in the same order (bit-identical); the AVX2 build only lets
/// the compiler use the wider registers. `generic` should be `#[inline(always)]`.
macro_rules! avx2_dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $generic:ident;) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) {
                    $generic($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has the feature the function is compiled for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $generic($($arg),*)
        }
    };
}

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

/// [`reps_update_with_features`] with the samples grouped by equal context features:
/// `groups[i]` < M names sample i's group, and every sample of a group has the same row of ψ
/// (bit for bit; an error otherwise; an index without a sample is allowed). The inner problem min_ν g(η, ν) then runs over the M
/// groups instead of the N samples: at fixed η,
///
/// Σ_i exp((r_i − νᵀz_i)/η) = Σ_c exp((ρ_c − νᵀz_c)/η),  ρ_c = η ln Σ_{i∈c} exp(r_i/η),
///
/// so the gradient Σ_i p_i z_i = Σ_c P_c z_c and the Hessian Σ_c P_c z_c z_cᵀ − m mᵀ
/// (P_c = Σ_{i∈c} p_i) are the samples' to round-off at O(M k²) per Newton step instead of
/// O(N k²); ρ_c costs N exponentials per η, and the weights p_i, f and KL of the solution are
/// evaluated over the samples as without groups. The profile's slope of the Newton
/// temperature search is summed per group likewise. Not bit-identical to the ungrouped update
/// (the sums are reassociated); the same solution to the solver's tolerances.
pub fn reps_update_grouped<F: FeatureMap + Clone>(
    policy: &LinearGaussianPolicy<F>,
    samples: &[Sample],
    psi: &[f64],
    groups: &[u32],
    cfg: &RepsConfig,
    ws: &mut RepsWorkspace,
) -> Result<RepsReport<F>> {
    let f = policy.n_features();
    crate::error::check_len("design ψ (N × F)", samples.len() * f, psi.len())?;
    crate::error::check_len("groups", samples.len(), groups.len())?;
    // Dense group indices in order of first appearance (a caller's group without a sample is
    // dropped).
    let n_ids = groups.iter().map(|&g| g as usize + 1).max().unwrap_or(0);
    let mut dense = vec![u32::MAX; n_ids];
    ws.group_first.clear();
    ws.groups.clear();
    for (i, &g) in groups.iter().enumerate() {
        let d = &mut dense[g as usize];
        if *d == u32::MAX {
            *d = ws.group_first.len() as u32;
            ws.group_first.push(i);
        } else {
            let first = ws.group_first[*d as usize];
            let (a, b) = (&psi[first * f..(first + 1) * f], &psi[i * f..(i + 1) * f]);
            if a.iter().zip(b).any(|(x, y)| x.to_bits() != y.to_bits()) {
                ws.groups.clear();
                ws.group_first.clear();
                return Err(crate::error::RepsError::InvalidParameter { what: "groups", reason: format!("samples {first} and {i} of group {g} have different features ψ") });
            }
        }
        ws.groups.push(*d);
    }
    ws.n_groups = ws.group_first.len();
    let out = reps_update_design(policy, samples, Some(psi), cfg, ws);
    ws.groups.clear();
    ws.n_groups = 0;
    out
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
    // Grouped (reps_update_grouped): each group's whitened features, from its first sample
    // (every sample of a group has the same ψ, hence the same z).
    if ws.n_groups > 0 {
        let m = ws.n_groups;
        ws.g_phi.clear();
        ws.g_phi_t.clear();
        ws.g_phi_t.resize(m * kw, 0.0);
        for (c, &i) in ws.group_first.iter().enumerate() {
            let row = &ws.phi[i * kw..(i + 1) * kw];
            ws.g_phi.extend_from_slice(row);
            for (j, x) in row.iter().enumerate() {
                ws.g_phi_t[j * m + c] = *x;
            }
        }
        for v in [&mut ws.g_rho, &mut ws.g_p, &mut ws.g_w, &mut ws.g_max] {
            v.clear();
            v.resize(m, 0.0);
        }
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

#[cfg(test)]
mod grouped_tests {
    use super::*;
    use crate::features::ContextFeatures;

    /// Samples at a few repeated contexts (the model iterations' layout: draws at the real
    /// contexts, plus real samples with their own contexts).
    fn problem(seed: u64, n_contexts: usize, draws: usize) -> (LinearGaussianPolicy<ContextFeatures>, Vec<Sample>, Vec<f64>, Vec<u32>) {
        let mut next = crate::update::xorshift_values(seed);
        let centres: Vec<f64> = (0..9).map(|i| 2.0 + i as f64).collect();
        let features = ContextFeatures::new(1, centres, vec![1.0]).unwrap();
        let policy = LinearGaussianPolicy::context_independent(features.clone(), &[0.0, 0.0, 0.0], &[1.0, 0.5, 2.0]).unwrap();
        let contexts: Vec<f64> = (0..n_contexts).map(|_| 6.0 + 8.0 * next()).collect();
        let f = features.n_features();
        let (mut samples, mut psi, mut groups) = (Vec::new(), Vec::new(), Vec::new());
        let mut row = vec![0.0; f];
        for j in 0..draws + 40 {
            let (s, g) = if j < 40 { (6.0 + 8.0 * next(), n_contexts + j) } else {
                let c = ((next() + 0.5) * n_contexts as f64) as usize % n_contexts;
                (contexts[c], c)
            };
            let omega = vec![next(), 2.0 * next(), next()];
            let reward = -(omega[0] - 0.1 * s).powi(2) - omega[1].powi(2) + 0.3 * s.sin() + 0.2 * omega[2];
            features.eval_into(&[s], &mut row);
            psi.extend_from_slice(&row);
            samples.push(Sample { context: vec![s], omega, reward });
            groups.push(g as u32);
        }
        (policy, samples, psi, groups)
    }

    /// The grouped update (the inner problem over the contexts) gives the ungrouped update's η,
    /// KL and policy to the solver's tolerances, with both temperature searches and both the
    /// cold and the warm start; and every weight's group sum is what the solution implies.
    #[test]
    fn the_grouped_dual_is_the_sample_dual() {
        for (seed, m) in [(1u64, 5usize), (2, 40), (3, 300)] {
            let (policy, samples, psi, groups) = problem(seed, m, 1000);
            for search in [TemperatureSearch::Bracket, TemperatureSearch::Newton] {
                let cfg = RepsConfig { epsilon: 2.0, ridge: 1e-2, min_variance: vec![1e-4], max_entropy_decrease: Some(0.2), temperature_search: search, ..RepsConfig::default() };
                let mut ws = RepsWorkspace::new();
                let a = reps_update_with_features(&policy, &samples, &psi, &cfg, &mut ws).unwrap();
                let b = reps_update_grouped(&policy, &samples, &psi, &groups, &cfg, &mut ws).unwrap();
                assert!((a.eta_normalized / b.eta_normalized - 1.0).abs() < 2e-3, "{search:?} M {m}: η {} against {}", a.eta_normalized, b.eta_normalized);
                assert!(b.kl <= cfg.epsilon && b.kl >= cfg.epsilon * (1.0 - cfg.kl_tolerance), "{search:?} M {m}: KL {}", b.kl);
                let spread = policy.std_devs();
                for s in [3.0, 6.0, 9.0] {
                    for ((x, y), sd) in a.policy.mean(&[s]).unwrap().iter().zip(b.policy.mean(&[s]).unwrap()).zip(&spread) {
                        assert!((x - y).abs() < 2e-3 * sd, "{search:?} M {m}: mean at {s}: {x} against {y}");
                    }
                }
                for (x, y) in a.policy.std_devs().iter().zip(b.policy.std_devs()) {
                    assert!((x / y - 1.0).abs() < 2e-3, "{search:?} M {m}: std {x} against {y}");
                }
                // The context constraint holds for the grouped solution as for the samples'.
                assert!(b.feature_residual < 1e-5, "{search:?} M {m}: residual {}", b.feature_residual);
                // Warm started from the first solution: the same again.
                let warm = RepsConfig { initial_eta: Some(a.eta_normalized), initial_nu: Some(a.nu_normalized.clone()), ..cfg.clone() };
                let c = reps_update_grouped(&policy, &samples, &psi, &groups, &warm, &mut ws).unwrap();
                assert!((a.eta_normalized / c.eta_normalized - 1.0).abs() < 2e-3, "warm {search:?} M {m}");
            }
        }
    }

    /// A group whose samples have different features is refused; group indices without a
    /// sample change nothing; the workspace then still gives the ungrouped update.
    #[test]
    fn inconsistent_groups_are_refused() {
        let (policy, samples, psi, mut groups) = problem(4, 5, 200);
        let cfg = RepsConfig::default();
        let mut ws = RepsWorkspace::new();
        let good = reps_update_with_features(&policy, &samples, &psi, &cfg, &mut ws).unwrap();
        let grouped = reps_update_grouped(&policy, &samples, &psi, &groups, &cfg, &mut ws).unwrap();
        let gaps: Vec<u32> = groups.iter().map(|g| 3 * g + 7).collect();
        let spaced = reps_update_grouped(&policy, &samples, &psi, &gaps, &cfg, &mut ws).unwrap();
        assert_eq!(grouped.eta.to_bits(), spaced.eta.to_bits());
        groups[0] = groups[100];
        assert!(reps_update_grouped(&policy, &samples, &psi, &groups, &cfg, &mut ws).is_err());
        let again = reps_update_with_features(&policy, &samples, &psi, &cfg, &mut ws).unwrap();
        assert_eq!(good.eta.to_bits(), again.eta.to_bits());
    }
}
