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

use std::sync::OnceLock;

use faer::{Mat, MatMut, MatRef};
use rand::RngExt;

use crate::cholesky::{CholeskyFactor, JitterPolicy, matmul_abt};
use crate::kernel::{SeArd, exp_nonpositive};
use crate::optimize::{LbfgsOptions, Termination, minimize};
use crate::GpError;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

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

/// Hyper-parameters `θ = {σ_f, σ_n, ℓ}` of Eq. 2 and the noise model.
#[derive(Debug, Clone, PartialEq)]
pub struct Hyper {
    /// Signal deviation `σ_f`.
    pub sigma_f: f64,
    /// Noise deviation `σ_n`.
    pub sigma_n: f64,
    /// Length-scales `ℓ_1..ℓ_D`.
    pub lengthscales: Vec<f64>,
}

impl Hyper {
    /// Validated constructor (all values positive and finite, at least one length-scale).
    pub fn new(sigma_f: f64, sigma_n: f64, lengthscales: Vec<f64>) -> Result<Self, GpError> {
        let h = Self { sigma_f, sigma_n, lengthscales };
        h.validate()?;
        Ok(h)
    }

    /// The same length-scale `ℓ` in every one of `dim` dimensions.
    pub fn isotropic(dim: usize, sigma_f: f64, sigma_n: f64, l: f64) -> Result<Self, GpError> {
        Self::new(sigma_f, sigma_n, vec![l; dim])
    }

    /// Input dimension `D`.
    pub fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// Checks that every value is positive and finite.
    pub fn validate(&self) -> Result<(), GpError> {
        let bad = |name: String, value: f64| GpError::InvalidHyper { name, value };
        if !(self.sigma_f.is_finite() && self.sigma_f > 0.0) {
            return Err(bad("sigma_f".into(), self.sigma_f));
        }
        if !(self.sigma_n.is_finite() && self.sigma_n > 0.0) {
            return Err(bad("sigma_n".into(), self.sigma_n));
        }
        if self.lengthscales.is_empty() {
            return Err(GpError::EmptyInput { what: "lengthscales" });
        }
        for (d, &l) in self.lengthscales.iter().enumerate() {
            if !(l.is_finite() && l > 0.0) {
                return Err(bad(format!("lengthscale[{d}]"), l));
            }
        }
        Ok(())
    }

    /// `θ = (log σ_f, log σ_n, log ℓ_1, …, log ℓ_D)`.
    pub fn to_log(&self) -> Vec<f64> {
        let mut t = Vec::with_capacity(self.dim() + 2);
        t.push(self.sigma_f.ln());
        t.push(self.sigma_n.ln());
        t.extend(self.lengthscales.iter().map(|l| l.ln()));
        t
    }

    /// Inverse of [`Hyper::to_log`].
    pub fn from_log(theta: &[f64]) -> Result<Self, GpError> {
        if theta.len() < 3 {
            return Err(GpError::DimensionMismatch { what: "theta", expected: 3, got: theta.len() });
        }
        Self::new(theta[0].exp(), theta[1].exp(), theta[2..].iter().map(|t| t.exp()).collect())
    }
}

/// Posterior of the latent reward at one point (Eqs. 4, 5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// `µ_R(x_*)`.
    pub mean: f64,
    /// `σ_R²(x_*)` of the latent function (without `σ_n²`), clamped at 0.
    pub variance: f64,
}

impl Prediction {
    /// `σ_R(x_*)`.
    pub fn std(&self) -> f64 {
        self.variance.sqrt()
    }
}

/// Reusable buffers for [`GpRegression::predict_batch`]; they grow on first use and are then
/// reused, so a steady-state prediction loop does not allocate.
#[derive(Debug, Clone)]
pub struct PredictScratch {
    chunk: usize,
    kt: Vec<f64>,
    zq: Vec<f64>,
    qn: Vec<f64>,
}

impl Default for PredictScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl PredictScratch {
    /// Empty scratch processing queries in blocks of 512.
    pub fn new() -> Self {
        Self::with_chunk(512)
    }

    /// Empty scratch processing queries in blocks of `chunk` (≥ 1); memory is
    /// `8·chunk·(N + D + 1)` bytes.
    pub fn with_chunk(chunk: usize) -> Self {
        Self { chunk: chunk.max(1), kt: Vec::new(), zq: Vec::new(), qn: Vec::new() }
    }
}

/// Per-restart outcome of [`GpRegression::fit_hyperparameters`].
#[derive(Debug, Clone, PartialEq)]
pub struct RestartReport {
    /// Hyper-parameters the restart started from.
    pub start: Hyper,
    /// Fitted hyper-parameters (`None` if the restart failed).
    pub hyper: Option<Hyper>,
    /// Log marginal likelihood reached (`−∞` if the restart failed).
    pub log_marginal_likelihood: f64,
    /// L-BFGS iterations.
    pub iterations: usize,
    /// Objective evaluations (each one an O(N³) factorisation).
    pub evaluations: usize,
    /// Stopping reason, or the failure.
    pub outcome: Result<Termination, String>,
}

/// Result of [`GpRegression::fit_hyperparameters`].
#[derive(Debug, Clone, PartialEq)]
pub struct HyperFitReport {
    /// Best hyper-parameters (now installed in the model).
    pub hyper: Hyper,
    /// Log marginal likelihood at `hyper`.
    pub log_marginal_likelihood: f64,
    /// Index into `restarts` of the winning start.
    pub best_restart: usize,
    /// One entry per start.
    pub restarts: Vec<RestartReport>,
    /// Bounds used.
    pub bounds: HyperBounds,
}

/// Box constraints `(lower, upper)` on the hyper-parameters (in natural, not log, units).
#[derive(Debug, Clone, PartialEq)]
pub struct HyperBounds {
    /// Bounds on `σ_f`.
    pub sigma_f: (f64, f64),
    /// Bounds on `σ_n`.
    pub sigma_n: (f64, f64),
    /// Bounds on each `ℓ_d`.
    pub lengthscales: Vec<(f64, f64)>,
}

impl HyperBounds {
    /// Default bounds derived from the data's scale:
    ///
    /// * `s_y` = root-mean-square of `y − m` (`m` the model's mean value), or `max|y|` if that
    ///   is 0, or 1 if both are 0;
    /// * `σ_f ∈ [1e-2 s_y, 1e2 s_y]`;
    /// * `σ_n ∈ [1e-4 s_y, 1e1 s_y]` — the lower bound keeps `K_y` conditioned to about 1e8·N;
    /// * `ℓ_d ∈ [1e-2 r_d, 1e2 r_d]` with `r_d = max_i x_id − min_i x_id` (1 if the range is 0).
    pub fn from_data(inputs: &[f64], targets: &[f64], dim: usize, mean: f64) -> Self {
        let n = targets.len();
        let mut s_y = if n > 0 {
            (targets.iter().map(|y| (y - mean) * (y - mean)).sum::<f64>() / n as f64).sqrt()
        } else {
            0.0
        };
        if !(s_y.is_finite() && s_y > 0.0) {
            s_y = targets.iter().fold(0.0f64, |m, y| m.max(y.abs()));
        }
        if !(s_y.is_finite() && s_y > 0.0) {
            s_y = 1.0;
        }
        let mut lengthscales = Vec::with_capacity(dim);
        for d in 0..dim {
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for row in inputs.chunks_exact(dim) {
                lo = lo.min(row[d]);
                hi = hi.max(row[d]);
            }
            let mut r = hi - lo;
            if !(r.is_finite() && r > 0.0) {
                r = 1.0;
            }
            lengthscales.push((1e-2 * r, 1e2 * r));
        }
        Self { sigma_f: (1e-2 * s_y, 1e2 * s_y), sigma_n: (1e-4 * s_y, 1e1 * s_y), lengthscales }
    }

    fn log_box(&self) -> (Vec<f64>, Vec<f64>) {
        let mut lo = vec![self.sigma_f.0.ln(), self.sigma_n.0.ln()];
        let mut hi = vec![self.sigma_f.1.ln(), self.sigma_n.1.ln()];
        for &(a, b) in &self.lengthscales {
            lo.push(a.ln());
            hi.push(b.ln());
        }
        (lo, hi)
    }
}

/// Options of [`GpRegression::fit_hyperparameters`].
#[derive(Debug, Clone, PartialEq)]
pub struct HyperFitOptions {
    /// Number of starts: the first from the current hyper-parameters (clamped into the bounds),
    /// the others log-uniform at random within the bounds. Default 3.
    pub restarts: usize,
    /// Bounds; `None` derives them with [`HyperBounds::from_data`].
    pub bounds: Option<HyperBounds>,
    /// Optimiser options (the objective is `−log p(y|X,θ) / N`). Default: `pgtol = 1e-5`,
    /// `ftol = 1e-10`, `max_iter = 200`, `max_evals = 400`.
    pub lbfgs: LbfgsOptions,
}

impl Default for HyperFitOptions {
    fn default() -> Self {
        Self {
            restarts: 3,
            bounds: None,
            lbfgs: LbfgsOptions { pgtol: 1e-5, ftol: 1e-10, max_iter: 200, max_evals: 400, ..Default::default() },
        }
    }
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
            gram[(i, i)] += s2n;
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
        let c = self.kernel.variance() + self.hyper.sigma_n * self.hyper.sigma_n;
        match self.chol.extend(&self.kbuf, c) {
            Ok(()) => {
                self.x.extend_from_slice(x);
                self.y.push(y);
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
                if let Err(e) = self.rebuild(min_jitter) {
                    self.x.truncate(n * self.dim);
                    self.y.truncate(n);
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

    /// Posterior mean and latent variance at `x` (Eqs. 4, 5). Allocates one length-`N`
    /// vector; use [`GpRegression::predict_batch`] in loops.
    ///
    /// # Panics
    /// If `x.len() != self.dim()` (see [`GpRegression::try_predict`] for a checked variant).
    pub fn predict(&self, x: &[f64]) -> Prediction {
        assert_eq!(x.len(), self.dim, "GpRegression::predict: input length must equal dim()");
        let mut k = vec![0.0; self.len()];
        self.kernel.cross_into(&self.x, x, &mut k);
        let w = self.weights();
        let mean = w.mean + k.iter().zip(&w.alpha).map(|(a, b)| a * b).sum::<f64>();
        self.chol.solve_lower_in_place(&mut k);
        let v: f64 = k.iter().map(|a| a * a).sum();
        Prediction { mean, variance: (self.kernel.variance() - v).max(0.0) }
    }

    /// Checked [`GpRegression::predict`].
    pub fn try_predict(&self, x: &[f64]) -> Result<Prediction, GpError> {
        if x.len() != self.dim {
            return Err(GpError::DimensionMismatch { what: "x", expected: self.dim, got: x.len() });
        }
        Ok(self.predict(x))
    }

    /// Batched prediction of the row-major query points `xs_row_major` (`M × D`) into
    /// `means[M]` and `variances[M]` (latent variances, Eq. 5).
    ///
    /// Per block of queries: `K_*ᵀ` (N × block) via one GEMM of the scaled inputs and
    /// `‖z_i − z_j‖² = ‖z_i‖² + ‖z_j‖² − 2 z_iᵀz_j`, then one blocked triangular solve
    /// `V = L⁻¹K_*ᵀ`; `σ² = σ_f² − colsum(V∘V)`. No allocation once `scratch` has grown.
    pub fn predict_batch(
        &self,
        xs_row_major: &[f64],
        means: &mut [f64],
        variances: &mut [f64],
        scratch: &mut PredictScratch,
    ) -> Result<(), GpError> {
        let d = self.dim;
        if xs_row_major.len() % d != 0 {
            return Err(GpError::DimensionMismatch {
                what: "xs_row_major (multiple of dim)",
                expected: (xs_row_major.len() / d) * d,
                got: xs_row_major.len(),
            });
        }
        let m = xs_row_major.len() / d;
        if means.len() != m {
            return Err(GpError::DimensionMismatch { what: "means", expected: m, got: means.len() });
        }
        if variances.len() != m {
            return Err(GpError::DimensionMismatch { what: "variances", expected: m, got: variances.len() });
        }
        let n = self.len();
        let s2 = self.kernel.variance();
        if n == 0 {
            means.fill(self.weights().mean);
            variances.fill(s2);
            return Ok(());
        }
        let chunk = scratch.chunk.min(m.max(1));
        if scratch.kt.len() < n * chunk {
            scratch.kt.resize(n * chunk, 0.0);
        }
        if scratch.zq.len() < chunk * d {
            scratch.zq.resize(chunk * d, 0.0);
        }
        if scratch.qn.len() < chunk {
            scratch.qn.resize(chunk, 0.0);
        }
        let ztrain = MatRef::from_row_major_slice(&self.z, n, d);
        let mut start = 0;
        while start < m {
            let mc = chunk.min(m - start);
            let q = &xs_row_major[start * d..(start + mc) * d];
            for j in 0..mc {
                let row = &q[j * d..(j + 1) * d];
                let out = &mut scratch.zq[j * d..(j + 1) * d];
                let mut s = 0.0;
                for dd in 0..d {
                    let v = (row[dd] - self.offset[dd]) / self.hyper.lengthscales[dd];
                    out[dd] = v;
                    s += v * v;
                }
                scratch.qn[j] = s;
            }
            let zq = MatRef::from_row_major_slice(&scratch.zq[..mc * d], mc, d);
            {
                let kt = MatMut::from_column_major_slice_mut(&mut scratch.kt[..n * mc], n, mc);
                matmul_abt(kt, ztrain, zq);
            }
            for j in 0..mc {
                let col = &mut scratch.kt[j * n..(j + 1) * n];
                let qn = scratch.qn[j];
                for (v, &zn) in col.iter_mut().zip(&self.znorm) {
                    let r2 = (zn + qn - 2.0 * *v).max(0.0);
                    *v = s2 * exp_nonpositive(-0.5 * r2);
                }
                let w = self.weights();
                let mu: f64 = col.iter().zip(&w.alpha).map(|(v, a)| v * a).sum();
                means[start + j] = w.mean + mu;
            }
            {
                let kt = MatMut::from_column_major_slice_mut(&mut scratch.kt[..n * mc], n, mc);
                self.chol.solve_lower_mat_in_place(kt);
            }
            for j in 0..mc {
                let col = &scratch.kt[j * n..(j + 1) * n];
                let v: f64 = col.iter().map(|a| a * a).sum();
                variances[start + j] = (s2 - v).max(0.0);
            }
            start += mc;
        }
        Ok(())
    }

    /// `log p(y | X, θ)` at the current hyper-parameters from the stored factor (O(N)):
    /// `−½‖L⁻¹(y−m)‖² − Σ log L_ii − (N/2) log 2π`. Zero for an empty model.
    pub fn log_marginal_likelihood(&self) -> f64 {
        let n = self.len() as f64;
        let fit: f64 = self.weights().white.iter().map(|v| v * v).sum();
        -0.5 * fit - 0.5 * self.chol.log_det() - 0.5 * n * LN_2PI
    }

    /// Gradient of `log p(y | X, θ)` w.r.t. `θ = (log σ_f, log σ_n, log ℓ_1..D)` at the current
    /// hyper-parameters (O(N³): needs `K_y⁻¹`).
    pub fn log_marginal_likelihood_gradient(&self) -> Result<Vec<f64>, GpError> {
        let mut g = vec![0.0; self.dim + 2];
        self.lml_at(&self.hyper, Some(&mut g))?;
        Ok(g)
    }

    /// `log p(y | X, θ)` (and optionally its gradient) at arbitrary hyper-parameters, for the
    /// model's data and mean. Jitter is escalated from 0 as needed (then the value is that of
    /// `K + (σ_n² + ε)I`, with `ε` held fixed in the gradient).
    pub fn lml_at(&self, hyper: &Hyper, grad: Option<&mut [f64]>) -> Result<f64, GpError> {
        hyper.validate()?;
        if hyper.dim() != self.dim {
            return Err(GpError::DimensionMismatch { what: "lengthscales", expected: self.dim, got: hyper.dim() });
        }
        let n = self.len();
        let d = self.dim;
        if let Some(g) = grad.as_ref() {
            if g.len() != d + 2 {
                return Err(GpError::DimensionMismatch { what: "grad", expected: d + 2, got: g.len() });
            }
        }
        if n == 0 {
            if let Some(g) = grad {
                g.fill(0.0);
            }
            return Ok(0.0);
        }
        let kernel = SeArd::new(hyper.sigma_f, hyper.lengthscales.clone())?;
        let mut k = Mat::<f64>::zeros(n, n);
        kernel.gram_into_fast(&self.x, k.as_mut());
        let s2n = hyper.sigma_n * hyper.sigma_n;
        let mut ky = k.clone();
        for i in 0..n {
            ky[(i, i)] += s2n;
        }
        let chol = CholeskyFactor::factor(ky.as_ref(), self.config.jitter)?;
        drop(ky);
        let mean = self.compute_mean();
        let mut alpha: Vec<f64> = self.y.iter().map(|y| y - mean).collect();
        chol.solve_lower_in_place(&mut alpha);
        let fit: f64 = alpha.iter().map(|v| v * v).sum();
        let lml = -0.5 * fit - 0.5 * chol.log_det() - 0.5 * n as f64 * LN_2PI;
        let Some(g) = grad else {
            return Ok(lml);
        };
        chol.solve_upper_in_place(&mut alpha);
        // P = (ααᵀ − K_y⁻¹) ∘ K   (overwrites the inverse in place).
        let mut p = Mat::<f64>::zeros(n, n);
        chol.inverse_into(p.as_mut());
        let mut sum_p = 0.0;
        let mut trace_w = 0.0;
        let mut rowsum = vec![0.0; n];
        for j in 0..n {
            for i in 0..n {
                let w = alpha[i] * alpha[j] - p[(i, j)];
                if i == j {
                    trace_w += w;
                }
                let v = w * k[(i, j)];
                p[(i, j)] = v;
                sum_p += v;
                rowsum[i] += v;
            }
        }
        g[0] = sum_p;
        g[1] = s2n * trace_w;
        // g_ℓd = (1/ℓ_d²)[Σ_i x_id² Σ_j P_ij − x_dᵀ P x_d] on centred inputs.
        let mut xc = Mat::<f64>::zeros(n, d);
        for dd in 0..d {
            let mean = (0..n).map(|i| self.x[i * d + dd]).sum::<f64>() / n as f64;
            for i in 0..n {
                xc[(i, dd)] = self.x[i * d + dd] - mean;
            }
        }
        let mut px = Mat::<f64>::zeros(n, d);
        faer::linalg::matmul::matmul(px.as_mut(), faer::Accum::Replace, p.as_ref(), xc.as_ref(), 1.0, faer::Par::Seq);
        let inv = kernel.inv_lengthscales_sq();
        for dd in 0..d {
            let mut acc = 0.0;
            for i in 0..n {
                let x = xc[(i, dd)];
                acc += x * x * rowsum[i] - x * px[(i, dd)];
            }
            g[dd + 2] = acc * inv[dd];
        }
        Ok(lml)
    }

    /// ML-II: maximises `log p(y | X, θ)` over `θ = (log σ_f, log σ_n, log ℓ)` within bounds
    /// (default [`HyperBounds::from_data`]) with [`crate::optimize::minimize`], from
    /// `opts.restarts` starts — the first at the current hyper-parameters clamped into the
    /// bounds, the others log-uniform within the bounds — and installs the best result.
    pub fn fit_hyperparameters(
        &mut self,
        opts: &HyperFitOptions,
        rng: &mut impl rand::Rng,
    ) -> Result<HyperFitReport, GpError> {
        let n = self.len();
        if n == 0 {
            return Err(GpError::EmptyData);
        }
        if opts.restarts == 0 {
            return Err(GpError::InvalidOption { name: "restarts", reason: "must be at least 1".into() });
        }
        let bounds = match &opts.bounds {
            Some(b) => b.clone(),
            None => HyperBounds::from_data(&self.x, &self.y, self.dim, self.compute_mean()),
        };
        if bounds.lengthscales.len() != self.dim {
            return Err(GpError::DimensionMismatch {
                what: "bounds.lengthscales",
                expected: self.dim,
                got: bounds.lengthscales.len(),
            });
        }
        let (lo, hi) = bounds.log_box();
        for i in 0..lo.len() {
            if !(lo[i].is_finite() && hi[i].is_finite() && lo[i] <= hi[i]) {
                return Err(GpError::InvalidOption {
                    name: "bounds",
                    reason: format!("bound {i} is not a finite positive interval"),
                });
            }
        }
        let scale = 1.0 / n as f64;
        let mut restarts = Vec::with_capacity(opts.restarts);
        let mut best: Option<(usize, Hyper, f64)> = None;
        for r in 0..opts.restarts {
            let theta0: Vec<f64> = if r == 0 {
                self.hyper.to_log().iter().zip(lo.iter().zip(&hi)).map(|(t, (&a, &b))| t.clamp(a, b)).collect()
            } else {
                lo.iter().zip(&hi).map(|(&a, &b)| if b > a { rng.random_range(a..b) } else { a }).collect()
            };
            let start = Hyper::from_log(&theta0)?;
            let this = &*self;
            let objective = |theta: &[f64], g: &mut [f64]| -> f64 {
                let Ok(h) = Hyper::from_log(theta) else {
                    return f64::INFINITY;
                };
                match this.lml_at(&h, Some(g)) {
                    Ok(v) => {
                        for gi in g.iter_mut() {
                            *gi *= -scale;
                        }
                        -v * scale
                    }
                    Err(_) => f64::INFINITY,
                }
            };
            match minimize(objective, &theta0, &lo, &hi, &opts.lbfgs) {
                Ok(rep) => {
                    let lml = -rep.f / scale;
                    let h = Hyper::from_log(&rep.x)?;
                    if best.as_ref().is_none_or(|b| lml > b.2) {
                        best = Some((r, h.clone(), lml));
                    }
                    restarts.push(RestartReport {
                        start,
                        hyper: Some(h),
                        log_marginal_likelihood: lml,
                        iterations: rep.iterations,
                        evaluations: rep.evaluations,
                        outcome: Ok(rep.termination),
                    });
                }
                Err(e) => restarts.push(RestartReport {
                    start,
                    hyper: None,
                    log_marginal_likelihood: f64::NEG_INFINITY,
                    iterations: 0,
                    evaluations: 0,
                    outcome: Err(e.to_string()),
                }),
            }
        }
        let Some((best_restart, hyper, _)) = best else {
            let last = restarts
                .last()
                .and_then(|r| r.outcome.clone().err())
                .unwrap_or_else(|| "no restart ran".into());
            return Err(GpError::FitFailed { restarts: opts.restarts, last });
        };
        self.set_hyper(hyper.clone())?;
        Ok(HyperFitReport {
            hyper,
            log_marginal_likelihood: self.log_marginal_likelihood(),
            best_restart,
            restarts,
            bounds,
        })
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
