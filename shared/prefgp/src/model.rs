//! The preference GP model: data, MAP fit and predictions (paper Sec. III-A.2, Eqs. 6–9).
//!
//! * Prior (Eq. 6): `R_o ~ GP(0, k_SE)` over outcomes `O = {o_1..o_N} ⊂ R^D`.
//! * Likelihood: `p(v ≻ u | R_o) = Φ((R_o(v) − R_o(u)) / (√2 σ_h))`, from the noisy utility
//!   `y(o) = R_o(o) + ε`, `ε ~ N(0, σ_h²)`.
//! * Posterior (Laplace at the MAP): `N(r_MAP, (K⁻¹ + Γ_MAP)⁻¹)`, `Γ_MAP = Aᵀ Λ A`.
//! * Predictive (Eqs. 7, 8): `R̄* = K*ᵀ K⁻¹ r_MAP = K*ᵀ Aᵀ α` and
//!   `Σ* = K** − K*ᵀ (K + Γ⁻¹)⁻¹ K* = K** − (A K*)ᵀ Λ^½ B⁻¹ Λ^½ (A K*)`, computed as
//!   `K** − VᵀV` with `V = L⁻¹ Λ^½ A K*` (GPML Alg. 3.2), so neither `K⁻¹` nor `Γ⁻¹` is formed.
//! * Predictive preference (Eq. 9): `p(r ≻ s | D) = Φ((µ*_r − µ*_s)/σ*)`,
//!   `σ*² = 2σ_h² + Σ*_rr + Σ*_ss − 2Σ*_rs`.

use crate::kernel::{PrefKernel, comparison_gram, gram};
use crate::laplace::{Laplace, NewtonOptions, newton};
use crate::linalg::{Scratch, solve_l};
use crate::normal::normal_cdf;
use crate::PrefGpError;

/// Hyper-parameters `θ = (σ_f, σ_h, ℓ_1..ℓ_D)` and, optionally, the linear term's `w_1..w_D`.
///
/// Only the ratio `σ_f/σ_h` is identifiable from preferences (scaling `R_o` by `c` together with
/// `σ_f, σ_h` leaves every likelihood unchanged); see [`crate::ScaleMode`].
#[derive(Clone, Debug, PartialEq)]
pub struct PreferenceHyper {
    /// Signal standard deviation `σ_f` of the SE kernel (Eq. 2).
    pub sigma_f: f64,
    /// Preference noise `σ_h` (utility noise `ε ~ N(0, σ_h²)`; Eq. 9).
    pub sigma_h: f64,
    /// ARD length-scales `ℓ_d`, one per outcome dimension.
    pub lengthscales: Vec<f64>,
    /// Prior standard deviations `w_d` of the linear term's slopes (the kernel adds
    /// `Σ_d w_d² x_d x'_d`; see the `kernel` module), one per outcome dimension, or empty for
    /// the paper's SE kernel alone.
    pub linear: Vec<f64>,
}

impl PreferenceHyper {
    /// The same length-scale `ell` in every one of `dim` dimensions.
    pub fn isotropic(dim: usize, sigma_f: f64, sigma_h: f64, ell: f64) -> Self {
        Self { sigma_f, sigma_h, lengthscales: vec![ell; dim], linear: Vec::new() }
    }

    pub(crate) fn validate(&self, dim: usize) -> Result<(), PrefGpError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.sigma_f) {
            return Err(PrefGpError::InvalidHyper { name: "sigma_f", value: self.sigma_f });
        }
        if !ok(self.sigma_h) {
            return Err(PrefGpError::InvalidHyper { name: "sigma_h", value: self.sigma_h });
        }
        if self.lengthscales.len() != dim {
            return Err(PrefGpError::LengthscaleCount { expected: dim, got: self.lengthscales.len() });
        }
        if let Some(&l) = self.lengthscales.iter().find(|&&l| !ok(l)) {
            return Err(PrefGpError::InvalidHyper { name: "lengthscale", value: l });
        }
        if !self.linear.is_empty() && self.linear.len() != dim {
            return Err(PrefGpError::LengthscaleCount { expected: dim, got: self.linear.len() });
        }
        if let Some(&w) = self.linear.iter().find(|&&w| !ok(w)) {
            return Err(PrefGpError::InvalidHyper { name: "linear slope std", value: w });
        }
        Ok(())
    }
}

/// Result of [`PreferenceGp::fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitReport {
    /// Newton iterations taken (0 when the warm start was already the MAP).
    pub newton_iterations: usize,
    /// `‖∇_r ln p(r | D)‖₂` at `r_MAP`.
    pub gradient_norm: f64,
    /// Whether the gradient tolerance was reached.
    pub converged: bool,
    /// Laplace-approximated `ln p(D | θ)`.
    pub log_evidence: f64,
    /// Jitter that had to be added to `B` (normally 0).
    pub jitter: f64,
    /// Outcomes `N` and preferences `M` in the fit.
    pub outcomes: usize,
    /// Number of preferences `M` in the fit.
    pub preferences: usize,
}

/// Posterior state of the last fit.
#[derive(Clone, Debug, Default)]
pub(crate) struct FitState {
    /// Preferences included (a prefix of `PreferenceGp::pairs`).
    pub m: usize,
    /// `C = A K Aᵀ`, column-major `m × m`.
    pub c: Vec<f64>,
    pub lap: Laplace,
}

/// One outcome's part of a joint predictive ([`PreferenceGp::predictive_column`]).
pub(crate) struct PredictiveColumn {
    pub(crate) mean: f64,
    pub(crate) whitened: Vec<f64>,
    pub(crate) variance: f64,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()
}

/// Gaussian-process preference model with a Laplace posterior (see the module docs).
#[derive(Clone, Debug)]
pub struct PreferenceGp {
    pub(crate) dim: usize,
    pub(crate) hyper: PreferenceHyper,
    pub(crate) kernel: PrefKernel,
    /// Outcomes, row-major `N × D`.
    pub(crate) x: Vec<f64>,
    /// Preferences `(winner, loser)`.
    pub(crate) pairs: Vec<(usize, usize)>,
    pub(crate) state: FitState,
    /// `r_MAP` at all outcomes (outcomes added after the fit are predicted by the kernel).
    pub(crate) mean: Vec<f64>,
    pub(crate) newton_options: NewtonOptions,
}

impl PreferenceGp {
    /// An empty model over `dim`-dimensional outcomes.
    pub fn new(dim: usize, hyper: PreferenceHyper) -> Result<Self, PrefGpError> {
        if dim == 0 {
            return Err(PrefGpError::ZeroDimension);
        }
        hyper.validate(dim)?;
        Ok(Self {
            dim,
            kernel: PrefKernel::new(&hyper)?,
            hyper,
            x: Vec::new(),
            pairs: Vec::new(),
            state: FitState::default(),
            mean: Vec::new(),
            newton_options: NewtonOptions::default(),
        })
    }

    /// Outcome dimension `D`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of outcomes `N`.
    pub fn num_outcomes(&self) -> usize {
        self.mean.len()
    }

    /// Number of preferences `M` (including those not yet fitted).
    pub fn num_preferences(&self) -> usize {
        self.pairs.len()
    }

    /// Current hyper-parameters.
    pub fn hyper(&self) -> &PreferenceHyper {
        &self.hyper
    }

    /// The outcome with index `i`.
    pub fn outcome(&self, i: usize) -> Option<&[f64]> {
        self.x.get(i * self.dim..(i + 1) * self.dim)
    }

    /// All preferences `(winner, loser)`.
    pub fn preferences(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    /// Newton controls used by [`Self::fit`] (and the KL refits).
    pub fn set_newton_options(&mut self, opts: NewtonOptions) -> Result<(), PrefGpError> {
        if opts.max_iterations == 0 || !(opts.gradient_tolerance > 0.0) {
            return Err(PrefGpError::InvalidOption("Newton options need max_iterations ≥ 1 and gradient_tolerance > 0"));
        }
        self.newton_options = opts;
        Ok(())
    }

    /// Replaces the hyper-parameters and refits the MAP (warm-started).  On error the previous
    /// hyper-parameters and posterior are kept.
    pub fn set_hyper(&mut self, hyper: PreferenceHyper) -> Result<FitReport, PrefGpError> {
        hyper.validate(self.dim)?;
        let kernel = PrefKernel::new(&hyper)?;
        let old_hyper = std::mem::replace(&mut self.hyper, hyper);
        let old_kernel = std::mem::replace(&mut self.kernel, kernel);
        match self.fit() {
            Ok(r) => Ok(r),
            Err(e) => {
                self.hyper = old_hyper;
                self.kernel = old_kernel;
                Err(e)
            }
        }
    }

    /// Number of preferences added since the last fit (0 when the posterior is current).
    pub fn pending_preferences(&self) -> usize {
        self.pairs.len() - self.state.m
    }

    pub(crate) fn require_current(&self) -> Result<(), PrefGpError> {
        match self.pending_preferences() {
            0 => Ok(()),
            pending => Err(PrefGpError::Stale { pending }),
        }
    }

    pub(crate) fn check_point(&self, o: &[f64]) -> Result<(), PrefGpError> {
        if o.len() != self.dim {
            return Err(PrefGpError::DimensionMismatch { expected: self.dim, got: o.len() });
        }
        if let Some((component, &value)) = o.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PrefGpError::NonFiniteOutcome { component, value });
        }
        Ok(())
    }

    pub(crate) fn check_index(&self, i: usize) -> Result<(), PrefGpError> {
        if i >= self.num_outcomes() {
            return Err(PrefGpError::UnknownOutcome { index: i, count: self.num_outcomes() });
        }
        Ok(())
    }

    /// Adds an outcome `o ∈ R^D` and returns its index.  The posterior stays current: an outcome
    /// without preferences does not change `α`, and its reward `R̄(o) = K*ᵀ Aᵀ α` is appended to
    /// [`Self::mean_at_outcomes`] at once.
    pub fn add_outcome(&mut self, o: &[f64]) -> Result<usize, PrefGpError> {
        self.check_point(o)?;
        let mu = self.mean_from_fit(o);
        self.x.extend_from_slice(o);
        self.mean.push(mu);
        Ok(self.mean.len() - 1)
    }

    /// Adds the preference `winner ≻ loser` (indices into the outcomes).  Repeated and
    /// contradicting preferences are allowed (they are independent noisy observations).
    pub fn add_preference(&mut self, winner: usize, loser: usize) -> Result<(), PrefGpError> {
        self.check_index(winner)?;
        self.check_index(loser)?;
        if winner == loser {
            return Err(PrefGpError::SelfPair { index: winner });
        }
        self.pairs.push((winner, loser));
        Ok(())
    }

    /// `√2 σ_h`.
    pub(crate) fn noise_scale(&self) -> f64 {
        std::f64::consts::SQRT_2 * self.hyper.sigma_h
    }

    /// Computes the MAP `r_MAP` over all `N` outcomes by Newton's method, warm-started from the
    /// previous MAP, and the Laplace posterior `N(r_MAP, (K⁻¹ + Γ_MAP)⁻¹)`.
    pub fn fit(&mut self) -> Result<FitReport, PrefGpError> {
        let n = self.num_outcomes();
        let m = self.pairs.len();
        let mut kmat = Vec::new();
        gram(&self.x, self.dim, &self.kernel, &mut kmat);
        let mut c = Vec::new();
        comparison_gram(&kmat, n, &self.pairs, &mut c);
        // Warm start from the previous MAP (new preferences start at α_k = 0); `newton` falls
        // back to α = 0 if that is better (e.g. after a large change of θ).
        let mut warm = vec![0.0; m];
        let old = self.state.lap.alpha.len().min(m);
        warm[..old].copy_from_slice(&self.state.lap.alpha[..old]);
        let mut scratch = Scratch::default();
        let lap = newton(&c, &self.pairs, n, self.noise_scale(), &warm, &self.newton_options, &mut scratch)?;
        // r_MAP = K Aᵀ α.
        let mut a = vec![0.0; n];
        for (k, &(v, u)) in self.pairs.iter().enumerate() {
            a[v] += lap.alpha[k];
            a[u] -= lap.alpha[k];
        }
        for i in 0..n {
            let col = &kmat[i * n..(i + 1) * n];
            self.mean[i] = col.iter().zip(&a).map(|(k, a)| k * a).sum();
        }
        if self.mean.iter().any(|v| !v.is_finite()) {
            return Err(PrefGpError::NonFinite("r_MAP"));
        }
        let report = FitReport {
            newton_iterations: lap.iterations,
            gradient_norm: lap.gradient_norm,
            converged: lap.converged,
            log_evidence: lap.log_evidence(),
            jitter: lap.jitter,
            outcomes: n,
            preferences: m,
        };
        self.state = FitState { m, c, lap };
        Ok(report)
    }

    /// `R̄(o_i) = r_MAP` at every outcome, as of the last fit (prior mean 0 before any fit).
    pub fn mean_at_outcomes(&self) -> &[f64] {
        &self.mean
    }

    /// The posterior mean as weights on the stored outcomes: `R̄(o) = Σ_i β_i k(o, o_i)` with
    /// `β_i = Σ_k α_k ([v_k = i] − [u_k = i])` over the fitted preferences v_k ≻ u_k (the same
    /// µ as [`Self::predict`], Eq. 7, regrouped by outcome). Length `N`; all 0 before a fit.
    /// With it and the kernel's hyper-parameters, another process evaluates R̄ anywhere.
    pub fn outcome_weights(&self) -> Vec<f64> {
        let mut beta = vec![0.0; self.num_outcomes()];
        let m = self.state.m;
        for (&(v, u), a) in self.pairs[..m].iter().zip(&self.state.lap.alpha) {
            beta[v] += a;
            beta[u] -= a;
        }
        beta
    }

    /// The linear term's part of R̄ as slopes: `R̄(o) = Σ_i β_i k_SE(o, o_i) + Σ_d c_d o_d` with
    /// `c_d = w_d² Σ_i β_i o_i,d` ([`Self::outcome_weights`]' β). Empty without a linear term.
    pub fn linear_coefficients(&self) -> Vec<f64> {
        if self.kernel.linear_sq.is_empty() {
            return Vec::new();
        }
        let beta = self.outcome_weights();
        (0..self.dim)
            .map(|d| self.kernel.linear_sq[d] * beta.iter().enumerate().map(|(i, b)| b * self.x[i * self.dim + d]).sum::<f64>())
            .collect()
    }

    /// The Laplace posterior covariance of the linear term's slopes c (row-major `D × D`; empty
    /// without a linear term). With `f = g + X c`, `c ~ N(0, diag(w²))`, the slopes' covariance
    /// with the compared differences is `q_d,k = w_d² (x_{v_k,d} − x_{u_k,d})`, so by the same
    /// algebra as [`Self::predict`]'s variance
    /// `Σ_c = diag(w²) − (L⁻¹ Λ^½ q_d)ᵀ (L⁻¹ Λ^½ q_e)`. `(o − o′)ᵀ Σ_c (o − o′)` is the posterior
    /// variance of the trend's part of `R̄(o) − R̄(o′)`: how far the answers pin the direction
    /// the trend would move an outcome.
    pub fn linear_slope_covariance(&self) -> Vec<f64> {
        let dim = self.dim;
        if self.kernel.linear_sq.is_empty() {
            return Vec::new();
        }
        let m = self.state.m;
        let columns: Vec<Vec<f64>> = (0..dim)
            .map(|d| {
                let w2 = self.kernel.linear_sq[d];
                let mut q: Vec<f64> = self.pairs[..m].iter().map(|&(v, u)| w2 * (self.x[v * dim + d] - self.x[u * dim + d])).collect();
                if m > 0 {
                    self.whiten(&mut q);
                }
                q
            })
            .collect();
        let mut cov = vec![0.0; dim * dim];
        for d in 0..dim {
            for e in 0..dim {
                let prior = if d == e { self.kernel.linear_sq[d] } else { 0.0 };
                cov[d * dim + e] = prior - dot(&columns[d], &columns[e]);
            }
        }
        cov
    }

    /// `∇_r ln p(r | D)` at `r_MAP` (length `N`), i.e. `Aᵀ(∇_g ln p(D|g) − α)`; zero at the MAP.
    pub fn map_gradient(&self) -> Vec<f64> {
        let mut out = vec![0.0; self.num_outcomes()];
        let lap = &self.state.lap;
        for (k, &(v, u)) in self.pairs[..self.state.m].iter().enumerate() {
            let d = lap.beta[k] - lap.alpha[k];
            out[v] += d;
            out[u] -= d;
        }
        out
    }

    /// Laplace-approximated `ln p(D | θ)` of the last fit.
    pub fn log_evidence(&self) -> f64 {
        self.state.lap.log_evidence()
    }

    /// `q*_k = k(o, v_k) − k(o, u_k)` (the column `A K*` of Eq. 8) over the fitted preferences.
    fn comparison_kernel(&self, o: &[f64], q: &mut Vec<f64>) {
        let m = self.state.m;
        q.clear();
        q.extend(self.pairs[..m].iter().map(|&(v, u)| {
            let xv = &self.x[v * self.dim..(v + 1) * self.dim];
            let xu = &self.x[u * self.dim..(u + 1) * self.dim];
            self.kernel.eval(o, xv) - self.kernel.eval(o, xu)
        }));
    }

    fn mean_from_fit(&self, o: &[f64]) -> f64 {
        let mut q = Vec::new();
        self.comparison_kernel(o, &mut q);
        q.iter().zip(&self.state.lap.alpha).map(|(q, a)| q * a).sum()
    }

    /// `v = L⁻¹ Λ^½ q`.
    fn whiten(&self, q: &mut [f64]) {
        let lap = &self.state.lap;
        for (qk, s) in q.iter_mut().zip(&lap.sqrt_lambda) {
            *qk *= s;
        }
        solve_l(&lap.chol, q.len(), q);
    }

    /// Predictive mean and variance of the latent reward at any outcome `o` (Eqs. 7, 8 for a
    /// single point): `µ = K*ᵀ Aᵀ α`, `σ² = k(o, o) − ‖L⁻¹ Λ^½ A K*‖²` (clamped at 0).
    pub fn predict(&self, o: &[f64]) -> Result<(f64, f64), PrefGpError> {
        self.check_point(o)?;
        let mut q = Vec::new();
        self.comparison_kernel(o, &mut q);
        let mu = q.iter().zip(&self.state.lap.alpha).map(|(q, a)| q * a).sum();
        self.whiten(&mut q);
        let var = (self.kernel.diag(o) - q.iter().map(|v| v * v).sum::<f64>()).max(0.0);
        Ok((mu, var))
    }

    /// The predictive variance of the latent reward at every stored outcome (as [`Self::predict`]
    /// at each: O(N·M²) for N outcomes and M fitted preferences).
    pub fn variance_at_outcomes(&self) -> Vec<f64> {
        let mut q = Vec::new();
        (0..self.num_outcomes())
            .map(|i| {
                let o = &self.x[i * self.dim..(i + 1) * self.dim];
                self.comparison_kernel(o, &mut q);
                self.whiten(&mut q);
                (self.kernel.diag(o) - q.iter().map(|v| v * v).sum::<f64>()).max(0.0)
            })
            .collect()
    }

    /// Joint predictive `N(R̄*, Σ*)` of the latent rewards at two outcomes `r`, `s` (Eqs. 7, 8).
    pub fn predict_pair(&self, r: &[f64], s: &[f64]) -> Result<([f64; 2], [[f64; 2]; 2]), PrefGpError> {
        self.check_point(r)?;
        self.check_point(s)?;
        Ok(self.pair_from_columns(r, &self.predictive_column(r), s, &self.predictive_column(s)))
    }

    /// The predictive mean, the whitened column `v = L⁻¹ Λ^½ A K*` and the variance at `o`
    /// (what [`Self::predict_pair`] needs of one outcome; computed once for an outcome paired
    /// with many).
    pub(crate) fn predictive_column(&self, o: &[f64]) -> PredictiveColumn {
        let mut q = Vec::new();
        self.comparison_kernel(o, &mut q);
        let mean = q.iter().zip(&self.state.lap.alpha).map(|(q, a)| q * a).sum();
        self.whiten(&mut q);
        let variance = (self.kernel.diag(o) - dot(&q, &q)).max(0.0);
        PredictiveColumn { mean, whitened: q, variance }
    }

    /// The joint predictive of `r` and `s` from their columns.
    pub(crate) fn pair_from_columns(&self, r: &[f64], cr: &PredictiveColumn, s: &[f64], cs: &PredictiveColumn) -> ([f64; 2], [[f64; 2]; 2]) {
        let srs = self.kernel.eval(r, s) - dot(&cr.whitened, &cs.whitened);
        // Keep the 2 × 2 matrix positive semi-definite under rounding.
        let bound = (cr.variance * cs.variance).sqrt();
        let srs = srs.clamp(-bound, bound);
        ([cr.mean, cs.mean], [[cr.variance, srs], [srs, cs.variance]])
    }

    /// Predictive preference `p(r ≻ s | D) = Φ((µ*_r − µ*_s)/σ*)`,
    /// `σ*² = 2σ_h² + Σ*_rr + Σ*_ss − 2Σ*_rs` (Eq. 9), for outcome points `r`, `s`.
    pub fn preference_probability(&self, r: &[f64], s: &[f64]) -> Result<f64, PrefGpError> {
        let (mu, cov) = self.predict_pair(r, s)?;
        let var = 2.0 * self.hyper.sigma_h * self.hyper.sigma_h + cov[0][0] + cov[1][1] - 2.0 * cov[0][1];
        Ok(normal_cdf((mu[0] - mu[1]) / var.max(f64::MIN_POSITIVE).sqrt()))
    }

    /// [`Self::preference_probability`] for two stored outcomes (by index).
    pub fn preference_probability_indices(&self, r: usize, s: usize) -> Result<f64, PrefGpError> {
        self.check_index(r)?;
        self.check_index(s)?;
        let (or, os) = (self.x[r * self.dim..(r + 1) * self.dim].to_vec(), &self.x[s * self.dim..(s + 1) * self.dim]);
        self.preference_probability(&or, os)
    }
}
