//! Settings of one REPS update ([`RepsConfig`]) and the two choices it names: the value
//! features φ(s) of the dual's context constraint (Eq. 15, [`ValueFeatures`]) and the bias
//! correction c of the weighted residual covariance ([`CovarianceCorrection`], see
//! [`super::correction`]).

use crate::error::{RepsError, Result};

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

/// How the entropy bound (`max_entropy_decrease`) restores the entropy a fit lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EntropyBoundShape {
    /// Σ_new ← c Σ_fit, one factor c for every direction (the fitted shape kept). Directions
    /// the reward does not select (e.g. the arm's null space) are inflated by c each time the
    /// bound is active. Default.
    #[default]
    Uniform,
    /// Σ_new ← (1 − t) Σ_fit + t Σ_old, the least t ∈ [0, 1] with ΔH ≥ −γ: each direction
    /// stays between its fitted and its previous spread, so a direction the fit left alone is
    /// not inflated.
    TowardsPrevious,
}

/// How the outer problem, the temperature η with KL(p_η‖q) = ε, is solved
/// ([`super::temperature`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TemperatureSearch {
    /// Bracketing by steps doubling in log η, then Illinois regula falsi on
    /// h(t) = ln KL(e^t) − ln ε (the paper update's search). Default.
    #[default]
    Bracket,
    /// Safeguarded Newton on h(t) with the exact slope of the profile,
    /// dKL*/dt = −Var_p^res(a/η) (the weighted variance of a_i/η left after regressing it on the
    /// whitened value features z_i), aimed at the middle of the accepted band, each inner solve
    /// started from the first-order prediction du*/dt = −η Cov_p[z]⁻¹ Cov_p[z, a/η] of the
    /// previous one. Same acceptance (ε (1 − tol) ≤ KL ≤ ε, the bracket end with KL ≤ ε
    /// returned) and the same fall-back to bisection whenever a step would leave the bracket.
    Newton,
}

/// Settings of [`super::reps_update`].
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
    /// Optional maximum variance per ω dimension (length 1 or D_ω; each entry ≥ the
    /// `min_variance` entry): Σ_new ⪯ diag(u) in the Loewner order. Default `None`.
    pub max_variance: Option<Vec<f64>>,
    /// Optional α ∈ (0, 1]: enforce Σ_new ⪰ α Σ_old. Default `None`.
    pub min_covariance_fraction: Option<f64>,
    /// Optional γ ≥ 0 (nats): bound the entropy decrease of one update,
    /// H(π_new) ≥ H(π_old) − γ, by scaling the fitted Σ_ω uniformly (module docs). Default
    /// `None` (unbounded, the paper).
    pub max_entropy_decrease: Option<f64>,
    /// How the entropy bound restores entropy. Default [`EntropyBoundShape::Uniform`].
    pub entropy_bound_shape: EntropyBoundShape,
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
    /// Where the temperature search starts, η in normalised-reward units (within
    /// `eta_bounds`), e.g. the η of a previous update on similar samples (a warm start).
    /// Default `None`: η₀ = 1/√(2ε).
    pub initial_eta: Option<f64>,
    /// The first step of the temperature search's bracketing, a factor on η (> 1; the step
    /// doubles in log η after each evaluation). Default 2; a warm start wants a smaller one.
    pub initial_eta_factor: f64,
    /// The regula falsi aims at the middle of the accepted band, KL = ε (1 − `kl_tolerance`/2),
    /// instead of KL = ε (from which it approaches the band from one side only, often with
    /// several evaluations just above ε), and the bracketing steps after the first follow the
    /// secant of the last two evaluations (1.5× its predicted distance to the root, at most
    /// doubled) instead of doubling. Default false.
    pub secant_in_band: bool,
    /// How η is found. Default [`TemperatureSearch::Bracket`].
    pub temperature_search: TemperatureSearch,
    /// Where the inner problem of the first η evaluation starts: ν in the original value
    /// features φ(s) and normalised-reward units (length K, e.g. `nu_normalized` of a previous
    /// update on similar samples), projected onto the whitened directions kept
    /// (u₀ = Λ^{1/2} Vᵀ ν₀). A ν of another length is ignored. Default `None`: ν₀ = 0.
    pub initial_nu: Option<Vec<f64>>,
}

impl Default for RepsConfig {
    fn default() -> Self {
        Self {
            epsilon: 0.5,
            kl_tolerance: 1e-3,
            ridge: 1e-6,
            min_variance: vec![1e-10],
            max_variance: None,
            min_covariance_fraction: None,
            max_entropy_decrease: None,
            entropy_bound_shape: EntropyBoundShape::Uniform,
            covariance_samples: None,
            value_features: ValueFeatures::PolicyFeatures,
            covariance_correction: CovarianceCorrection::Leverage,
            eta_bounds: (1e-8, 1e8),
            max_outer_iterations: 100,
            max_inner_iterations: 50,
            inner_tolerance: 1e-10,
            initial_eta: None,
            initial_eta_factor: 2.0,
            secant_in_band: false,
            temperature_search: TemperatureSearch::Bracket,
            initial_nu: None,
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
        if let Some(u) = &self.max_variance {
            if u.is_empty() {
                return bad("max_variance", "must have length 1 or D_ω".into());
            }
            if let Some(v) = u.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
                return bad("max_variance", format!("entry {v} must be finite and > 0"));
            }
            let lo = |j: usize| self.min_variance[if self.min_variance.len() == 1 { 0 } else { j.min(self.min_variance.len() - 1) }];
            if let Some((j, v)) = u.iter().enumerate().find(|(j, v)| **v < lo(*j)) {
                return bad("max_variance", format!("entry {j} ({v}) is below the minimum variance {}", lo(j)));
            }
        }
        if let Some(a) = self.min_covariance_fraction
            && !(a > 0.0 && a <= 1.0)
        {
            return bad("min_covariance_fraction", format!("{a} must be in (0, 1]"));
        }
        if let Some(g) = self.max_entropy_decrease
            && !(g.is_finite() && g >= 0.0)
        {
            return bad("max_entropy_decrease", format!("{g} must be finite and ≥ 0"));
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
        if let Some(e) = self.initial_eta
            && !(e > 0.0 && e.is_finite())
        {
            return bad("initial_eta", format!("{e} must be finite and > 0"));
        }
        if let Some(nu) = &self.initial_nu
            && let Some(v) = nu.iter().find(|v| !v.is_finite())
        {
            return bad("initial_nu", format!("entry {v} must be finite"));
        }
        if !(self.initial_eta_factor > 1.0 && self.initial_eta_factor.is_finite()) {
            return bad("initial_eta_factor", format!("{} must be finite and > 1", self.initial_eta_factor));
        }
        Ok(())
    }

    pub(super) fn min_variance_for(&self, d: usize) -> Result<Vec<f64>> {
        match self.min_variance.len() {
            1 => Ok(vec![self.min_variance[0]; d]),
            n if n == d => Ok(self.min_variance.clone()),
            n => Err(RepsError::DimensionMismatch { what: "min_variance", expected: d, got: n }),
        }
    }

    /// `max_variance` for D_ω = d (`None` without a ceiling).
    pub(super) fn max_variance_for(&self, d: usize) -> Result<Option<Vec<f64>>> {
        match self.max_variance.as_deref() {
            None => Ok(None),
            Some([u]) => Ok(Some(vec![*u; d])),
            Some(u) if u.len() == d => Ok(Some(u.to_vec())),
            Some(u) => Err(RepsError::DimensionMismatch { what: "max_variance", expected: d, got: u.len() }),
        }
    }
}
