//! Contextual CMA-ES (Abdolmaleki, Price, Lau, Reis, Neumann, IJCAI 2017, "Contextual
//! covariance matrix adaptation evolutionary strategies"), for the same linear-Gaussian
//! lower-level policy π(ω|s) = N(ω | Wᵀψ(s), σ²C) as REPS; reference behaviour: bolero's
//! `ccmaes.py`.
//!
//! One update from N samples {(s_i, ω_i, R_i)} (ψ_i = ψ(s_i), D = D_ω, n = D_ω + D_s the
//! dimension that sets the learning rates, as in bolero):
//!
//! 1. **Baseline** V(s) = βᵀφ_V(s) by ridge regression of R on φ_V (ridge `baseline_ridge` on
//!    the non-bias entries, relative to the mean feature second moment), φ_V = ψ or ψ with its
//!    pairwise products ([`BaselineFeatures`]); advantages
//!    A_i = R_i − V(s_i). The baseline removes how hard a context is, so the ranking compares
//!    throws by how much better they are than expected *at their own context*.
//! 2. **Rank weights**: sort by A descending; the k-th best of the μ parents gets
//!    w_k ∝ ln(μ + ½) − ln k (Σ w_k = 1), the others 0; μ_w = 1/Σ w_k². μ = N by default
//!    (bolero), `parents` to choose.
//! 3. **Mean** by weighted linear regression of ω on ψ, the ridge pulling towards the old W:
//!    W′ = (Ψᵀ D_w Ψ + λ J)⁻¹ (Ψᵀ D_w Ω + λ J W) (J = diag(0, 1, …, 1), the bias not shrunk).
//!    A ridge towards 0 (bolero) biases the context weights towards 0 in every generation, a
//!    bias that selection must undo at a rate ∝ σ: on the quadratic test it stalls the slopes at
//!    an error of ≈ 5e-3 with σ²C at ≈ 1e-7.
//! 4. **Paths** at the weighted mean features ψ̄_w = Σ w_i ψ_i: y = (W′ − W)ᵀψ̄_w / σ. Since
//!    the regression has an unshrunk bias, W′ᵀψ̄_w = Σ w_i ω_i, so y = Σ w_i z_i (z_i below),
//!    which without selection is N(0, C/μ_w) exactly, the calibration the step-size rule
//!    assumes;
//!    p_σ ← (1 − c_σ) p_σ + √(c_σ(2 − c_σ)μ_w) C^{−1/2} y,
//!    h_σ = [‖p_σ‖ / √(1 − (1 − c_σ)^{2(g+1)}) < (1.4 + 2/(D + 1)) E‖N(0, I_D)‖],
//!    p_c ← (1 − c_c) p_c + h_σ √(c_c(2 − c_c)μ_w) y.
//! 5. **Covariance** (rank-1 and rank-μ), with z_i = (ω_i − Wᵀψ_i)/σ the steps from the *old*
//!    mean at each sample's own context:
//!    C ← (1 − c₁ − c_μ + (1 − h_σ) c₁ c_c(2 − c_c)) C + c₁ p_c p_cᵀ + c_μ Σ_i w_i z_i z_iᵀ.
//! 6. **Step size** (cumulative step-size adaptation):
//!    σ ← σ · exp(min(0.6, (c_σ/d_σ)(‖p_σ‖ / E‖N(0, I_D)‖ − 1))).
//!
//! Learning rates (Hansen's defaults with n): c₁ = 2 min(1, N/6) / ((n + 1.3)² + μ_w),
//! c_μ = min(1 − c₁, 2(μ_w − 2 + 1/μ_w) / ((n + 2)² + μ_w)), c_c = 4/(n + 4),
//! c_σ = (μ_w + 2)/(n + μ_w + 5), d_σ = 1 + 2 max(0, √((μ_w − 1)/(n + 1)) − 1) + c_σ,
//! E‖N(0, I_D)‖ ≈ √D (1 − 1/(4D) + 1/(21D²)). The covariance of the returned policy is σ²C,
//! raised to `min_variance` per dimension (Loewner floor) if needed; C, σ and the paths live
//! in [`CcmaesState`], which the caller keeps between updates.
//!
//! Differences from bolero, on purpose: the mean shift at ψ̄_w instead of the unweighted mean
//! features (with the unweighted mean the shift carries the regression's extrapolation noise,
//! ‖p_σ‖ stays above E‖N(0, I)‖ and σ grows while C shrinks, measured on the quadratic test);
//! the rank-μ steps z_i are taken from the old mean at
//! each sample's own context (bolero: at the mean context, which mixes the context mapping
//! into the covariance); c₁ uses min(1, N/6) (bolero has the ridge γ in its place, which makes
//! c₁ ≈ 0); h_σ and the step-size rule are Hansen's (bolero uses the squared-norm variant).

use crate::error::{RepsError, Result, check_len};
use crate::features::FeatureMap;
use crate::linalg::{chol_solve_multi, cholesky_in_place, floor_covariance, symmetrize_from_lower};
use crate::policy::LinearGaussianPolicy;
use crate::update::Sample;
use crate::update::samples::validate_samples;

/// Features of the baseline V(s).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BaselineFeatures {
    /// V(s) = βᵀψ(s), the policy's features (bolero's default).
    Policy,
    /// V(s) = βᵀ(ψ(s), ψ_j(s)ψ_k(s) for 1 ≤ j ≤ k): degree 2 in the policy's non-bias features
    /// (bolero's `baseline_degree = 2`). The expected reward of a quadratic objective under a
    /// policy whose mean is linear in ψ is quadratic in ψ, which a linear baseline cannot remove.
    #[default]
    Quadratic,
}

/// Settings of [`ccmaes_update`].
#[derive(Debug, Clone, PartialEq)]
pub struct CcmaesConfig {
    /// Number μ of parents (samples with positive weight); `None`: all N (bolero).
    pub parents: Option<usize>,
    /// Features of the baseline V(s). Default [`BaselineFeatures::Quadratic`].
    pub baseline_features: BaselineFeatures,
    /// Ridge of the baseline V(s) on the non-bias features (relative). Default 1e-4 (bolero's γ).
    pub baseline_ridge: f64,
    /// Ridge λ of the mean regression on the non-bias rows of W, towards the old W (weights
    /// sum to 1). Default 1e-4.
    pub ridge: f64,
    /// Minimum variance per ω dimension of σ²C (length 1 or D_ω, entries > 0). Default `[1e-10]`.
    pub min_variance: Vec<f64>,
    /// Extra dimension n − D_ω in the learning rates; `None`: D_s (bolero's n = D_ω + D_s).
    pub rate_context_dim: Option<usize>,
    /// How many samples share one independent draw (≥ 1): μ_w in the learning rates and the
    /// paths is divided by it. 1 for fresh samples; for each real rollout relabelled at M
    /// contexts, M (the M copies carry one draw of ω, so y = Σ w_i z_i has ≈ M times the
    /// variance of fresh samples and the step-size path would otherwise grow σ). Default 1.
    pub sample_multiplicity: f64,
}

impl Default for CcmaesConfig {
    fn default() -> Self {
        Self { parents: None, baseline_features: BaselineFeatures::Quadratic, baseline_ridge: 1e-4, ridge: 1e-4, min_variance: vec![1e-10], rate_context_dim: None, sample_multiplicity: 1.0 }
    }
}

impl CcmaesConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &'static str, reason: String| Err(RepsError::InvalidParameter { what, reason });
        if self.parents == Some(0) {
            return bad("parents", "must be ≥ 1".into());
        }
        for (what, v) in [("baseline_ridge", self.baseline_ridge), ("ridge", self.ridge)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(what, format!("{v} must be finite and ≥ 0"));
            }
        }
        if self.min_variance.is_empty() {
            return bad("min_variance", "must have length 1 or D_ω".into());
        }
        if let Some(v) = self.min_variance.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return bad("min_variance", format!("entry {v} must be finite and > 0"));
        }
        if !(self.sample_multiplicity.is_finite() && self.sample_multiplicity >= 1.0) {
            return bad("sample_multiplicity", format!("{} must be finite and ≥ 1", self.sample_multiplicity));
        }
        Ok(())
    }
}

/// What C-CMA-ES carries between updates: step size σ, shape C, evolution paths, generation.
#[derive(Debug, Clone, PartialEq)]
pub struct CcmaesState {
    /// Step size σ.
    pub sigma: f64,
    /// Covariance shape C (row-major D_ω × D_ω, SPD); the policy's covariance is σ²C.
    pub c: Vec<f64>,
    /// Evolution path of the covariance p_c.
    pub p_c: Vec<f64>,
    /// Evolution path of the step size p_σ.
    pub p_sigma: Vec<f64>,
    /// Updates done (g).
    pub generation: u64,
}

impl CcmaesState {
    /// σ = 1, C = the policy's Σ_ω, zero paths.
    pub fn from_policy<F: FeatureMap>(policy: &LinearGaussianPolicy<F>) -> Self {
        let d = policy.omega_dim();
        Self { sigma: 1.0, c: policy.covariance().to_vec(), p_c: vec![0.0; d], p_sigma: vec![0.0; d], generation: 0 }
    }
}

/// Result of one C-CMA-ES update.
#[derive(Debug, Clone, PartialEq)]
pub struct CcmaesReport<F> {
    /// The updated policy, N(Wᵀψ(s), σ²C).
    pub policy: LinearGaussianPolicy<F>,
    /// The rank weights w_i of the samples (in sample order).
    pub weights: Vec<f64>,
    /// μ_w = 1 / Σ w_i², divided by `sample_multiplicity` (at least 1): the μ_w of the rates.
    pub mu_eff: f64,
    /// σ after the update.
    pub sigma: f64,
    /// h_σ (whether the rank-1 path was fed).
    pub h_sigma: bool,
    /// Whether the min-variance floor raised σ²C.
    pub floor_active: bool,
}

/// Scratch of [`ccmaes_update_with`]; reuse across updates.
#[derive(Debug, Default, Clone)]
pub struct CcmaesWorkspace {
    psi: Vec<f64>,
    phi_v: Vec<f64>,
    gram: Vec<f64>,
    adv: Vec<f64>,
    order: Vec<usize>,
    w: Vec<f64>,
}

impl CcmaesWorkspace {
    /// An empty workspace.
    pub fn new() -> Self {
        Self::default()
    }
}

/// E‖N(0, I_d)‖ (Hansen's approximation).
pub fn expected_norm(d: usize) -> f64 {
    let d = d as f64;
    d.sqrt() * (1.0 - 1.0 / (4.0 * d) + 1.0 / (21.0 * d * d))
}

/// Weighted ridge regression towards a prior X₀: solves
/// (Ψᵀ D Ψ + λ J + jitter) X = Ψᵀ D Y + λ J X₀ for X (F × m), Ψ N × F, Y N × m, d normalised
/// (X₀ = 0 without a prior). `gram`, `x` are scratch / output.
#[allow(clippy::too_many_arguments)]
fn weighted_ridge(
    psi: &[f64],
    y: &[f64],
    m: usize,
    d: &[f64],
    f: usize,
    ridge: f64,
    prior: Option<&[f64]>,
    gram: &mut Vec<f64>,
    x: &mut Vec<f64>,
) -> Result<()> {
    gram.clear();
    gram.resize(f * f, 0.0);
    x.clear();
    x.resize(f * m, 0.0);
    for (i, &di) in d.iter().enumerate() {
        if di == 0.0 {
            continue;
        }
        let row = &psi[i * f..(i + 1) * f];
        let yi = &y[i * m..(i + 1) * m];
        for j in 0..f {
            let dj = di * row[j];
            for (g, &v) in gram[j * f..j * f + j + 1].iter_mut().zip(&row[..=j]) {
                *g += dj * v;
            }
            for (b, &v) in x[j * m..(j + 1) * m].iter_mut().zip(yi) {
                *b += dj * v;
            }
        }
    }
    if let Some(x0) = prior {
        for (b, &p) in x[m..].iter_mut().zip(&x0[m..]) {
            *b += ridge * p;
        }
    }
    symmetrize_from_lower(gram, f);
    let maxdiag = (0..f).fold(0.0f64, |acc, j| acc.max(gram[j * f + j]));
    let mut jitter = 1e-12 * maxdiag.max(1e-300);
    let base = gram.clone();
    for _ in 0..12 {
        gram.copy_from_slice(&base);
        for j in 0..f {
            gram[j * f + j] += jitter + if j > 0 { ridge } else { 0.0 };
        }
        if cholesky_in_place(gram, f) {
            chol_solve_multi(gram, f, x, m);
            return Ok(());
        }
        jitter *= 100.0;
    }
    Err(RepsError::NotPositiveDefinite { what: "weighted feature Gram matrix (C-CMA-ES)" })
}

/// One C-CMA-ES update (fresh scratch). See the module docs.
pub fn ccmaes_update<F: FeatureMap + Clone>(
    policy: &LinearGaussianPolicy<F>,
    state: &mut CcmaesState,
    samples: &[Sample],
    cfg: &CcmaesConfig,
) -> Result<CcmaesReport<F>> {
    ccmaes_update_with(policy, state, samples, cfg, &mut CcmaesWorkspace::new())
}

/// One C-CMA-ES update with caller-provided scratch; `state` is advanced in place (it is left
/// unchanged on error).
pub fn ccmaes_update_with<F: FeatureMap + Clone>(
    policy: &LinearGaussianPolicy<F>,
    state: &mut CcmaesState,
    samples: &[Sample],
    cfg: &CcmaesConfig,
    ws: &mut CcmaesWorkspace,
) -> Result<CcmaesReport<F>> {
    cfg.validate()?;
    let features = policy.features();
    let (ds, dw, f) = (features.context_dim(), policy.omega_dim(), features.n_features());
    validate_samples(samples, ds, dw)?;
    check_len("C-CMA-ES state C", dw * dw, state.c.len())?;
    check_len("C-CMA-ES state p_c", dw, state.p_c.len())?;
    check_len("C-CMA-ES state p_sigma", dw, state.p_sigma.len())?;
    if !(state.sigma.is_finite() && state.sigma > 0.0) {
        return Err(RepsError::InvalidParameter { what: "C-CMA-ES sigma", reason: format!("{} must be > 0", state.sigma) });
    }
    let minv: Vec<f64> = match cfg.min_variance.len() {
        1 => vec![cfg.min_variance[0]; dw],
        n if n == dw => cfg.min_variance.clone(),
        n => return Err(RepsError::DimensionMismatch { what: "min_variance", expected: dw, got: n }),
    };
    let n = samples.len();
    ws.psi.resize(n * f, 0.0);
    for (i, s) in samples.iter().enumerate() {
        features.eval_into(&s.context, &mut ws.psi[i * f..(i + 1) * f]);
    }

    // 1. Baseline V(s) = βᵀφ_V(s) (uniform weights), advantages A_i = R_i − V(s_i).
    let fv = match cfg.baseline_features {
        BaselineFeatures::Policy => f,
        BaselineFeatures::Quadratic => f + (f - 1) * f / 2,
    };
    ws.phi_v.clear();
    for row in ws.psi.chunks_exact(f) {
        ws.phi_v.extend_from_slice(row);
        if cfg.baseline_features == BaselineFeatures::Quadratic {
            for j in 1..f {
                for k in j..f {
                    ws.phi_v.push(row[j] * row[k]);
                }
            }
        }
    }
    let uniform = vec![1.0 / n as f64; n];
    let rewards: Vec<f64> = samples.iter().map(|s| s.reward).collect();
    let mut beta = Vec::new();
    weighted_ridge(&ws.phi_v, &rewards, 1, &uniform, fv, cfg.baseline_ridge, None, &mut ws.gram, &mut beta)?;
    ws.adv.clear();
    ws.adv.extend(samples.iter().enumerate().map(|(i, s)| {
        s.reward - ws.phi_v[i * fv..(i + 1) * fv].iter().zip(&beta).map(|(a, b)| a * b).sum::<f64>()
    }));

    // 2. Rank weights.
    let mu = cfg.parents.map_or(n, |m| m.min(n));
    ws.order.clear();
    ws.order.extend(0..n);
    let adv = &ws.adv;
    ws.order.sort_by(|&a, &b| adv[b].total_cmp(&adv[a]).then(a.cmp(&b)));
    ws.w.clear();
    ws.w.resize(n, 0.0);
    let ln_mu = (mu as f64 + 0.5).ln();
    let total: f64 = (1..=mu).map(|k| ln_mu - (k as f64).ln()).sum();
    for (rank, &i) in ws.order.iter().take(mu).enumerate() {
        ws.w[i] = (ln_mu - ((rank + 1) as f64).ln()) / total;
    }
    let mu_weights = 1.0 / ws.w.iter().map(|w| w * w).sum::<f64>();
    let mu_eff = (mu_weights / cfg.sample_multiplicity).max(1.0);

    // 3. Mean by weighted regression.
    let omega: Vec<f64> = samples.iter().flat_map(|s| s.omega.iter().copied()).collect();
    let mut w_new = Vec::new();
    weighted_ridge(&ws.psi, &omega, dw, &ws.w, f, cfg.ridge, Some(policy.weights()), &mut ws.gram, &mut w_new)?;

    // Learning rates.
    let nd = (dw + cfg.rate_context_dim.unwrap_or(ds)) as f64;
    let c1 = 2.0 * (n as f64 / 6.0).min(1.0) / ((nd + 1.3).powi(2) + mu_eff);
    let cmu = (1.0 - c1).min(2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((nd + 2.0).powi(2) + mu_eff)).max(0.0);
    let cc = 4.0 / (nd + 4.0);
    let cs = (mu_eff + 2.0) / (nd + mu_eff + 5.0);
    let ds_damp = 1.0 + 2.0 * (((mu_eff - 1.0) / (nd + 1.0)).sqrt() - 1.0).max(0.0) + cs;
    let chi = expected_norm(dw);

    // 4. Paths at the weighted mean features.
    let sigma = state.sigma;
    let mut psi_bar = vec![0.0; f];
    for (row, &wi) in ws.psi.chunks_exact(f).zip(&ws.w) {
        for (m, &x) in psi_bar.iter_mut().zip(row) {
            *m += wi * x;
        }
    }
    let w_old = policy.weights();
    let mut y = vec![0.0; dw];
    for (j, &pb) in psi_bar.iter().enumerate() {
        for a in 0..dw {
            y[a] += pb * (w_new[j * dw + a] - w_old[j * dw + a]) / sigma;
        }
    }
    // C^{−1/2} y by the eigendecomposition of C.
    let cm = faer::Mat::<f64>::from_fn(dw, dw, |a, b| state.c[a * dw + b]);
    let evd = cm.self_adjoint_eigen(faer::Side::Lower).map_err(|_| RepsError::Eigen { what: "C-CMA-ES C^{-1/2}" })?;
    let (lam, u) = (evd.S().column_vector(), evd.U());
    let mut cy = vec![0.0; dw];
    for k in 0..dw {
        let proj: f64 = (0..dw).map(|a| u[(a, k)] * y[a]).sum::<f64>() / lam[k].max(1e-300).sqrt();
        for a in 0..dw {
            cy[a] += u[(a, k)] * proj;
        }
    }
    let g1 = (state.generation + 1) as f64;
    let mut p_sigma = state.p_sigma.clone();
    let ks = (cs * (2.0 - cs) * mu_eff).sqrt();
    for (p, v) in p_sigma.iter_mut().zip(&cy) {
        *p = (1.0 - cs) * *p + ks * v;
    }
    let ps_norm = p_sigma.iter().map(|v| v * v).sum::<f64>().sqrt();
    let h_sigma = ps_norm / (1.0 - (1.0 - cs).powf(2.0 * g1)).sqrt() < (1.4 + 2.0 / (dw as f64 + 1.0)) * chi;
    let hs = if h_sigma { 1.0 } else { 0.0 };
    let kc = (cc * (2.0 - cc) * mu_eff).sqrt();
    let mut p_c = state.p_c.clone();
    for (p, v) in p_c.iter_mut().zip(&y) {
        *p = (1.0 - cc) * *p + hs * kc * v;
    }

    // 5. Covariance: rank-1 and rank-μ from the old mean at each sample's context.
    let decay = 1.0 - c1 - cmu + (1.0 - hs) * c1 * cc * (2.0 - cc);
    let mut c_new: Vec<f64> = state.c.iter().map(|v| v * decay).collect();
    for a in 0..dw {
        for b in 0..dw {
            c_new[a * dw + b] += c1 * p_c[a] * p_c[b];
        }
    }
    let mut z = vec![0.0; dw];
    for (i, s) in samples.iter().enumerate() {
        let wi = ws.w[i];
        if wi == 0.0 {
            continue;
        }
        let row = &ws.psi[i * f..(i + 1) * f];
        for a in 0..dw {
            let mean: f64 = row.iter().enumerate().map(|(j, &p)| p * w_old[j * dw + a]).sum();
            z[a] = (s.omega[a] - mean) / sigma;
        }
        for a in 0..dw {
            for b in 0..dw {
                c_new[a * dw + b] += cmu * wi * z[a] * z[b];
            }
        }
    }
    // Exact symmetry.
    for a in 0..dw {
        for b in 0..a {
            let m = 0.5 * (c_new[a * dw + b] + c_new[b * dw + a]);
            c_new[a * dw + b] = m;
            c_new[b * dw + a] = m;
        }
    }

    // 6. Step size.
    let sigma_new = sigma * ((cs / ds_damp) * (ps_norm / chi - 1.0)).min(0.6).exp();

    // Policy covariance σ²C with the min-variance floor (Loewner).
    let s2 = sigma_new * sigma_new;
    let mut cov: Vec<f64> = c_new.iter().map(|v| v * s2).collect();
    let mut l = vec![0.0; dw * dw];
    for j in 0..dw {
        l[j * dw + j] = minv[j].sqrt();
    }
    let floor_active = floor_covariance(&mut cov, &l, dw)?;
    if floor_active {
        for (cv, v) in c_new.iter_mut().zip(&cov) {
            *cv = v / s2;
        }
    }
    let new_policy = LinearGaussianPolicy::from_parts(features.clone(), w_new, cov)?;
    *state = CcmaesState { sigma: sigma_new, c: c_new, p_c, p_sigma, generation: state.generation + 1 };
    Ok(CcmaesReport { policy: new_policy, weights: ws.w.clone(), mu_eff, sigma: sigma_new, h_sigma, floor_active })
}
