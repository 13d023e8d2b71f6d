//! Contextual REPS (paper Sec. III-B.2, Eqs. 13–16) and the weighted maximum-likelihood policy
//! update.
//!
//! # The optimisation problem
//!
//! Given samples {(s_i, ω_i, R_i)}_{i=1..N} with empirical distribution q_i = 1/N, REPS finds
//! the sample distribution p maximising the expected reward Σ p_i R_i (Eq. 13) subject to
//! KL(p‖q) ≤ ε (Eq. 14), the context-feature match Σ p_i φ(s_i) = φ̂ (Eq. 15, φ̂ = (1/N) Σ φ(s_i))
//! and normalisation. Its Lagrangian solution (Eq. 16) is
//!
//! p_i ∝ exp((R_i − νᵀφ(s_i)) / η),
//!
//! with (η, ν) minimising the convex dual
//!
//! g(η, ν) = η ε + νᵀφ̂ + η log((1/N) Σ_i exp((R_i − νᵀφ(s_i)) / η)),  η > 0,
//!
//! ∂g/∂η = ε + log((1/N) Σ_i exp(A_i/η)) − Σ_i p_i A_i / η = ε − KL(p‖q),  A_i = R_i − νᵀφ(s_i),
//! ∂g/∂ν = φ̂ − Σ_i p_i φ(s_i),
//! ∂²g/∂ν² = (1/η) Cov_p[φ(s)].
//!
//! # How it is solved here
//!
//! * **Rewards are normalised** first, r_i = (R_i − mean R)/std R, so ε and the tolerances mean the
//!   same for any reward scale; the weights p_i are invariant to affine reward transformations.
//!   η and ν are reported in the original reward units (η = η_r · std R, ν = ν_r · std R).
//!   If all rewards are equal (std R ≤ 1e-14 · max|R|) the weights are uniform and KL = 0.
//! * **Value features** φ(s): by default ([`ValueFeatures::PolicyFeatures`]) the policy's own
//!   features ψ(s) *without the bias* — the paper uses the same ψ for Eq. 15 and the policy. A
//!   constant feature would be redundant with the normalisation constraint (the dual is
//!   invariant to adding a constant to it, so its Hessian would be singular). Internally φ is
//!   centred, φ̃_i = φ(s_i) − φ̂, which removes the νᵀφ̂ term without changing g, and whitened:
//!   with (1/N) Σ φ̃_i φ̃_iᵀ = V Λ Vᵀ, the dual is minimised over u with ν = V Λ^{−1/2} u, keeping
//!   only eigen-directions with λ > 1e-10 λ_max (the numerical rank: SE features with wide
//!   bandwidths are nearly collinear, and without this the Newton iterations crawl along
//!   near-null directions). Dropped directions are features (numerically) constant on the data.
//!   [`ValueFeatures::BiasOnly`] gives non-contextual (episodic) REPS.
//! * **Minimisation**: g is jointly convex in (η, ν), so the profile g*(η) = min_ν g(η, ν) is
//!   convex in η and (envelope theorem) dg*/dη = ε − KL(p_η‖q): KL(η) is non-increasing. For
//!   each η the inner problem in ν is solved by a damped Newton method with the analytic
//!   Hessian and Armijo back-tracking; the outer problem is the root KL(η) = ε, found in log η by
//!   bracketing and Illinois regula falsi. The returned η is always the bracket end with
//!   KL ≤ ε, so **KL ≤ ε holds exactly** for the weights used, and the bound is active to
//!   ε (1 − `kl_tolerance`) ≤ KL ≤ ε unless it cannot be: KL ≤ log N for any p, and the
//!   feature constraint can bound it further (the η → 0 limit is a vertex of the feasible
//!   polytope). Then η stops near `eta_bounds.0` (or where the inner problem, which becomes a
//!   linear program as η → 0, stops converging), KL < ε, and `kl_bound_active` is false.
//!
//! # Policy update (weighted maximum likelihood)
//!
//! With d_i = p_i (normalised, Σ d_i = 1), Ψ the N × F feature matrix and D = diag(d):
//!
//! W = (Ψᵀ D Ψ + λ J)⁻¹ Ψᵀ D Ω,  J = diag(0, 1, …, 1) (the bias is not shrunk),
//! Σ_ω = Σ_i d_i (ω_i − Wᵀψ_i)(ω_i − Wᵀψ_i)ᵀ / c,
//!
//! where c corrects the bias of the weighted residual covariance ([`CovarianceCorrection`]):
//! `Weights` uses the classic reliability-weights factor c = 1 − Σ d_i²; `Leverage` (default)
//! also accounts for the F fitted mean parameters, c = E[Σ d_i r_i²]/σ² = 1 − 2 tr(G_λ⁻¹G₂) +
//! tr(G_λ⁻¹G₂G_λ⁻¹G) with G = ΨᵀDΨ, G₂ = ΨᵀD²Ψ, G_λ the ridge-regularised G (this reduces to
//! 1 − Σ d_i² for a bias-only policy and to (N − F)/N for uniform weights). c is clamped at
//! ≥ 1/N. The plain weighted covariance under-estimates the spread when the effective sample
//! size is not much larger than F, which is one cause of REPS' premature convergence.
//!
//! With `covariance_samples` = n only the first n samples enter S (weights renormalised over
//! them; the `Leverage` factor is still computed from all of them); W uses every sample.
//!
//! Optional entropy bound `max_entropy_decrease` γ (as the entropy constraint of MORE,
//! Abdolmaleki et al. 2015, here on the weighted-ML fit): with ΔH = H(π_new) − H(π_old) =
//! ½ (ln det Σ_new − ln det Σ_old), if ΔH < −γ the fitted Σ_new is scaled by
//! c = exp(2 (−γ − ΔH) / D_ω), which gives ΔH = −γ exactly and keeps the fitted shape
//! (eigenvectors and eigenvalue ratios); W is unchanged. The spread then shrinks by at most
//! the factor e^{−γ/D_ω} per update on average over the directions, so REPS cannot converge
//! faster than a fixed entropy schedule.
//!
//! Two floors follow, both in the Loewner order (eigenvalues raised in a whitened metric, so
//! Σ_ω stays positive definite and directions already above the floor are untouched):
//! 1. optional `min_covariance_fraction` α: Σ_new ⪰ α Σ_old, i.e. no direction's variance
//!    shrinks by more than the factor α in one update (guards against collapse of the spread
//!    when the reward model is noisy or the effective sample size small);
//! 2. `min_variance` v: Σ_new ⪰ diag(v).

use crate::error::{RepsError, Result, check_finite, check_len};
use crate::features::FeatureMap;
use crate::linalg::{
    chol_solve_multi, cholesky_in_place, floor_covariance, log_det_from_chol, symmetrize_from_lower,
};
use crate::policy::LinearGaussianPolicy;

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

/// Which value features φ(s) enter the dual's context constraint (Eq. 15).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ValueFeatures {
    /// φ(s) = the policy's ψ(s) without the bias entry (default).
    #[default]
    PolicyFeatures,
    /// No context constraint beyond normalisation (episodic REPS).
    BiasOnly,
}

/// Bias correction of the weighted residual covariance (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CovarianceCorrection {
    /// c = 1: the plain weighted covariance.
    None,
    /// c = 1 − Σ d_i² (reliability weights).
    Weights,
    /// c = 1 − 2 tr(G_λ⁻¹G₂) + tr(G_λ⁻¹G₂G_λ⁻¹G) (weights and the fitted mean parameters).
    #[default]
    Leverage,
}

/// Settings of [`reps_update`].
#[derive(Debug, Clone, PartialEq)]
pub struct RepsConfig {
    /// KL bound ε of Eq. 14 (in nats, > 0). Default 0.5.
    pub epsilon: f64,
    /// Relative tolerance of the active bound: ε (1 − tol) ≤ KL ≤ ε. Default 1e-3.
    pub kl_tolerance: f64,
    /// Ridge λ on the non-bias rows of W (weights normalised to sum 1, so λ is relative to the
    /// weighted second moment of the features). Default 1e-6.
    pub ridge: f64,
    /// Minimum variance per ω dimension (length 1: used for every dimension; else length D_ω);
    /// entries > 0. Default `[1e-10]`.
    pub min_variance: Vec<f64>,
    /// Optional α ∈ (0, 1]: enforce Σ_new ⪰ α Σ_old. Default `None`.
    pub min_covariance_fraction: Option<f64>,
    /// Optional γ ≥ 0 (nats): bound the entropy decrease of one update,
    /// H(π_new) ≥ H(π_old) − γ, by scaling the fitted Σ_ω uniformly (module docs). Default
    /// `None` (unbounded, the paper).
    pub max_entropy_decrease: Option<f64>,
    /// Optional n: Σ_ω is the weighted residual covariance of the first n samples only (their
    /// weights renormalised; W still uses every sample). For model-scored virtual samples drawn
    /// from a broader distribution than the policy, which may move the mean but must not widen
    /// the spread. Default `None` (every sample).
    pub covariance_samples: Option<usize>,
    /// Value features of the dual. Default [`ValueFeatures::PolicyFeatures`].
    pub value_features: ValueFeatures,
    /// Covariance bias correction. Default [`CovarianceCorrection::Leverage`].
    pub covariance_correction: CovarianceCorrection,
    /// Bounds of η in normalised-reward units (rewards with unit standard deviation).
    /// Default (1e-8, 1e8).
    pub eta_bounds: (f64, f64),
    /// Maximum number of outer (η) iterations. Default 100.
    pub max_outer_iterations: usize,
    /// Maximum number of Newton iterations per inner (ν) solve. Default 50.
    pub max_inner_iterations: usize,
    /// Inner convergence: max_k |Σ p_i z_k(s_i)| ≤ tol in the whitened value features z (unit
    /// variance under q), or the Newton decrement reaches round-off. Default 1e-10.
    pub inner_tolerance: f64,
}

impl Default for RepsConfig {
    fn default() -> Self {
        Self {
            epsilon: 0.5,
            kl_tolerance: 1e-3,
            ridge: 1e-6,
            min_variance: vec![1e-10],
            min_covariance_fraction: None,
            max_entropy_decrease: None,
            covariance_samples: None,
            value_features: ValueFeatures::PolicyFeatures,
            covariance_correction: CovarianceCorrection::Leverage,
            eta_bounds: (1e-8, 1e8),
            max_outer_iterations: 100,
            max_inner_iterations: 50,
            inner_tolerance: 1e-10,
        }
    }
}

impl RepsConfig {
    /// Checks the settings (ranges listed on the fields).
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &'static str, reason: String| Err(RepsError::InvalidParameter { what, reason });
        if !(self.epsilon.is_finite() && self.epsilon >= 1e-10) {
            return bad("epsilon", format!("{} must be finite and ≥ 1e-10", self.epsilon));
        }
        if !(self.kl_tolerance > 0.0 && self.kl_tolerance < 1.0) {
            return bad("kl_tolerance", format!("{} must be in (0, 1)", self.kl_tolerance));
        }
        if !(self.ridge.is_finite() && self.ridge >= 0.0) {
            return bad("ridge", format!("{} must be finite and ≥ 0", self.ridge));
        }
        if self.min_variance.is_empty() {
            return bad("min_variance", "must have length 1 or D_ω".into());
        }
        if let Some(v) = self.min_variance.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return bad("min_variance", format!("entry {v} must be finite and > 0"));
        }
        if let Some(a) = self.min_covariance_fraction {
            if !(a > 0.0 && a <= 1.0) {
                return bad("min_covariance_fraction", format!("{a} must be in (0, 1]"));
            }
        }
        if let Some(g) = self.max_entropy_decrease {
            if !(g.is_finite() && g >= 0.0) {
                return bad("max_entropy_decrease", format!("{g} must be finite and ≥ 0"));
            }
        }
        let (lo, hi) = self.eta_bounds;
        if !(lo > 0.0 && hi > lo && hi.is_finite()) {
            return bad("eta_bounds", format!("({lo}, {hi}) must satisfy 0 < lo < hi < ∞"));
        }
        if self.max_outer_iterations == 0 {
            return bad("max_outer_iterations", "must be ≥ 1".into());
        }
        if !(self.inner_tolerance > 0.0) {
            return bad("inner_tolerance", format!("{} must be > 0", self.inner_tolerance));
        }
        Ok(())
    }

    fn min_variance_for(&self, d: usize) -> Result<Vec<f64>> {
        match self.min_variance.len() {
            1 => Ok(vec![self.min_variance[0]; d]),
            n if n == d => Ok(self.min_variance.clone()),
            n => Err(RepsError::DimensionMismatch { what: "min_variance", expected: d, got: n }),
        }
    }
}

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

/// Scratch buffers of [`reps_update_with`]; reuse one across updates to avoid allocations.
#[derive(Debug, Default, Clone)]
pub struct RepsWorkspace {
    psi: Vec<f64>,
    omega: Vec<f64>,
    r: Vec<f64>,
    /// Centred value features φ̃, N × K.
    phi_c: Vec<f64>,
    /// Whitened value features z, N × kw.
    phi: Vec<f64>,
    /// Whitening map T, K × kw.
    transform: Vec<f64>,
    a: Vec<f64>,
    p: Vec<f64>,
    p_trial: Vec<f64>,
    nu: Vec<f64>,
    nu_trial: Vec<f64>,
    dir: Vec<f64>,
    grad: Vec<f64>,
    step: Vec<f64>,
    hess: Vec<f64>,
    best_nu: Vec<f64>,
    best_p: Vec<f64>,
    ml: MlScratch,
}

#[derive(Debug, Default, Clone)]
struct MlScratch {
    gram: Vec<f64>,
    gram_l: Vec<f64>,
    gram2: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
    w: Vec<f64>,
    res: Vec<f64>,
}

impl RepsWorkspace {
    /// An empty workspace (buffers grow on first use).
    pub fn new() -> Self {
        Self::default()
    }
}

/// The dual g(η, ν) of Eqs. 13–15 in its textbook form, with log-sum-exp stabilisation,
/// optionally with its gradient.
///
/// `rewards` R_i (length N), `value_features` φ(s_i) row-major N × K, `nu` length K. If `grad` is
/// given (length 1 + K) it receives (∂g/∂η, ∂g/∂ν). No normalisation is applied here.
pub fn reps_dual(
    eta: f64,
    nu: &[f64],
    rewards: &[f64],
    value_features: &[f64],
    epsilon: f64,
    grad: Option<&mut [f64]>,
) -> Result<f64> {
    let n = rewards.len();
    let k = nu.len();
    if n == 0 {
        return Err(RepsError::NoSamples);
    }
    check_len("value features", n * k, value_features.len())?;
    if !(eta > 0.0 && eta.is_finite()) {
        return Err(RepsError::InvalidParameter { what: "eta", reason: format!("{eta} must be > 0") });
    }
    let mut phi_hat = vec![0.0; k];
    let mut a = vec![0.0; n];
    for i in 0..n {
        let row = if k == 0 { &[][..] } else { &value_features[i * k..(i + 1) * k] };
        let mut v = 0.0;
        for j in 0..k {
            v += nu[j] * row[j];
            phi_hat[j] += row[j] / n as f64;
        }
        a[i] = rewards[i] - v;
    }
    let amax = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut z = 0.0;
    for ai in &mut a {
        let e = ((*ai - amax) / eta).exp();
        z += e;
        *ai = e; // reuse as unnormalised weights
    }
    let lse = amax / eta + (z / n as f64).ln(); // log((1/N) Σ exp(A_i/η))
    let g = eta * epsilon + nu.iter().zip(&phi_hat).map(|(a, b)| a * b).sum::<f64>() + eta * lse;
    if let Some(grad) = grad {
        check_len("gradient", 1 + k, grad.len())?;
        // Σ p_i A_i / η and Σ p_i φ_i
        let mut pa = 0.0;
        let mut pphi = vec![0.0; k];
        for i in 0..n {
            let p = a[i] / z;
            let row = if k == 0 { &[][..] } else { &value_features[i * k..(i + 1) * k] };
            let ai = rewards[i] - nu.iter().zip(row).map(|(a, b)| a * b).sum::<f64>();
            pa += p * ai / eta;
            for j in 0..k {
                pphi[j] += p * row[j];
            }
        }
        grad[0] = epsilon + lse - pa;
        for j in 0..k {
            grad[1 + j] = phi_hat[j] - pphi[j];
        }
    }
    Ok(g)
}

/// State of one dual evaluation at fixed η.
#[derive(Debug, Clone, Copy)]
struct Eval {
    /// η log((1/N) Σ exp(a_i/η)) with a_i = r_i − νᵀφ̃_i (the dual minus η ε).
    f: f64,
    kl: f64,
}

/// a_i = r_i − νᵀφ̃_i, weights p, f and KL (centred form).
fn eval_weights(eta: f64, nu: &[f64], r: &[f64], phi: &[f64], a: &mut [f64], p: &mut [f64]) -> Eval {
    let n = r.len();
    let k = nu.len();
    for i in 0..n {
        let mut v = r[i];
        if k > 0 {
            for (x, y) in phi[i * k..(i + 1) * k].iter().zip(nu) {
                v -= x * y;
            }
        }
        a[i] = v;
    }
    let amax = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut z = 0.0;
    for (pi, ai) in p.iter_mut().zip(a.iter()) {
        let e = ((ai - amax) / eta).exp();
        *pi = e;
        z += e;
    }
    let inv = 1.0 / z;
    let ln_z = z.ln();
    let ln_n = (n as f64).ln();
    let mut kl = 0.0;
    for (pi, ai) in p.iter_mut().zip(a.iter()) {
        *pi *= inv;
        kl += *pi * ((ai - amax) / eta);
    }
    kl += ln_n - ln_z;
    Eval { f: amax + eta * (ln_z - ln_n), kl: kl.max(0.0) }
}

/// m = Σ p_i φ̃_i (= −∂g/∂ν).
fn feature_mean(p: &[f64], phi: &[f64], k: usize, m: &mut [f64]) {
    m.fill(0.0);
    for (i, &pi) in p.iter().enumerate() {
        for (mj, x) in m.iter_mut().zip(&phi[i * k..(i + 1) * k]) {
            *mj += pi * x;
        }
    }
}

/// Minimises the dual over the whitened ν (u, with ν = T u) at fixed η (damped Newton, analytic
/// Hessian, Armijo line search), starting from `ws.nu`. Leaves u, a, p of the minimiser in the
/// workspace.
fn solve_inner(eta: f64, k: usize, tol: f64, max_iter: usize, ws: &mut RepsWorkspace) -> (Eval, usize) {
    let mut ev = eval_weights(eta, &ws.nu, &ws.r, &ws.phi, &mut ws.a, &mut ws.p);
    if k == 0 {
        return (ev, 0);
    }
    let mut iters = 0;
    let mut tiny_steps = 0;
    for _ in 0..max_iter {
        feature_mean(&ws.p, &ws.phi, k, &mut ws.grad);
        let gmax = ws.grad.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if gmax <= tol {
            break;
        }
        iters += 1;
        // H = (1/η)(Σ p_i z_i z_iᵀ − m mᵀ), lower triangle. (Plain loops: a faer GEMM here
        // leaves AVX-512 state dirty and makes the following libm `exp` calls several times
        // slower on this machine.)
        ws.hess.fill(0.0);
        for (row, &pi) in ws.phi.chunks_exact(k).zip(&ws.p) {
            if pi < 1e-300 {
                continue;
            }
            for j in 0..k {
                let pj = pi * row[j];
                for (hv, &x) in ws.hess[j * k..j * k + j + 1].iter_mut().zip(&row[..=j]) {
                    *hv += pj * x;
                }
            }
        }
        let h = &mut ws.hess;
        let inv_eta = 1.0 / eta;
        let mut tr = 0.0;
        for j in 0..k {
            for l in 0..=j {
                h[j * k + l] = (h[j * k + l] - ws.grad[j] * ws.grad[l]) * inv_eta;
            }
            tr += h[j * k + j];
        }
        // Damped Cholesky: H + μ I.
        let mut mu = 1e-12 * (tr / k as f64).max(1e-300);
        let mut ok = false;
        for _ in 0..30 {
            ws.step.copy_from_slice(&ws.hess[..k * k]);
            for j in 0..k {
                ws.step[j * k + j] += mu;
            }
            if cholesky_in_place(&mut ws.step[..k * k], k) {
                ok = true;
                break;
            }
            mu *= 100.0;
        }
        if !ok {
            break;
        }
        // Newton direction Δ = (H + μI)⁻¹ m.
        ws.dir.copy_from_slice(&ws.grad);
        chol_solve_multi(&ws.step[..k * k], k, &mut ws.dir, 1);
        let dir_deriv: f64 = -ws.grad.iter().zip(&ws.dir).map(|(a, b)| a * b).sum::<f64>();
        if !(dir_deriv < 0.0) {
            break;
        }
        if -dir_deriv <= 1e-12 * (1.0 + ev.f.abs()) {
            // Quadratic regime: the predicted decrease is below the round-off of f, so Armijo
            // cannot judge the step; take the full Newton step (a few times at most) and let the
            // gradient test decide.
            tiny_steps += 1;
            if tiny_steps > 3 {
                break;
            }
            for j in 0..k {
                ws.nu[j] += ws.dir[j];
            }
            ev = eval_weights(eta, &ws.nu, &ws.r, &ws.phi, &mut ws.a, &mut ws.p);
            continue;
        }
        let mut alpha = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            for j in 0..k {
                ws.nu_trial[j] = ws.nu[j] + alpha * ws.dir[j];
            }
            let tev = eval_weights(eta, &ws.nu_trial, &ws.r, &ws.phi, &mut ws.a, &mut ws.p_trial);
            if tev.f <= ev.f + 1e-4 * alpha * dir_deriv {
                ev = tev;
                std::mem::swap(&mut ws.nu, &mut ws.nu_trial);
                std::mem::swap(&mut ws.p, &mut ws.p_trial);
                accepted = true;
                break;
            }
            alpha *= 0.5;
        }
        if !accepted {
            // No decrease beyond round-off: restore a/p consistent with ν and stop.
            ev = eval_weights(eta, &ws.nu, &ws.r, &ws.phi, &mut ws.a, &mut ws.p);
            break;
        }
    }
    (ev, iters)
}

/// Relative eigenvalue threshold of the value-feature whitening (numerical rank).
const WHITEN_REL: f64 = 1e-10;

/// Whitens the centred value features: with C = (1/N) Σ φ̃_i φ̃_iᵀ = V Λ Vᵀ, keeps the
/// eigen-directions with λ > 1e-10 λ_max, T = V_kept Λ_kept^{−1/2}, z_i = Tᵀ φ̃_i.
/// Returns the number kw of kept directions.
fn whiten_value_features(n: usize, k: usize, ws: &mut RepsWorkspace) -> Result<usize> {
    ws.phi.clear();
    ws.transform.clear();
    if k == 0 {
        return Ok(0);
    }
    let mut c = vec![0.0; k * k];
    for row in ws.phi_c.chunks_exact(k) {
        for a in 0..k {
            let ra = row[a];
            for (cv, &rb) in c[a * k..a * k + a + 1].iter_mut().zip(&row[..=a]) {
                *cv += ra * rb;
            }
        }
    }
    let inv_n = 1.0 / n as f64;
    let mat = faer::Mat::<f64>::from_fn(k, k, |a, b| {
        let (i, j) = if a >= b { (a, b) } else { (b, a) };
        c[i * k + j] * inv_n
    });
    let evd = mat
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| RepsError::Eigen { what: "value-feature whitening" })?;
    let lam = evd.S().column_vector();
    let u = evd.U();
    let lmax = (0..k).fold(0.0f64, |m, j| m.max(lam[j]));
    if !(lmax > 1e-300) || !lmax.is_finite() {
        return Ok(0);
    }
    let kept: Vec<usize> = (0..k).filter(|&j| lam[j] > WHITEN_REL * lmax).collect();
    let kw = kept.len();
    ws.transform.resize(k * kw, 0.0);
    for a in 0..k {
        for (jj, &j) in kept.iter().enumerate() {
            ws.transform[a * kw + jj] = u[(a, j)] / lam[j].sqrt();
        }
    }
    ws.phi.resize(n * kw, 0.0);
    for (zrow, prow) in ws.phi.chunks_exact_mut(kw).zip(ws.phi_c.chunks_exact(k)) {
        zrow.fill(0.0);
        for (a, &pa) in prow.iter().enumerate() {
            for (z, &t) in zrow.iter_mut().zip(&ws.transform[a * kw..(a + 1) * kw]) {
                *z += pa * t;
            }
        }
    }
    Ok(kw)
}

/// Reward normalisation: (mean, scale, all_equal).
fn normalize_rewards(samples: &[Sample], r: &mut [f64]) -> (f64, f64, bool) {
    let n = samples.len() as f64;
    let amax = samples.iter().fold(0.0f64, |m, s| m.max(s.reward.abs()));
    if amax == 0.0 {
        r.fill(0.0);
        return (0.0, 1.0, true);
    }
    // Work on R / max|R| so that squares cannot overflow.
    let mean_s = samples.iter().map(|s| s.reward / amax).sum::<f64>() / n;
    let var_s = samples.iter().map(|s| (s.reward / amax - mean_s).powi(2)).sum::<f64>() / n;
    let std_s = var_s.sqrt();
    let mean = mean_s * amax;
    if !(std_s > 1e-14) {
        r.fill(0.0);
        return (mean, 1.0, true);
    }
    for (ri, s) in r.iter_mut().zip(samples) {
        *ri = (s.reward / amax - mean_s) / std_s;
    }
    (mean, std_s * amax, false)
}

fn validate_samples(samples: &[Sample], ds: usize, dw: usize) -> Result<()> {
    if samples.is_empty() {
        return Err(RepsError::NoSamples);
    }
    for (i, s) in samples.iter().enumerate() {
        if s.context.len() != ds {
            return Err(RepsError::DimensionMismatch { what: "sample context", expected: ds, got: s.context.len() });
        }
        if s.omega.len() != dw {
            return Err(RepsError::DimensionMismatch { what: "sample omega", expected: dw, got: s.omega.len() });
        }
        if let Some(v) = s.context.iter().chain(&s.omega).find(|v| !v.is_finite()) {
            return Err(RepsError::NonFinite { what: "sample context/omega", index: i, value: *v });
        }
        if !s.reward.is_finite() {
            return Err(RepsError::NonFinite { what: "sample reward", index: i, value: s.reward });
        }
    }
    Ok(())
}

/// Fills ws.psi (N × F) and ws.omega (N × D_ω).
fn fill_design<F: FeatureMap>(features: &F, samples: &[Sample], dw: usize, ws: &mut RepsWorkspace) {
    let f = features.n_features();
    let n = samples.len();
    ws.psi.resize(n * f, 0.0);
    ws.omega.resize(n * dw, 0.0);
    for (i, s) in samples.iter().enumerate() {
        features.eval_into(&s.context, &mut ws.psi[i * f..(i + 1) * f]);
        ws.omega[i * dw..(i + 1) * dw].copy_from_slice(&s.omega);
    }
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
    cfg.validate()?;
    let features = policy.features();
    let ds = features.context_dim();
    let dw = policy.omega_dim();
    let f = features.n_features();
    validate_samples(samples, ds, dw)?;
    let n = samples.len();
    fill_design(features, samples, dw, ws);

    // Normalised rewards.
    ws.r.resize(n, 0.0);
    let (reward_mean, reward_scale, all_equal) = normalize_rewards(samples, &mut ws.r);

    // Centred value features φ̃.
    let k = match cfg.value_features {
        ValueFeatures::PolicyFeatures => f - 1,
        ValueFeatures::BiasOnly => 0,
    };
    ws.phi_c.resize(n * k, 0.0);
    if k > 0 {
        let mut mean = vec![0.0; k];
        for i in 0..n {
            for j in 0..k {
                mean[j] += ws.psi[i * f + 1 + j];
            }
        }
        for m in &mut mean {
            *m /= n as f64;
        }
        for i in 0..n {
            for j in 0..k {
                ws.phi_c[i * k + j] = ws.psi[i * f + 1 + j] - mean[j];
            }
        }
    }
    // Whitened value features z_i = Tᵀ φ̃_i (N × kw); the dual is solved in u with ν = T u.
    let kw = whiten_value_features(n, k, ws)?;
    for v in [&mut ws.a, &mut ws.p, &mut ws.p_trial, &mut ws.best_p] {
        v.resize(n, 0.0);
    }
    for v in [&mut ws.nu, &mut ws.nu_trial, &mut ws.dir, &mut ws.grad, &mut ws.best_nu] {
        v.clear();
        v.resize(kw, 0.0);
    }
    ws.hess.resize(kw * kw, 0.0);
    ws.step.resize(kw * kw, 0.0);

    let eps = cfg.epsilon;
    let tol_inner = cfg.inner_tolerance;
    let (t_min, t_max) = (cfg.eta_bounds.0.ln(), cfg.eta_bounds.1.ln());
    let mut outer = 0usize;
    let mut inner_total = 0usize;
    let mut bracketed = false;
    let (eta_n, best) = if all_equal {
        let ev = eval_weights(1.0, &ws.nu, &ws.r, &ws.phi, &mut ws.a, &mut ws.p);
        ws.best_p.copy_from_slice(&ws.p);
        (cfg.eta_bounds.0, ev)
    } else {
        // h(t) = ln KL(e^t) − ln ε, non-increasing in t.
        let ln_eps = eps.ln();
        let h_of = |kl: f64| kl.max(1e-300).ln() - ln_eps;
        let eval_at = |t: f64, ws: &mut RepsWorkspace, outer: &mut usize, inner: &mut usize| {
            *outer += 1;
            let (ev, it) = solve_inner(t.exp(), kw, tol_inner, cfg.max_inner_iterations, ws);
            *inner += it;
            ev
        };
        let save = |ws: &mut RepsWorkspace| {
            ws.best_nu.copy_from_slice(&ws.nu);
            ws.best_p.copy_from_slice(&ws.p);
        };
        let t0 = (1.0 / (2.0 * eps).sqrt()).ln().clamp(t_min, t_max);
        let ev0 = eval_at(t0, ws, &mut outer, &mut inner_total);
        // Bracket [tl, th]: KL(tl) > ε ≥ KL(th).
        let (mut tl, mut hl, mut th, mut hh, mut best_ev);
        let mut step = 2.0f64.ln();
        if ev0.kl > eps {
            tl = t0;
            hl = h_of(ev0.kl);
            loop {
                let t = (tl + step).min(t_max);
                let ev = eval_at(t, ws, &mut outer, &mut inner_total);
                if ev.kl <= eps {
                    th = t;
                    hh = h_of(ev.kl);
                    best_ev = ev;
                    save(ws);
                    break;
                }
                if t >= t_max {
                    return Err(RepsError::InvalidParameter {
                        what: "eta_bounds",
                        reason: format!("KL = {} > ε at the upper η bound", ev.kl),
                    });
                }
                tl = t;
                hl = h_of(ev.kl);
                step *= 2.0;
            }
            bracketed = true;
        } else {
            th = t0;
            hh = h_of(ev0.kl);
            best_ev = ev0;
            save(ws);
            tl = t0;
            hl = hh;
            loop {
                if best_ev.kl >= eps * (1.0 - cfg.kl_tolerance) || th <= t_min {
                    break;
                }
                let t = (th - step).max(t_min);
                let ev = eval_at(t, ws, &mut outer, &mut inner_total);
                if ev.kl > eps {
                    tl = t;
                    hl = h_of(ev.kl);
                    bracketed = true;
                    break;
                }
                th = t;
                hh = h_of(ev.kl);
                best_ev = ev;
                save(ws);
                step *= 2.0;
            }
            if best_ev.kl >= eps * (1.0 - cfg.kl_tolerance) {
                bracketed = true;
            }
        }
        if bracketed {
            // Illinois regula falsi on h(t) in [tl, th].
            #[derive(PartialEq)]
            enum Side {
                None,
                Lo,
                Hi,
            }
            let mut last = Side::None;
            while best_ev.kl < eps * (1.0 - cfg.kl_tolerance)
                && outer < cfg.max_outer_iterations
                && th - tl > 1e-14 * th.abs().max(1.0)
            {
                let mut t = (tl * hh - th * hl) / (hh - hl);
                let margin = 1e-3 * (th - tl);
                if !(t > tl + margin && t < th - margin) {
                    t = 0.5 * (tl + th);
                }
                let ev = eval_at(t, ws, &mut outer, &mut inner_total);
                let h = h_of(ev.kl);
                if ev.kl > eps {
                    tl = t;
                    hl = h;
                    if last == Side::Lo {
                        hh *= 0.5;
                    }
                    last = Side::Lo;
                } else {
                    th = t;
                    hh = h;
                    best_ev = ev;
                    save(ws);
                    if last == Side::Hi {
                        hl *= 0.5;
                    }
                    last = Side::Hi;
                }
            }
        }
        // Restore the state of th.
        ws.nu.copy_from_slice(&ws.best_nu);
        ws.p.copy_from_slice(&ws.best_p);
        (th.exp(), best_ev)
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

/// KL(p‖uniform) = Σ p_i log(N p_i).
pub fn kl_to_uniform(p: &[f64]) -> f64 {
    kl_of(p)
}

fn kl_of(p: &[f64]) -> f64 {
    let n = p.len() as f64;
    p.iter().filter(|&&x| x > 0.0).map(|&x| x * (n * x).ln()).sum::<f64>().max(0.0)
}

/// Weighted maximum-likelihood fit of a linear-Gaussian policy (module docs): W by
/// ridge-regularised weighted least squares, Σ_ω the corrected weighted residual covariance with
/// the floors of `cfg` (`min_covariance_fraction` applies only if `previous` is given).
///
/// `weights` are non-negative (normalised internally). With uniform weights this is the plain
/// ML fit used to initialise a policy from data.
pub fn fit_weighted_ml<F: FeatureMap + Clone>(
    features: &F,
    samples: &[Sample],
    weights: &[f64],
    cfg: &RepsConfig,
    previous: Option<&LinearGaussianPolicy<F>>,
) -> Result<LinearGaussianPolicy<F>> {
    cfg.validate()?;
    let dw = match samples.first() {
        Some(s) => s.omega.len(),
        None => return Err(RepsError::NoSamples),
    };
    if dw == 0 {
        return Err(RepsError::InvalidParameter { what: "omega", reason: "dimension 0".into() });
    }
    validate_samples(samples, features.context_dim(), dw)?;
    check_len("weights", samples.len(), weights.len())?;
    check_finite("weights", weights)?;
    if let Some(p) = previous {
        check_len("previous policy omega dimension", dw, p.omega_dim())?;
    }
    let total: f64 = weights.iter().sum();
    if weights.iter().any(|&w| w < 0.0) || !(total > 0.0) {
        return Err(RepsError::InvalidParameter {
            what: "weights",
            reason: "must be non-negative with a positive sum".into(),
        });
    }
    let w: Vec<f64> = weights.iter().map(|w| w / total).collect();
    let mut ws = RepsWorkspace::new();
    fill_design(features, samples, dw, &mut ws);
    let (policy, _, _, _) = weighted_ml_core(features, samples.len(), dw, &w, cfg, previous, &mut ws)?;
    Ok(policy)
}

/// Weighted ML on ws.psi / ws.omega with normalised weights `d`.
/// Returns (policy, correction c, floor active, entropy bound active).
fn weighted_ml_core<F: FeatureMap + Clone>(
    features: &F,
    n: usize,
    dw: usize,
    d: &[f64],
    cfg: &RepsConfig,
    previous: Option<&LinearGaussianPolicy<F>>,
    ws: &mut RepsWorkspace,
) -> Result<(LinearGaussianPolicy<F>, f64, bool, bool)> {
    let f = features.n_features();
    let psi = &ws.psi;
    let om = &ws.omega;
    let s = &mut ws.ml;
    s.gram.clear();
    s.gram.resize(f * f, 0.0);
    s.w.clear();
    s.w.resize(f * dw, 0.0);
    let need_g2 = cfg.covariance_correction == CovarianceCorrection::Leverage;
    s.gram2.clear();
    s.gram2.resize(if need_g2 { f * f } else { 0 }, 0.0);
    // G = Σ d ψψᵀ (lower), B = Σ d ψ ωᵀ, G₂ = Σ d² ψψᵀ.
    for i in 0..n {
        let di = d[i];
        if di == 0.0 {
            continue;
        }
        let row = &psi[i * f..(i + 1) * f];
        let oi = &om[i * dw..(i + 1) * dw];
        for j in 0..f {
            let dj = di * row[j];
            for (g, &x) in s.gram[j * f..j * f + j + 1].iter_mut().zip(&row[..=j]) {
                *g += dj * x;
            }
            if need_g2 {
                let dj2 = dj * di;
                for (g, &x) in s.gram2[j * f..j * f + j + 1].iter_mut().zip(&row[..=j]) {
                    *g += dj2 * x;
                }
            }
            for (b, &o) in s.w[j * dw..(j + 1) * dw].iter_mut().zip(oi) {
                *b += dj * o;
            }
        }
    }
    symmetrize_from_lower(&mut s.gram, f);
    if need_g2 {
        symmetrize_from_lower(&mut s.gram2, f);
    }
    // G_λ = G + λ J + jitter I, factorised.
    let maxdiag = (0..f).fold(0.0f64, |m, j| m.max(s.gram[j * f + j]));
    let mut jitter = 1e-12 * maxdiag.max(1e-300);
    let mut ok = false;
    s.gram_l.resize(f * f, 0.0);
    for _ in 0..12 {
        s.gram_l.copy_from_slice(&s.gram);
        for j in 0..f {
            s.gram_l[j * f + j] += jitter + if j > 0 { cfg.ridge } else { 0.0 };
        }
        if cholesky_in_place(&mut s.gram_l, f) {
            ok = true;
            break;
        }
        jitter *= 100.0;
    }
    if !ok {
        return Err(RepsError::NotPositiveDefinite { what: "weighted feature Gram matrix" });
    }
    chol_solve_multi(&s.gram_l, f, &mut s.w, dw);

    // Residual covariance S = Σ d r rᵀ (over the first `covariance_samples` with d renormalised).
    let mut cov = vec![0.0; dw * dw];
    s.res.resize(dw, 0.0);
    let n_cov = cfg.covariance_samples.map_or(n, |m| m.min(n));
    let cov_total: f64 = d[..n_cov].iter().sum();
    let (n_cov, cov_scale) = if n_cov < n && cov_total > 1e-300 { (n_cov, 1.0 / cov_total) } else { (n, 1.0) };
    for i in 0..n_cov {
        let di = d[i] * cov_scale;
        if di == 0.0 {
            continue;
        }
        let row = &psi[i * f..(i + 1) * f];
        s.res.copy_from_slice(&om[i * dw..(i + 1) * dw]);
        for (wr, &p) in s.w.chunks_exact(dw).zip(row) {
            for (r, &w) in s.res.iter_mut().zip(wr) {
                *r -= p * w;
            }
        }
        for a in 0..dw {
            let da = di * s.res[a];
            for b in 0..=a {
                cov[a * dw + b] += da * s.res[b];
            }
        }
    }
    symmetrize_from_lower(&mut cov, dw);

    let c = match cfg.covariance_correction {
        CovarianceCorrection::None => 1.0,
        CovarianceCorrection::Weights => 1.0 - d[..n_cov].iter().map(|x| (x * cov_scale).powi(2)).sum::<f64>(),
        CovarianceCorrection::Leverage => {
            // X = G_λ⁻¹ G₂, Y = G_λ⁻¹ G; c = 1 − 2 tr X + tr(X Y).
            s.x.clone_from(&s.gram2);
            chol_solve_multi(&s.gram_l, f, &mut s.x, f);
            s.y.clone_from(&s.gram);
            chol_solve_multi(&s.gram_l, f, &mut s.y, f);
            let t1: f64 = (0..f).map(|j| s.x[j * f + j]).sum();
            let mut t2 = 0.0;
            for j in 0..f {
                for l in 0..f {
                    t2 += s.x[j * f + l] * s.y[l * f + j];
                }
            }
            1.0 - 2.0 * t1 + t2
        }
    };
    let c = if c.is_finite() { c.max(1.0 / n as f64) } else { 1.0 };
    for v in &mut cov {
        *v /= c;
    }

    // Entropy bound: H(Σ) − H(Σ_old) = ½ (ln det Σ − ln det Σ_old) ≥ −γ, restored by Σ ← c Σ
    // with ln c = 2 (−γ − ΔH) / D_ω (which raises ΔH by exactly ½ D_ω ln c).
    let mut entropy_active = false;
    if let (Some(gamma), Some(prev)) = (cfg.max_entropy_decrease, previous) {
        let mut l = cov.clone();
        if cholesky_in_place(&mut l, dw) {
            let dh = 0.5 * (log_det_from_chol(&l, dw) - log_det_from_chol(prev.cholesky(), dw));
            if dh < -gamma {
                let scale = (2.0 * (-gamma - dh) / dw as f64).exp();
                for v in &mut cov {
                    *v *= scale;
                }
                entropy_active = true;
            }
        }
    }

    // Floors.
    let mut floor_active = false;
    if let (Some(alpha), Some(prev)) = (cfg.min_covariance_fraction, previous) {
        let sa = alpha.sqrt();
        let l: Vec<f64> = prev.cholesky().iter().map(|x| x * sa).collect();
        floor_active |= floor_covariance(&mut cov, &l, dw)?;
    }
    let minv = cfg.min_variance_for(dw)?;
    let mut l = vec![0.0; dw * dw];
    for j in 0..dw {
        l[j * dw + j] = minv[j].sqrt();
    }
    floor_active |= floor_covariance(&mut cov, &l, dw)?;

    let policy = LinearGaussianPolicy::from_parts(features.clone(), s.w.clone(), cov)?;
    Ok((policy, c, floor_active, entropy_active))
}
