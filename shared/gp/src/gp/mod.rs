//! Exact GP regression for the context-parameter reward model (paper Sec. III-A.1, Eqs. 1–5).
//!
//! Model: `R(x) ~ GP(m, k_SE)` with targets `y_i = R(x_i) + ε_i`, `ε_i ~ N(0, σ_n²)` (Eq. 1).
//! The mean `m` is zero as in the paper, or optionally the sample mean of the targets
//! ([`MeanFunction::SampleMean`]). With `K_y = K + σ_n² I = L Lᵀ` (plus jitter, see
//! [`crate::cholesky`]) and `α = K_y⁻¹ (y − m)`:
//!
//! ```text
//! µ_R(x_*)  = m + k_*ᵀ α                               (Eq. 4)
//! σ_R²(x_*) = k_** − k_*ᵀ K_y⁻¹ k_* = k_** − ‖L⁻¹k_*‖²    (Eq. 5, latent: no σ_n²)
//! log p(y | X, θ) = −½ (y−m)ᵀ α − Σ_i log L_ii − (N/2) log 2π
//! ∂ log p / ∂θ_j  = ½ tr((ααᵀ − K_y⁻¹) ∂K_y/∂θ_j)
//! ```
//!
//! with `θ = (log σ_f, log σ_n, log ℓ_1, …, log ℓ_D)`.
//!
//! Responsibilities of this module: storing the data (row-major inputs), keeping the factor and
//! `α` up to date — [`GpRegression::push`] in O(N²) by rank extension,
//! [`GpRegression::set_targets`] in O(N²) without refactoring, [`GpRegression::set_hyper`] with
//! a full O(N³) refactor — prediction (single and batched with explicit scratch), the log
//! marginal likelihood with its analytic gradient, and ML-II hyper-parameter fitting
//! ([`GpRegression::fit_hyperparameters`]) with the bounded L-BFGS of [`crate::optimize`].
//!
//! **Per-target noise** (heteroscedastic targets): each target may carry an extra noise
//! variance v_i ≥ 0 on top of σ_n², `K_y = K + diag(σ_n² + v_i)` ([`GpRegression::push_with_noise`],
//! [`GpRegression::set_targets_and_noise`]); with every v_i = 0 the model is the one above bit
//! for bit. A target with a large v_i moves the posterior little: it is how a reward estimate
//! that carries its own uncertainty (the outcome model's posterior variance of R̄(o_i)) enters.
//!
//! Files: this one holds the model (data, factor, weights and their updates); [`hyper`] the
//! hyper-parameters `θ`; [`predict`] Eqs. 4–5; [`likelihood`] the log marginal likelihood and
//! its gradient; [`fit`] ML-II.

mod fit;
mod hyper;
mod likelihood;
mod predict;

use std::sync::OnceLock;

use faer::Mat;

use crate::cholesky::{CholeskyFactor, JitterPolicy};
use crate::kernel::SeArd;
use crate::GpError;

pub use fit::{
    CvCheck, HyperBounds, HyperFitOptions, HyperFitReport, LengthscaleParam, PruneCriterion, PruneOptions, PruneReport, PruneStep, RandomStarts,
    Relevance,
    RestartReport,
};
pub use likelihood::LooPredictive;
pub use hyper::Hyper;
pub use predict::{PredictScratch, Prediction};

/// Prior mean function `m(x)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MeanFunction {
    /// `m(x) = 0` (the paper's choice).
    #[default]
    Zero,
    /// `m(x) = ȳ`, the sample mean of the current targets (treated as a constant, not a
    /// hyper-parameter; it follows [`GpRegression::set_targets`] and [`GpRegression::push`]).
    SampleMean,
}

/// Model options that are not hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GpConfig {
    /// Prior mean function. Default [`MeanFunction::Zero`].
    pub mean: MeanFunction,
    /// Jitter escalation for the Cholesky factor.
    pub jitter: JitterPolicy,
}

/// GP regression model; see the module documentation.
#[derive(Debug, Clone)]
pub struct GpRegression {
    dim: usize,
    hyper: Hyper,
    kernel: SeArd,
    config: GpConfig,
    /// Row-major `N × D` inputs.
    x: Vec<f64>,
    y: Vec<f64>,
    /// Extra noise variance v_i of each target (module docs); 0 for a plain target.
    noise: Vec<f64>,
    /// Centre subtracted from inputs in the scaled copy (improves the accuracy of the
    /// `‖a‖² + ‖b‖² − 2aᵀb` expansion used by `predict_batch`).
    offset: Vec<f64>,
    /// Row-major `(x_i − offset) / ℓ`.
    z: Vec<f64>,
    /// `‖z_i‖²`.
    znorm: Vec<f64>,
    chol: CholeskyFactor,
    /// The prior mean and the weights for the current data and factor. [`GpRegression::push`]
    /// leaves them to be computed on first use (a `set_targets` usually follows at once, so the
    /// push's two O(N²) solves would be thrown away); every other update computes them at once.
    weights: OnceLock<Weights>,
    /// Buffers of invalidated weights, reused by the next computation.
    spare: Weights,
    kbuf: Vec<f64>,
}

/// `m`, `L⁻¹ (y − m)` and `α = K_y⁻¹ (y − m)`.
#[derive(Debug, Clone, Default)]
struct Weights {
    mean: f64,
    white: Vec<f64>,
    alpha: Vec<f64>,
}

fn check_finite(what: &'static str, v: &[f64]) -> Result<(), GpError> {
    match v.iter().position(|a| !a.is_finite()) {
        Some(index) => Err(GpError::NonFinite { what, index }),
        None => Ok(()),
    }
}

impl GpRegression {
    /// Empty model of input dimension `dim` with the default [`GpConfig`] (zero mean).
    pub fn new(dim: usize, hyper: Hyper) -> Result<Self, GpError> {
        Self::with_config(dim, hyper, GpConfig::default())
    }

    /// Empty model with explicit configuration.
    pub fn with_config(dim: usize, hyper: Hyper, config: GpConfig) -> Result<Self, GpError> {
        hyper.validate()?;
        if hyper.dim() != dim {
            return Err(GpError::DimensionMismatch { what: "lengthscales", expected: dim, got: hyper.dim() });
        }
        let kernel = SeArd::new(hyper.sigma_f, hyper.lengthscales.clone())?;
        Ok(Self {
            dim,
            hyper,
            kernel,
            config,
            x: Vec::new(),
            y: Vec::new(),
            noise: Vec::new(),
            offset: vec![0.0; dim],
            z: Vec::new(),
            znorm: Vec::new(),
            chol: CholeskyFactor::empty(config.jitter),
            weights: OnceLock::from(Weights::default()),
            spare: Weights::default(),
            kbuf: Vec::new(),
        })
    }

    /// Model fitted to `inputs` (row-major `N × dim`) and `targets` with fixed `hyper`.
    pub fn from_data(
        dim: usize,
        hyper: Hyper,
        config: GpConfig,
        inputs: &[f64],
        targets: &[f64],
    ) -> Result<Self, GpError> {
        let mut gp = Self::with_config(dim, hyper, config)?;
        if inputs.len() != targets.len() * dim {
            return Err(GpError::DimensionMismatch { what: "inputs", expected: targets.len() * dim, got: inputs.len() });
        }
        check_finite("inputs", inputs)?;
        check_finite("targets", targets)?;
        gp.x = inputs.to_vec();
        gp.y = targets.to_vec();
        gp.noise = vec![0.0; targets.len()];
        gp.rebuild(0.0)?;
        Ok(gp)
    }

    /// Number of observations `N`.
    pub fn len(&self) -> usize {
        self.y.len()
    }

    /// Whether there are no observations.
    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }

    /// Input dimension `D`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Current hyper-parameters.
    pub fn hyper(&self) -> &Hyper {
        &self.hyper
    }

    /// Model configuration.
    pub fn config(&self) -> &GpConfig {
        &self.config
    }

    /// Kernel built from the current hyper-parameters.
    pub fn kernel(&self) -> &SeArd {
        &self.kernel
    }

    /// Row-major `N × D` inputs.
    pub fn inputs(&self) -> &[f64] {
        &self.x
    }

    /// Targets `y` (for the reward model: `R̄(o_i)`).
    pub fn targets(&self) -> &[f64] {
        &self.y
    }

    /// Value of the prior mean `m` currently used.
    pub fn prior_mean(&self) -> f64 {
        self.weights().mean
    }

    /// The Cholesky factor of `K + σ_n² I (+ jitter)`.
    pub fn factor(&self) -> &CholeskyFactor {
        &self.chol
    }

    /// `α = K_y⁻¹ (y − m)`.
    pub fn alpha(&self) -> &[f64] {
        &self.weights().alpha
    }

    /// The current weights, computed now if an update left them for later.
    fn weights(&self) -> &Weights {
        self.weights.get_or_init(|| self.compute_weights(Weights::default()))
    }

    /// Fills `w` with the prior mean and the weights of the current targets and factor.
    fn compute_weights(&self, mut w: Weights) -> Weights {
        w.mean = self.compute_mean();
        w.white.clear();
        w.white.extend(self.y.iter().map(|y| y - w.mean));
        self.chol.solve_lower_in_place(&mut w.white);
        w.alpha.clear();
        w.alpha.extend_from_slice(&w.white);
        self.chol.solve_upper_in_place(&mut w.alpha);
        w
    }

    /// Marks the weights stale; they are computed on first use.
    fn invalidate_weights(&mut self) {
        if let Some(w) = self.weights.take() {
            self.spare = w;
        }
    }

    fn compute_mean(&self) -> f64 {
        match self.config.mean {
            MeanFunction::Zero => 0.0,
            MeanFunction::SampleMean if self.y.is_empty() => 0.0,
            MeanFunction::SampleMean => self.y.iter().sum::<f64>() / self.y.len() as f64,
        }
    }

    /// Recomputes `m`, `L⁻¹(y − m)` and `α` from the current factor: O(N²).
    fn refresh_weights(&mut self) {
        let buffers = match self.weights.take() {
            Some(w) => w,
            None => std::mem::take(&mut self.spare),
        };
        self.weights = OnceLock::from(self.compute_weights(buffers));
    }

    fn scaled_row(&self, x: &[f64], out: &mut [f64]) -> f64 {
        let mut s = 0.0;
        for d in 0..self.dim {
            let v = (x[d] - self.offset[d]) / self.hyper.lengthscales[d];
            out[d] = v;
            s += v * v;
        }
        s
    }

    /// Rebuilds the scaled inputs, the Gram matrix and the factor from scratch (O(N³)),
    /// committing only on success.
    fn rebuild(&mut self, min_jitter: f64) -> Result<(), GpError> {
        let n = self.len();
        let d = self.dim;
        let mut gram = Mat::<f64>::zeros(n, n);
        self.kernel.gram_into(&self.x, gram.as_mut());
        let s2n = self.hyper.sigma_n * self.hyper.sigma_n;
        for i in 0..n {
            gram[(i, i)] += s2n + self.noise[i];
        }
        let chol = CholeskyFactor::factor_with_min_jitter(gram.as_ref(), self.config.jitter, min_jitter)?;
        self.chol = chol;
        self.offset = vec![0.0; d];
        if n > 0 {
            for row in self.x.chunks_exact(d) {
                for (o, v) in self.offset.iter_mut().zip(row) {
                    *o += v;
                }
            }
            for o in self.offset.iter_mut() {
                *o /= n as f64;
            }
        }
        self.z = vec![0.0; n * d];
        self.znorm = vec![0.0; n];
        let mut row = vec![0.0; d];
        for i in 0..n {
            let s = self.scaled_row(&self.x[i * d..(i + 1) * d], &mut row);
            self.z[i * d..(i + 1) * d].copy_from_slice(&row);
            self.znorm[i] = s;
        }
        self.refresh_weights();
        Ok(())
    }

    /// Adds the observation `(x, y)`. The factor is extended by one row in O(N²)
    /// (`l = L⁻¹k_*`, `δ = sqrt(k_** + σ_n² + ε − lᵀl)`); if the new pivot is too small
    /// (e.g. a duplicate input with tiny noise) the model is refactored with escalated jitter.
    /// On error the model is unchanged.
    pub fn push(&mut self, x: &[f64], y: f64) -> Result<(), GpError> {
        self.push_with_noise(x, y, 0.0)
    }

    /// [`push`](Self::push) with the target's extra noise variance `v` ≥ 0 (module docs).
    pub fn push_with_noise(&mut self, x: &[f64], y: f64, v: f64) -> Result<(), GpError> {
        if !(v.is_finite() && v >= 0.0) {
            return Err(GpError::NonFinite { what: "target noise", index: self.len() });
        }
        if x.len() != self.dim {
            return Err(GpError::DimensionMismatch { what: "x", expected: self.dim, got: x.len() });
        }
        check_finite("x", x)?;
        if !y.is_finite() {
            return Err(GpError::NonFinite { what: "y", index: 0 });
        }
        let n = self.len();
        self.kbuf.resize(n, 0.0);
        self.kernel.cross_into(&self.x, x, &mut self.kbuf);
        let c = self.kernel.variance() + self.hyper.sigma_n * self.hyper.sigma_n + v;
        match self.chol.extend(&self.kbuf, c) {
            Ok(()) => {
                self.x.extend_from_slice(x);
                self.y.push(y);
                self.noise.push(v);
                let mut s = 0.0;
                for ((xd, od), ld) in x.iter().zip(&self.offset).zip(&self.hyper.lengthscales) {
                    let v = (xd - od) / ld;
                    self.z.push(v);
                    s += v * v;
                }
                self.znorm.push(s);
                self.invalidate_weights();
                Ok(())
            }
            Err(GpError::NotPositiveDefinite { .. }) => {
                let policy = self.config.jitter;
                let min_jitter = (self.chol.jitter() * policy.growth).max(policy.initial * c);
                self.x.extend_from_slice(x);
                self.y.push(y);
                self.noise.push(v);
                if let Err(e) = self.rebuild(min_jitter) {
                    self.x.truncate(n * self.dim);
                    self.y.truncate(n);
                    self.noise.truncate(n);
                    return Err(e);
                }
                Ok(())
            }
            Err(e) => Err(e),
        }
    }

    /// Replaces all targets (same length as the data) without refactoring: O(N²). Used when
    /// the outcome model re-estimates every `R̄(o_i)`.
    pub fn set_targets(&mut self, y: &[f64]) -> Result<(), GpError> {
        if y.len() != self.len() {
            return Err(GpError::DimensionMismatch { what: "targets", expected: self.len(), got: y.len() });
        }
        check_finite("targets", y)?;
        self.y.copy_from_slice(y);
        self.refresh_weights();
        Ok(())
    }

    /// The extra noise variance v_i of every target (module docs).
    pub fn target_noise(&self) -> &[f64] {
        &self.noise
    }

    /// Replaces all targets and their extra noise variances. O(N²) if the variances are
    /// unchanged, else a refactor (O(N³)). On error the model is unchanged.
    pub fn set_targets_and_noise(&mut self, y: &[f64], v: &[f64]) -> Result<(), GpError> {
        if y.len() != self.len() || v.len() != self.len() {
            return Err(GpError::DimensionMismatch { what: "targets and noise", expected: self.len(), got: y.len().min(v.len()) });
        }
        check_finite("targets", y)?;
        if let Some(i) = v.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(GpError::NonFinite { what: "target noise", index: i });
        }
        if v == self.noise.as_slice() {
            return self.set_targets(y);
        }
        let old = (std::mem::replace(&mut self.y, y.to_vec()), std::mem::replace(&mut self.noise, v.to_vec()));
        if let Err(e) = self.rebuild(0.0) {
            (self.y, self.noise) = old;
            return Err(e);
        }
        Ok(())
    }

    /// Installs new hyper-parameters and refactors (O(N³)). On error the model is unchanged.
    pub fn set_hyper(&mut self, hyper: Hyper) -> Result<(), GpError> {
        hyper.validate()?;
        if hyper.dim() != self.dim {
            return Err(GpError::DimensionMismatch { what: "lengthscales", expected: self.dim, got: hyper.dim() });
        }
        let old = (self.hyper.clone(), self.kernel.clone());
        self.kernel = SeArd::new(hyper.sigma_f, hyper.lengthscales.clone())?;
        self.hyper = hyper;
        if let Err(e) = self.rebuild(0.0) {
            (self.hyper, self.kernel) = old;
            return Err(e);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(n: usize, mean: MeanFunction) -> GpRegression {
        let d = 3;
        let x: Vec<f64> = (0..n * d).map(|i| ((i as f64) * 0.37).sin()).collect();
        let y: Vec<f64> = (0..n).map(|i| ((i as f64) * 0.91).cos() + 0.5).collect();
        let hyper = Hyper::isotropic(d, 1.0, 0.1, 0.8).unwrap();
        GpRegression::from_data(d, hyper, GpConfig { mean, ..GpConfig::default() }, &x, &y).unwrap()
    }

    #[test]
    fn push_leaves_the_weights_for_later_and_they_equal_an_eager_refresh_bit_for_bit() {
        for mean in [MeanFunction::Zero, MeanFunction::SampleMean] {
            let mut gp = model(40, mean);
            gp.push(&[0.2, -0.4, 0.9], 1.7).unwrap();
            assert!(gp.weights.get().is_none(), "push does not solve for the weights");
            let lazy = gp.clone();
            let mut eager = gp.clone();
            let y = eager.targets().to_vec();
            eager.set_targets(&y).unwrap();
            assert!(eager.weights.get().is_some());
            assert_eq!(lazy.alpha(), eager.alpha());
            assert_eq!(lazy.prior_mean().to_bits(), eager.prior_mean().to_bits());
            assert_eq!(lazy.log_marginal_likelihood().to_bits(), eager.log_marginal_likelihood().to_bits());
            let q = [0.1, 0.3, -0.2];
            let (a, b) = (lazy.predict(&q), eager.predict(&q));
            assert_eq!((a.mean.to_bits(), a.variance.to_bits()), (b.mean.to_bits(), b.variance.to_bits()));
            // push + set_targets (the gating's update) ends with the weights of the new targets.
            let y2: Vec<f64> = y.iter().map(|v| v * 0.9 + 0.1).collect();
            gp.set_targets(&y2).unwrap();
            let mut again = model(40, mean);
            again.push(&[0.2, -0.4, 0.9], y2[40]).unwrap();
            let _ = again.alpha(); // computed lazily, then replaced
            again.set_targets(&y2).unwrap();
            assert_eq!(gp.alpha(), again.alpha());
        }
    }
}
