//! ML-II: `θ* = argmax_θ log p(y | X, θ)` within box bounds, by the bounded L-BFGS of
//! [`crate::optimize`] from several starts (objective `−log p / N`).
//!
//! # Why the defaults are what they are
//!
//! Measured on a 22-D ARD problem where only 4 inputs matter (the data in
//! `shared/gp/tests/data`, see its README), three choices decide whether the fit reaches the
//! good optimum (relevant inputs at moderate `ℓ`, the 18 others switched off) or a poor one
//! where a weak but real input is switched off as well:
//!
//! 1. **Parametrisation** ([`LengthscaleParam`]). In `log ℓ_d` the gradient
//!    `∂ log p / ∂ log ℓ_d = ℓ_d⁻² [Σ_i x_id² Σ_j P_ij − x_dᵀ P x_d]` vanishes like `ℓ_d⁻²` once
//!    `ℓ_d` has grown past the data's range: an input pushed out by the first steps sits on an
//!    exponentially flat plateau and never comes back. In the inverse length-scale
//!    `ρ_d = 1/ℓ_d` the same gradient is `∂ log p / ∂ρ_d = −ℓ_d ∂ log p / ∂ log ℓ_d = O(ρ_d)`, linear
//!    near `ρ_d = 0`, so "switched off" is an ordinary point of the box that the optimiser can
//!    leave again when the input matters. `σ_f`, `σ_n` stay in log units. Default: inverse.
//! 2. **Bounds** ([`HyperBounds::from_data`]). An irrelevant input costs nothing only when
//!    `σ_f² r_d² / ℓ_d² ≪ σ_n²`; with `σ_f/σ_n` near 40 (as on that data) an upper bound of
//!    `100 r_d` still leaves the 18 irrelevant inputs a 3.6-nat penalty (log ML 14.85 instead of
//!    18.49 at scikit-learn's optimum) that tips the fit into the poor optimum. The upper bound
//!    is now `1e5 r_d` (scikit-learn's default bound is `1e5` in absolute units).
//! 3. **Starts.** Start 0 is the model's current hyper-parameters (a warm start), start 1 a
//!    smooth, signal-dominated model ([`Hyper::smooth_start`]: `σ_f = 3 s_y`, `σ_n = s_y/10`,
//!    `ℓ_d = r_d`) from which the optimiser shortens the length-scales that matter, and the
//!    others log-uniform in a start box of plausible models
//!    ([`HyperBounds::start_box_from_data`]) rather than in the whole (very wide) bounds.
//!
//! # Which inputs the model uses: [`Relevance`] (opt-in pruning after ML-II)
//!
//! ML-II's best optimum can keep an irrelevant input at a large but finite length-scale
//! (`ℓ_d ≈ 70–1400 r_d` on that data): a small term fitted to the noise of the sample, which
//! the marginal likelihood rewards by a fraction of a nat to a few nats and which predicts
//! worse. Comparing the model with and without an input is model selection over *structures*
//! (which inputs are in), for which ML-II's own objective — the likelihood at the best
//! hyper-parameters — always prefers the larger model. [`Relevance::Prune`] therefore scores
//! structures by Schwarz's criterion on the ML-II fit of each ([`PruneCriterion::Bic`]),
//!
//! ```text
//! BIC(S) = log p(y | X, θ̂_S) − (|θ_S| / 2) log N,     |θ_S| = 2 + |S|,
//! ```
//!
//! the large-`N` (Laplace) approximation of `log p(y | X, S)` with the hyper-parameters
//! integrated out under a prior that is flat on the scale of their posterior: each parameter
//! that must be pinned down by the data costs about `½ log N`, its Occam factor. The search is
//! greedy backward elimination (each input tried once, least relevant first by `ℓ_d / r_d`;
//! stop at the first rejection by default, see [`PruneOptions`]): a switch-off is kept when it
//! costs less than `½ log N` of maximised marginal likelihood. Nothing in it refers to the data
//! of `tests/data` (BIC is the criterion Duvenaud et al., ICML 2013, compare GP kernel
//! structures by).
//!
//! The closed-form leave-one-out log predictive probability ([`super::LooPredictive`],
//! GPML §5.4.2) is the other criterion offered ([`PruneCriterion::Loo`]). Measured on that data
//! at N = 500 it sides with ML-II (`L_LOO` 436.83 at ML-II's optimum, 429.06 with the four
//! inputs off): computed at hyper-parameters fitted to all `N` points, it is not out-of-sample
//! for the hyper-parameters, and it keeps every input ML-II keeps.
//!
//! ## The cross-validation check ([`PruneOptions::cv_folds`], opt-in)
//!
//! BIC's `½ log N` per input is a large-`N` approximation; on that data it switches off inputs
//! that ML-II fits to noise at N = 100 and 500, which predicts better, but also at N = 1000,
//! where the six inputs it removes cost 4.7 nats of log ML and the model without them is *not*
//! better out of sample by the score below. With `cv_folds = Some(K)` the pruned model `S` and
//! ML-II's `S₀` are compared once, after the elimination, by `K`-fold cross-validation with
//! refits ([`GpRegression::kfold_log_predictive`]):
//!
//! ```text
//! CV_K(S) = Σ_j Σ_{i ∈ F_j} log N(y_i; μ_i^{(−j)}, s_i^{(−j)2} + σ_n^{(−j)2} + v_i),   F_j = {i : i mod K = j},
//! ```
//!
//! each fold's hyper-parameters refitted by ML-II on the other points within `S`'s box (so the
//! held-out points do not choose the hyper-parameters that predict them, unlike the closed-form
//! LOO), and `S` is kept iff `CV_K(S) ≥ CV_K(S₀)`. BIC proposes, held-out prediction decides.
//! Measured on that data (5 folds; `gp_landscape` and `gp_fit --relevance bic-cv`): N = 500
//! `CV₅` 411.85 pruned against 410.82 (pruned kept: log ML 348.1243, RMSE 0.034455 — both of
//! scikit-learn's figures met); N = 1000 861.53 against 862.86 (ML-II's kept: 783.4451,
//! 0.028131 — met); N = 100 43.59 against 6.14 (pruned kept: 17.678, RMSE 0.0700 — the RMSE 13 %
//! below scikit-learn's, the log ML 0.81 below it). **The N = 1000 decision is not robust**:
//! 10-fold CV prefers the pruned model there (866.83 against 864.09), which would give
//! 778.76 / 0.02502 (log ML 4.7 below scikit-learn's); at N = 500 3- and 10-fold decide as
//! 5-fold does (+13.3, +0.86). So the check meets both of scikit-learn's figures at N = 500,
//! and at N = 1000 only with 5 folds — a margin of 1.3 nats that the fold count overturns.
//! Kept opt-in as an out-of-sample check of the pruning, not as a rule that meets the bars.
//! Cost: `2K` ML-II runs at `(1 − 1/K) N` points.

use rand::RngExt;

use super::likelihood::{LmlWorkspace, LN_2PI};
use super::{GpRegression, Hyper};
use crate::optimize::{LbfgsOptions, Termination, minimize};
use crate::GpError;

/// How the length-scales appear among the optimiser's variables (the first two, `log σ_f` and
/// `log σ_n`, are the same for both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LengthscaleParam {
    /// `log ℓ_d`: scale-free, but an input whose `ℓ_d` has grown far beyond the data's range
    /// has a vanishing gradient and stays switched off.
    Log,
    /// `ρ_d = 1/ℓ_d`, bounded by `[1/ℓ_max, 1/ℓ_min]`: the gradient is linear in `ρ_d` near 0,
    /// so an input can be switched back on (see the module documentation).
    #[default]
    Inverse,
}

impl LengthscaleParam {
    /// Optimiser variables of `h`.
    pub fn encode(self, h: &Hyper) -> Vec<f64> {
        let mut t = Vec::with_capacity(h.dim() + 2);
        t.push(h.sigma_f.ln());
        t.push(h.sigma_n.ln());
        match self {
            Self::Log => t.extend(h.lengthscales.iter().map(|l| l.ln())),
            Self::Inverse => t.extend(h.lengthscales.iter().map(|l| 1.0 / l)),
        }
        t
    }

    /// Inverse of [`LengthscaleParam::encode`] (an error if a value decodes to a non-positive or
    /// non-finite hyper-parameter).
    pub fn decode(self, t: &[f64]) -> Result<Hyper, GpError> {
        if t.len() < 3 {
            return Err(GpError::DimensionMismatch { what: "theta", expected: 3, got: t.len() });
        }
        let ls = match self {
            Self::Log => t[2..].iter().map(|v| v.exp()).collect(),
            Self::Inverse => t[2..].iter().map(|v| 1.0 / v).collect(),
        };
        Hyper::new(t[0].exp(), t[1].exp(), ls)
    }

    /// Maps `∂ log p / ∂(log σ_f, log σ_n, log ℓ)` at `h` in place to the gradient with respect
    /// to this parametrisation's variables: `∂/∂ρ_d = −ℓ_d ∂/∂ log ℓ_d`.
    pub fn chain_gradient(self, h: &Hyper, g: &mut [f64]) {
        if self == Self::Inverse {
            for (gd, l) in g[2..].iter_mut().zip(&h.lengthscales) {
                *gd *= -l;
            }
        }
    }

    /// The box of the optimiser's variables for `bounds` (`lower ≤ upper` componentwise).
    fn var_box(self, bounds: &HyperBounds) -> (Vec<f64>, Vec<f64>) {
        let mut lo = vec![bounds.sigma_f.0.ln(), bounds.sigma_n.0.ln()];
        let mut hi = vec![bounds.sigma_f.1.ln(), bounds.sigma_n.1.ln()];
        for &(a, b) in &bounds.lengthscales {
            match self {
                Self::Log => {
                    lo.push(a.ln());
                    hi.push(b.ln());
                }
                Self::Inverse => {
                    lo.push(1.0 / b);
                    hi.push(1.0 / a);
                }
            }
        }
        (lo, hi)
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
    /// With [`Relevance::Prune`], what the pruning did (`None` with [`Relevance::MlII`]).
    pub pruning: Option<PruneReport>,
}

/// What [`Relevance::Prune`] did after ML-II.
#[derive(Debug, Clone, PartialEq)]
pub struct PruneReport {
    /// The criterion used.
    pub criterion: PruneCriterion,
    /// ML-II's optimum (the best start's), where the pruning began.
    pub ml_ii_hyper: Hyper,
    /// Log marginal likelihood at `ml_ii_hyper`.
    pub ml_ii_log_marginal_likelihood: f64,
    /// BIC at `ml_ii_hyper` (see [`PruneCriterion::Bic`]).
    pub ml_ii_bic: f64,
    /// `L_LOO` at `ml_ii_hyper`.
    pub ml_ii_loo: f64,
    /// BIC of the installed model.
    pub bic: f64,
    /// `L_LOO` of the installed model.
    pub loo: f64,
    /// One entry per input tried, in the order tried.
    pub steps: Vec<PruneStep>,
    /// With [`PruneOptions::cv_folds`], the cross-validation check (`None` without it, or when
    /// no input was switched off).
    pub cv_check: Option<CvCheck>,
}

/// The cross-validation check of [`PruneOptions::cv_folds`].
#[derive(Debug, Clone, PartialEq)]
pub struct CvCheck {
    /// Number of folds `K`.
    pub folds: usize,
    /// [`GpRegression::kfold_log_predictive`] of ML-II's model (its box).
    pub ml_ii: f64,
    /// The same for the pruned model (its box, the switched-off inputs pinned).
    pub pruned: f64,
    /// Whether the pruned model was kept (`pruned ≥ ml_ii`); if not, ML-II's model is installed
    /// and the report's `bic` and `loo` are ML-II's.
    pub kept_pruned: bool,
}

/// One tried switch of [`Relevance::Prune`].
#[derive(Debug, Clone, PartialEq)]
pub struct PruneStep {
    /// The input switched off.
    pub input: usize,
    /// Its length-scale before the switch.
    pub lengthscale: f64,
    /// Log marginal likelihood of the refitted model (`−∞` if the refit failed).
    pub log_marginal_likelihood: f64,
    /// BIC of the refitted model.
    pub bic: f64,
    /// `L_LOO` of the refitted model.
    pub loo: f64,
    /// Objective evaluations of the refit.
    pub evaluations: usize,
    /// Whether the switch was kept.
    pub kept: bool,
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

/// The data's scales: `s_y` (root-mean-square of `y − m`, else `max|y|`, else 1) and the
/// per-input ranges `r_d = max_i x_id − min_i x_id` (1 where the range is 0 or not finite).
fn data_scales(inputs: &[f64], targets: &[f64], dim: usize, mean: f64) -> (f64, Vec<f64>) {
    let n = targets.len();
    let mut s_y =
        if n > 0 { (targets.iter().map(|y| (y - mean) * (y - mean)).sum::<f64>() / n as f64).sqrt() } else { 0.0 };
    if !(s_y.is_finite() && s_y > 0.0) {
        s_y = targets.iter().fold(0.0f64, |m, y| m.max(y.abs()));
    }
    if !(s_y.is_finite() && s_y > 0.0) {
        s_y = 1.0;
    }
    let mut ranges = Vec::with_capacity(dim);
    for d in 0..dim {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for row in inputs.chunks_exact(dim.max(1)) {
            lo = lo.min(row[d]);
            hi = hi.max(row[d]);
        }
        let r = hi - lo;
        ranges.push(if r.is_finite() && r > 0.0 { r } else { 1.0 });
    }
    (s_y, ranges)
}

impl HyperBounds {
    /// Default bounds derived from the data's scale (`s_y`, `r_d` as in the module docs: `s_y`
    /// the root-mean-square of `y − m`, or `max|y|` if that is 0, or 1; `r_d` the range of input
    /// `d`, or 1 if it is 0):
    ///
    /// * `σ_f ∈ [1e-2 s_y, 1e2 s_y]`;
    /// * `σ_n ∈ [1e-4 s_y, 1e1 s_y]` — the lower bound keeps `K_y` conditioned to about 1e8·N;
    /// * `ℓ_d ∈ [1e-2 r_d, 1e5 r_d]` — wide enough above that an irrelevant input costs
    ///   nothing even at a high signal-to-noise ratio (until this change: `1e2 r_d`).
    pub fn from_data(inputs: &[f64], targets: &[f64], dim: usize, mean: f64) -> Self {
        Self::from_data_with_upper(inputs, targets, dim, mean, 1e5)
    }

    /// [`HyperBounds::from_data`] with `ℓ_d ∈ [1e-2 r_d, upper · r_d]` (`upper = 1e5` there;
    /// `1e2` before issue 18, see [`HyperFitOptions::legacy`]).
    pub fn from_data_with_upper(inputs: &[f64], targets: &[f64], dim: usize, mean: f64, upper: f64) -> Self {
        let (s_y, r) = data_scales(inputs, targets, dim, mean);
        Self {
            sigma_f: (1e-2 * s_y, 1e2 * s_y),
            sigma_n: (1e-4 * s_y, 1e1 * s_y),
            lengthscales: r.iter().map(|&r| (1e-2 * r, upper * r)).collect(),
        }
    }

    /// The box the random starts are drawn from (log-uniform): plausible models rather than
    /// the whole bounds — `σ_f ∈ [0.3 s_y, 10 s_y]`, `σ_n ∈ [1e-2 s_y, 0.5 s_y]`,
    /// `ℓ_d ∈ [0.25 r_d, 4 r_d]`.
    pub fn start_box_from_data(inputs: &[f64], targets: &[f64], dim: usize, mean: f64) -> Self {
        let (s_y, r) = data_scales(inputs, targets, dim, mean);
        Self {
            sigma_f: (0.3 * s_y, 10.0 * s_y),
            sigma_n: (1e-2 * s_y, 0.5 * s_y),
            lengthscales: r.iter().map(|&r| (0.25 * r, 4.0 * r)).collect(),
        }
    }

    /// Componentwise intersection with `other`, or `None` where they do not overlap.
    fn intersect(&self, other: &Self) -> Option<Self> {
        let meet = |a: (f64, f64), b: (f64, f64)| {
            let m = (a.0.max(b.0), a.1.min(b.1));
            (m.0 <= m.1).then_some(m)
        };
        let mut lengthscales = Vec::with_capacity(self.lengthscales.len());
        for (&a, &b) in self.lengthscales.iter().zip(&other.lengthscales) {
            lengthscales.push(meet(a, b)?);
        }
        Some(Self { sigma_f: meet(self.sigma_f, other.sigma_f)?, sigma_n: meet(self.sigma_n, other.sigma_n)?, lengthscales })
    }

    /// Whether every interval is finite, positive and non-empty.
    fn check(&self) -> Result<(), GpError> {
        let all = [self.sigma_f, self.sigma_n].into_iter().chain(self.lengthscales.iter().copied());
        for (i, (a, b)) in all.enumerate() {
            if !(a.is_finite() && b.is_finite() && a > 0.0 && a <= b) {
                return Err(GpError::InvalidOption {
                    name: "bounds",
                    reason: format!("bound {i} is not a finite positive interval: [{a}, {b}]"),
                });
            }
        }
        Ok(())
    }
}

impl Hyper {
    /// A smooth, signal-dominated model for the data: `σ_f = 3 s_y`, `σ_n = s_y / 10`,
    /// `ℓ_d = r_d` (the data's scales, see [`HyperBounds::from_data`]). The second start of
    /// [`GpRegression::fit_hyperparameters`].
    pub fn smooth_start(inputs: &[f64], targets: &[f64], dim: usize, mean: f64) -> Result<Self, GpError> {
        let (s_y, r) = data_scales(inputs, targets, dim, mean);
        Hyper::new(3.0 * s_y, 0.1 * s_y, r)
    }
}

/// Where the random starts of [`GpRegression::fit_hyperparameters`] are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RandomStarts {
    /// Log-uniform in [`HyperFitOptions::start_box`] (intersected with the bounds).
    #[default]
    StartBox,
    /// Uniform in the optimiser's variable box of the bounds (with [`LengthscaleParam::Log`]:
    /// log-uniform in the whole bounds), ignoring `start_box`: the draw before issue 18.
    WholeBounds,
}

/// Options of [`GpRegression::fit_hyperparameters`].
#[derive(Debug, Clone, PartialEq)]
pub struct HyperFitOptions {
    /// Number of starts: the first from the current hyper-parameters (clamped into the bounds),
    /// the second (if `smooth_start`) from [`Hyper::smooth_start`], the others log-uniform at
    /// random within `start_box` (intersected with the bounds). Default 3.
    pub restarts: usize,
    /// Bounds; `None` derives them with [`HyperBounds::from_data`].
    pub bounds: Option<HyperBounds>,
    /// Optimiser options (the objective is `−log p(y|X,θ) / N`). Default: `pgtol = 1e-5`,
    /// `ftol = 1e-10`, `max_iter = 200`, `max_evals = 400`.
    pub lbfgs: LbfgsOptions,
    /// Optimiser variables for the length-scales. Default [`LengthscaleParam::Inverse`].
    pub lengthscale_param: LengthscaleParam,
    /// Whether the second start is [`Hyper::smooth_start`] (else it is random). Default true.
    pub smooth_start: bool,
    /// Box of the random starts; `None` derives it with [`HyperBounds::start_box_from_data`].
    /// (The fit before these options existed is [`HyperFitOptions::legacy`].)
    pub start_box: Option<HyperBounds>,
    /// Where the random starts come from. Default [`RandomStarts::StartBox`].
    pub random_starts: RandomStarts,
    /// With `bounds: None`, the upper length-scale bound in units of the input's range
    /// ([`HyperBounds::from_data_with_upper`]). Default `1e5`.
    pub lengthscale_upper: f64,
    /// Which inputs the fitted model uses. Default [`Relevance::MlII`] (ML-II alone, the fit
    /// before this option existed, bit for bit); [`Relevance::Prune`] switches inputs off after
    /// it by a model-selection criterion (BIC by default).
    pub relevance: Relevance,
}

/// How [`GpRegression::fit_hyperparameters`] decides which inputs the model uses.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Relevance {
    /// ML-II alone: every length-scale is where the best start's optimum put it.
    #[default]
    MlII,
    /// ML-II, then backward elimination of inputs by a model-selection criterion (see
    /// [`PruneOptions`] and the module documentation).
    Prune(PruneOptions),
}

/// The score by which [`Relevance::Prune`] compares the model with and without an input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PruneCriterion {
    /// Schwarz's Bayesian information criterion on the ML-II fit,
    /// `BIC = log p(y | X, θ̂) − (k/2) log N` with `k = 2 + #{d : ℓ_d < u_d}` (the
    /// hyper-parameters of the inputs in the model): the large-`N` approximation of the log
    /// evidence of a model structure with its hyper-parameters integrated out. Switching an
    /// input off is kept when it costs less than `½ log N` of marginal likelihood.
    #[default]
    Bic,
    /// The closed-form leave-one-out log predictive probability `L_LOO` of the ML-II fit
    /// ([`super::LooPredictive`], GPML §5.4.2). On the data of `tests/data` it keeps every input
    /// ML-II keeps (it is computed at hyper-parameters fitted to all points, so it shares
    /// ML-II's preference); kept as an option for comparison.
    Loo,
}

/// Options of [`Relevance::Prune`].
///
/// After ML-II, the inputs whose length-scale is below its upper bound `u_d` are visited from
/// the least relevant (largest `ℓ_d / r_d`, recomputed after every kept switch) to the most.
/// Each is *switched off* (`ℓ_d` pinned at `u_d`), the remaining hyper-parameters are refitted
/// by ML-II from the current point (one L-BFGS run, the fit's optimiser options), and the
/// switch is kept when the refitted model's `criterion` score is not lower than the current
/// one's by more than `tolerance`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PruneOptions {
    /// The score compared. Default [`PruneCriterion::Bic`].
    pub criterion: PruneCriterion,
    /// Stop after this many rejected switches in a row (the inputs left are more relevant by
    /// their length-scales). Default 1; `usize::MAX` visits every input.
    pub max_rejections: usize,
    /// A switch is kept when `score(new) ≥ score(current) − tolerance` (nats). Default 0.
    pub tolerance: f64,
    /// `Some(K)`: after the elimination, if it switched any input off, the pruned model and
    /// ML-II's are compared by `K`-fold cross-validation with refits
    /// ([`GpRegression::kfold_log_predictive`]) and the pruned one is kept only if its score is
    /// not lower (the module documentation says why). `None` (default): no check, the pruned
    /// model is kept. `K` must be at least 2 and at most N.
    pub cv_folds: Option<usize>,
}

impl Default for PruneOptions {
    fn default() -> Self {
        Self { criterion: PruneCriterion::Bic, max_rejections: 1, tolerance: 0.0, cv_folds: None }
    }
}

impl Default for HyperFitOptions {
    fn default() -> Self {
        Self {
            restarts: 3,
            bounds: None,
            lbfgs: LbfgsOptions { pgtol: 1e-5, ftol: 1e-10, max_iter: 200, max_evals: 400, ..Default::default() },
            lengthscale_param: LengthscaleParam::Inverse,
            smooth_start: true,
            start_box: None,
            random_starts: RandomStarts::StartBox,
            lengthscale_upper: 1e5,
            relevance: Relevance::MlII,
        }
    }
}

impl HyperFitOptions {
    /// The fit before issue 18 (commit d811e46): `log ℓ` variables, `ℓ_d ≤ 1e2 r_d`, start 0
    /// from the current hyper-parameters and every other start uniform in the log bounds (no
    /// smooth start). Same optimiser settings as [`HyperFitOptions::default`]. On the 22-D data
    /// of `tests/data` it stops in the poorer optimum (log ML −0.74 instead of 18.57 at
    /// N = 100); kept so that the learner can be compared with and without the better fit.
    pub fn legacy() -> Self {
        Self {
            lengthscale_param: LengthscaleParam::Log,
            smooth_start: false,
            random_starts: RandomStarts::WholeBounds,
            lengthscale_upper: 1e2,
            ..Self::default()
        }
    }
}

impl GpRegression {
    /// ML-II: maximises `log p(y | X, θ)` within bounds (default [`HyperBounds::from_data`])
    /// with [`crate::optimize::minimize`] over the variables of `opts.lengthscale_param`, from
    /// `opts.restarts` starts (see [`HyperFitOptions::restarts`]), and installs the best result.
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
        if let Relevance::Prune(p) = &opts.relevance
            && !(p.tolerance >= 0.0 && p.tolerance.is_finite())
        {
            return Err(GpError::InvalidOption {
                name: "relevance.tolerance",
                reason: format!("must be finite and non-negative, got {}", p.tolerance),
            });
        }
        if let Relevance::Prune(PruneOptions { cv_folds: Some(k), .. }) = opts.relevance
            && !(2..=n).contains(&k)
        {
            return Err(GpError::InvalidOption { name: "relevance.cv_folds", reason: format!("must lie in 2..={n}, got {k}") });
        }
        let mean = self.compute_mean();
        let bounds = match &opts.bounds {
            Some(b) => b.clone(),
            None => HyperBounds::from_data_with_upper(&self.x, &self.y, self.dim, mean, opts.lengthscale_upper),
        };
        let start_box = match &opts.start_box {
            Some(b) => b.clone(),
            None => HyperBounds::start_box_from_data(&self.x, &self.y, self.dim, mean),
        };
        for (what, b) in [("bounds.lengthscales", &bounds), ("start_box.lengthscales", &start_box)] {
            if b.lengthscales.len() != self.dim {
                return Err(GpError::DimensionMismatch { what, expected: self.dim, got: b.lengthscales.len() });
            }
            b.check()?;
        }
        // Random starts outside the bounds would be clamped onto them: draw from the overlap.
        let start_box = start_box.intersect(&bounds).unwrap_or_else(|| bounds.clone());
        let param = opts.lengthscale_param;
        let (lo, hi) = param.var_box(&bounds);
        let clamp = |t: Vec<f64>| -> Vec<f64> {
            t.iter().zip(lo.iter().zip(&hi)).map(|(t, (&a, &b))| t.clamp(a, b)).collect()
        };
        let scale = 1.0 / n as f64;
        let mut restarts = Vec::with_capacity(opts.restarts);
        let mut best: Option<(usize, Hyper, f64)> = None;
        let mut ws = LmlWorkspace::default();
        for r in 0..opts.restarts {
            let theta0 = if r == 0 {
                clamp(param.encode(&self.hyper))
            } else if r == 1 && opts.smooth_start {
                clamp(param.encode(&Hyper::smooth_start(&self.x, &self.y, self.dim, mean)?))
            } else if opts.random_starts == RandomStarts::WholeBounds {
                lo.iter().zip(&hi).map(|(&a, &b)| if b > a { rng.random_range(a..b) } else { a }).collect()
            } else {
                let mut log_uniform = |(a, b): (f64, f64)| if b > a { rng.random_range(a.ln()..b.ln()).exp() } else { a };
                let sigma_f = log_uniform(start_box.sigma_f);
                let sigma_n = log_uniform(start_box.sigma_n);
                let ls = start_box.lengthscales.iter().map(|&ab| log_uniform(ab)).collect();
                clamp(param.encode(&Hyper::new(sigma_f, sigma_n, ls)?))
            };
            let start = param.decode(&theta0)?;
            match self.ml_ii_run(param, &theta0, &lo, &hi, &opts.lbfgs, &mut ws) {
                Ok(rep) => {
                    let lml = -rep.f / scale;
                    let h = param.decode(&rep.x)?;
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
        let Some((best_restart, mut hyper, mut lml)) = best else {
            let last = restarts
                .last()
                .and_then(|r| r.outcome.clone().err())
                .unwrap_or_else(|| "no restart ran".into());
            return Err(GpError::FitFailed { restarts: opts.restarts, last });
        };
        let pruning = match opts.relevance {
            Relevance::MlII => None,
            Relevance::Prune(p) => {
                Some(self.prune(&mut hyper, &mut lml, param, &bounds, (&lo, &hi), &opts.lbfgs, &p, &mut ws)?)
            }
        };
        self.set_hyper(hyper.clone())?;
        Ok(HyperFitReport {
            hyper,
            log_marginal_likelihood: self.log_marginal_likelihood(),
            best_restart,
            restarts,
            bounds,
            pruning,
        })
    }
}

impl GpRegression {
    /// One L-BFGS run of ML-II from `theta0` within `[lo, hi]` (objective `−log p / N` in the
    /// variables of `param`), with the `N × N` buffers of `ws`.
    fn ml_ii_run(
        &self,
        param: LengthscaleParam,
        theta0: &[f64],
        lo: &[f64],
        hi: &[f64],
        lbfgs: &LbfgsOptions,
        ws: &mut LmlWorkspace,
    ) -> Result<crate::optimize::LbfgsReport, crate::optimize::OptimizeError> {
        let scale = 1.0 / self.len() as f64;
        let objective = |theta: &[f64], g: &mut [f64]| -> f64 {
            let Ok(h) = param.decode(theta) else {
                return f64::INFINITY;
            };
            match self.lml_at_in(&h, Some(g), ws) {
                Ok(v) => {
                    param.chain_gradient(&h, g);
                    for gi in g.iter_mut() {
                        *gi *= -scale;
                    }
                    -v * scale
                }
                Err(_) => f64::INFINITY,
            }
        };
        minimize(objective, theta0, lo, hi, lbfgs)
    }

    /// The number of inputs in the model (`ℓ_d` below its upper bound) and the BIC and
    /// `L_LOO` of `h` (see [`PruneCriterion`]).
    fn prune_scores(&self, h: &Hyper, lml: f64, bounds: &HyperBounds, ws: &mut LmlWorkspace) -> Result<(f64, f64), GpError> {
        let on = (0..self.dim).filter(|&d| h.lengthscales[d] < bounds.lengthscales[d].1 * (1.0 - 1e-9)).count();
        let bic = lml - 0.5 * (2 + on) as f64 * (self.len() as f64).ln();
        let loo = self.loo_at_in(h, ws)?.log_predictive;
        Ok((bic, loo))
    }

    /// Backward elimination of inputs ([`Relevance::Prune`]) from ML-II's optimum `hyper`
    /// (log ML `lml`), both updated to the pruned model's.
    ///
    /// Step: among the inputs not yet tried whose `ℓ_d` is below its upper bound `u_d`, take the
    /// one with the largest `ℓ_d / r_d` (the least relevant by its length-scale), pin
    /// `ℓ_d = u_d` (lower = upper in the optimiser's box), refit the other hyper-parameters from
    /// the current point, and keep the pin if the criterion's score did not drop by more than
    /// the tolerance. At `u_d = 1e5 r_d` an input contributes the factor
    /// `exp(−½ (x_d − x'_d)² / u_d²) ≥ 1 − 5·10⁻¹¹` to every kernel entry: "pinned there" is
    /// "removed from the model".
    #[allow(clippy::too_many_arguments)]
    fn prune(
        &self,
        hyper: &mut Hyper,
        lml: &mut f64,
        param: LengthscaleParam,
        bounds: &HyperBounds,
        (lo, hi): (&[f64], &[f64]),
        lbfgs: &LbfgsOptions,
        opts: &PruneOptions,
        ws: &mut LmlWorkspace,
    ) -> Result<PruneReport, GpError> {
        let n = self.len() as f64;
        let mean = self.compute_mean();
        let (_, ranges) = data_scales(&self.x, &self.y, self.dim, mean);
        let ml_ii_hyper = hyper.clone();
        let ml_ii_lml = *lml;
        let (ml_ii_bic, ml_ii_loo) = self.prune_scores(hyper, *lml, bounds, ws)?;
        let score = |bic: f64, loo: f64| match opts.criterion {
            PruneCriterion::Bic => bic,
            PruneCriterion::Loo => loo,
        };
        let (mut bic, mut loo) = (ml_ii_bic, ml_ii_loo);
        let (lo0, hi0) = (lo, hi);
        let (mut lo, mut hi) = (lo.to_vec(), hi.to_vec());
        let mut tried = vec![false; self.dim];
        let mut steps = Vec::new();
        let mut rejections = 0usize;
        while rejections < opts.max_rejections {
            let candidate = (0..self.dim)
                .filter(|&d| !tried[d] && hyper.lengthscales[d] < bounds.lengthscales[d].1 * (1.0 - 1e-9))
                .max_by(|&a, &b| (hyper.lengthscales[a] / ranges[a]).total_cmp(&(hyper.lengthscales[b] / ranges[b])));
            let Some(d) = candidate else { break };
            tried[d] = true;
            let pinned = match param {
                LengthscaleParam::Log => hi[d + 2],
                LengthscaleParam::Inverse => lo[d + 2],
            };
            let (mut t_lo, mut t_hi) = (lo.clone(), hi.clone());
            t_lo[d + 2] = pinned;
            t_hi[d + 2] = pinned;
            let mut theta0 = param.encode(hyper);
            for (t, (&a, &b)) in theta0.iter_mut().zip(t_lo.iter().zip(&t_hi)) {
                *t = t.clamp(a, b);
            }
            let refit = match self.ml_ii_run(param, &theta0, &t_lo, &t_hi, lbfgs, ws) {
                Ok(rep) => {
                    let h = param.decode(&rep.x)?;
                    let new_lml = -rep.f * n;
                    match self.prune_scores(&h, new_lml, bounds, ws) {
                        Ok((b, l)) => Some((h, new_lml, b, l, rep.evaluations)),
                        Err(_) => None,
                    }
                }
                Err(_) => None,
            };
            let Some((h, new_lml, new_bic, new_loo, evaluations)) = refit else {
                steps.push(PruneStep {
                    input: d,
                    lengthscale: hyper.lengthscales[d],
                    log_marginal_likelihood: f64::NEG_INFINITY,
                    bic: f64::NEG_INFINITY,
                    loo: f64::NEG_INFINITY,
                    evaluations: 0,
                    kept: false,
                });
                rejections += 1;
                continue;
            };
            let kept = score(new_bic, new_loo) >= score(bic, loo) - opts.tolerance;
            steps.push(PruneStep {
                input: d,
                lengthscale: hyper.lengthscales[d],
                log_marginal_likelihood: new_lml,
                bic: new_bic,
                loo: new_loo,
                evaluations,
                kept,
            });
            if kept {
                *hyper = h;
                *lml = new_lml;
                (bic, loo) = (new_bic, new_loo);
                lo = t_lo;
                hi = t_hi;
                rejections = 0;
            } else {
                rejections += 1;
            }
        }
        let cv_check = match opts.cv_folds {
            Some(folds) if steps.iter().any(|s| s.kept) => {
                let ml_ii = self.kfold_log_predictive_in(&ml_ii_hyper, param, lo0, hi0, lbfgs, folds)?;
                let pruned = self.kfold_log_predictive_in(hyper, param, &lo, &hi, lbfgs, folds)?;
                let kept_pruned = pruned >= ml_ii;
                if !kept_pruned {
                    *hyper = ml_ii_hyper.clone();
                    *lml = ml_ii_lml;
                    (bic, loo) = (ml_ii_bic, ml_ii_loo);
                }
                Some(CvCheck { folds, ml_ii, pruned, kept_pruned })
            }
            _ => None,
        };
        Ok(PruneReport {
            criterion: opts.criterion,
            ml_ii_hyper,
            ml_ii_log_marginal_likelihood: ml_ii_lml,
            ml_ii_bic,
            ml_ii_loo,
            bic,
            loo,
            steps,
            cv_check,
        })
    }

    /// `K`-fold cross-validation with refits of the model with hyper-parameters `hyper` and
    /// the box of [`HyperBounds::from_data`] (see [`GpRegression::kfold_log_predictive_in`]).
    pub fn kfold_log_predictive(&self, hyper: &Hyper, folds: usize) -> Result<f64, GpError> {
        let mean = self.compute_mean();
        let bounds = HyperBounds::from_data(&self.x, &self.y, self.dim, mean);
        let param = LengthscaleParam::Inverse;
        let (lo, hi) = param.var_box(&bounds);
        self.kfold_log_predictive_in(hyper, param, &lo, &hi, &HyperFitOptions::default().lbfgs, folds)
    }

    /// `K`-fold cross-validation with refits:
    ///
    /// ```text
    /// CV_K = Σ_{j<K} Σ_{i ∈ F_j} log N(y_i; μ_i^{(−j)}, s_i^{(−j)2} + σ_n^{(−j)2} + v_i),
    /// F_j = {i : i mod K = j},
    /// ```
    ///
    /// where `μ^{(−j)}, s^{(−j)2}` are the posterior mean and latent variance of the model of the
    /// points outside fold `F_j`, its hyper-parameters refitted by ML-II (one L-BFGS run from
    /// `hyper`, within the optimiser box `[lo, hi]` of `param`, so that pinned inputs stay
    /// pinned), and `v_i` the point's extra noise variance. Unlike the closed-form
    /// leave-one-out score (GPML §5.4.2), the held-out points have no say in the
    /// hyper-parameters that predict them. If a fold's refit fails, that fold is predicted at
    /// `hyper`. Cost: `K` ML-II runs at `(1 − 1/K) N` points.
    pub(crate) fn kfold_log_predictive_in(
        &self,
        hyper: &Hyper,
        param: LengthscaleParam,
        lo: &[f64],
        hi: &[f64],
        lbfgs: &LbfgsOptions,
        folds: usize,
    ) -> Result<f64, GpError> {
        let n = self.len();
        if !(2..=n).contains(&folds) {
            return Err(GpError::InvalidOption { name: "folds", reason: format!("must lie in 2..={n}, got {folds}") });
        }
        let d = self.dim;
        let noisy = self.noise.iter().any(|&v| v != 0.0);
        let mut theta0 = param.encode(hyper);
        for (t, (&a, &b)) in theta0.iter_mut().zip(lo.iter().zip(hi)) {
            *t = t.clamp(a, b);
        }
        let mut total = 0.0;
        for j in 0..folds {
            let (mut xt, mut yt, mut vt) = (Vec::new(), Vec::new(), Vec::new());
            let (mut xv, mut yv, mut vv) = (Vec::new(), Vec::new(), Vec::new());
            for i in 0..n {
                let row = &self.x[i * d..(i + 1) * d];
                if i % folds == j {
                    xv.extend_from_slice(row);
                    yv.push(self.y[i]);
                    vv.push(self.noise[i]);
                } else {
                    xt.extend_from_slice(row);
                    yt.push(self.y[i]);
                    vt.push(self.noise[i]);
                }
            }
            let mut gp = GpRegression::from_data(d, hyper.clone(), self.config, &xt, &yt)?;
            if noisy {
                gp.set_targets_and_noise(&yt, &vt)?;
            }
            let refit = gp.ml_ii_run(param, &theta0, lo, hi, lbfgs, &mut LmlWorkspace::default()).ok().and_then(|r| param.decode(&r.x).ok());
            if let Some(h) = refit {
                gp.set_hyper(h)?;
            }
            let m = yv.len();
            let (mut mean, mut var) = (vec![0.0; m], vec![0.0; m]);
            gp.predict_batch(&xv, &mut mean, &mut var, &mut super::PredictScratch::new())?;
            let s2n = gp.hyper().sigma_n * gp.hyper().sigma_n;
            for i in 0..m {
                let s2 = var[i] + s2n + vv[i];
                let r = yv[i] - mean[i];
                total += -0.5 * (r * r / s2 + s2.ln() + LN_2PI);
            }
        }
        Ok(total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::GpConfig;

    fn model() -> GpRegression {
        let d = 3;
        let n = 30;
        let x: Vec<f64> = (0..n * d).map(|i| ((i as f64) * 0.37).sin()).collect();
        let y: Vec<f64> = x.chunks(d).map(|r| (2.0 * r[0]).sin() + 0.3 * r[1]).collect();
        let h = Hyper::new(0.9, 0.2, vec![0.7, 1.9, 40.0]).unwrap();
        GpRegression::from_data(d, h, GpConfig::default(), &x, &y).unwrap()
    }

    /// `log p` and its gradient in the variables of `param`, at the variables `t`.
    fn value_and_grad(gp: &GpRegression, param: LengthscaleParam, t: &[f64]) -> (f64, Vec<f64>) {
        let h = param.decode(t).unwrap();
        let mut g = vec![0.0; t.len()];
        let v = gp.lml_at(&h, Some(&mut g)).unwrap();
        param.chain_gradient(&h, &mut g);
        (v, g)
    }

    #[test]
    fn chain_rule_gradient_matches_central_differences_in_both_parametrisations() {
        let gp = model();
        for param in [LengthscaleParam::Log, LengthscaleParam::Inverse] {
            let t = param.encode(gp.hyper());
            let back = param.decode(&t).unwrap().to_log();
            for (a, b) in back.iter().zip(gp.hyper().to_log()) {
                assert!((a - b).abs() <= 1e-15, "{param:?}: decode ∘ encode = id ({a} vs {b})");
            }
            let (_, g) = value_and_grad(&gp, param, &t);
            for j in 0..t.len() {
                let h = 1e-6 * t[j].abs().max(1e-2);
                let (mut tp, mut tm) = (t.clone(), t.clone());
                tp[j] += h;
                tm[j] -= h;
                let fd = (value_and_grad(&gp, param, &tp).0 - value_and_grad(&gp, param, &tm).0) / (2.0 * h);
                assert!((fd - g[j]).abs() <= 1e-6 * (1.0 + fd.abs()), "{param:?} θ_{j}: analytic {} vs fd {fd}", g[j]);
            }
        }
    }

    /// The small pruning problem of the tests below: 60 points in 3-D, `y = sin(2 x0) + noise`
    /// (x1 and x2 irrelevant), the model at `σ_f = 1, σ_n = 0.1, ℓ = 1`.
    fn small_pruning_problem() -> GpRegression {
        use rand::SeedableRng;
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let (d, n) = (3, 60);
        let x: Vec<f64> = (0..n * d).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f64> = x.chunks(d).map(|r| (2.0 * r[0]).sin() + 0.1 * rng.random_range(-1.7..1.7)).collect();
        let start = Hyper::isotropic(d, 1.0, 0.1, 1.0).unwrap();
        GpRegression::from_data(d, start, GpConfig::default(), &x, &y).unwrap()
    }

    /// Pruning on a small problem (`y = sin(2 x0) + noise`, x1 and x2 irrelevant): the model
    /// installed is the one reported, every switched-off input sits at its upper bound, the
    /// relevant input stays on, each kept switch did not lower the criterion's score, and a
    /// negative tolerance is rejected. With `Relevance::MlII` there is no pruning report.
    #[test]
    fn pruning_switches_inputs_off_at_the_upper_bound_and_never_lowers_the_score() {
        use rand::SeedableRng;
        let plain = small_pruning_problem();
        let n = plain.len();
        let rep = plain.clone().fit_hyperparameters(&HyperFitOptions::default(), &mut rand::rngs::StdRng::seed_from_u64(0)).unwrap();
        assert!(rep.pruning.is_none());
        for criterion in [PruneCriterion::Bic, PruneCriterion::Loo] {
            let mut gp = plain.clone();
            let opts = HyperFitOptions {
                relevance: Relevance::Prune(PruneOptions { criterion, max_rejections: usize::MAX, tolerance: 0.0, cv_folds: None }),
                ..HyperFitOptions::default()
            };
            let rep = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).unwrap();
            let p = rep.pruning.as_ref().unwrap();
            assert_eq!(gp.hyper(), &rep.hyper);
            assert!((gp.log_marginal_likelihood() - rep.log_marginal_likelihood).abs() < 1e-6 * n as f64);
            assert!(rep.hyper.lengthscales[0] < 2.0, "{criterion:?}: x0 stays on: {:?}", rep.hyper);
            let (mut bic, mut loo) = (p.ml_ii_bic, p.ml_ii_loo);
            for s in &p.steps {
                if s.kept {
                    let u = rep.bounds.lengthscales[s.input].1;
                    assert!((rep.hyper.lengthscales[s.input] / u - 1.0).abs() < 1e-12, "{criterion:?}: {s:?}");
                    let (new, old) = match criterion {
                        PruneCriterion::Bic => (s.bic, bic),
                        PruneCriterion::Loo => (s.loo, loo),
                    };
                    assert!(new >= old, "{criterion:?}: kept a switch that lowered the score: {s:?}");
                    (bic, loo) = (s.bic, s.loo);
                }
            }
            assert_eq!((p.bic, p.loo), (bic, loo));
            assert!(p.steps.iter().any(|s| s.input == 0 && !s.kept), "{criterion:?}: x0 tried and kept on: {:?}", p.steps);
        }
        let bad = HyperFitOptions {
            relevance: Relevance::Prune(PruneOptions { tolerance: -1.0, ..PruneOptions::default() }),
            ..HyperFitOptions::default()
        };
        let err = plain.clone().fit_hyperparameters(&bad, &mut rand::rngs::StdRng::seed_from_u64(0));
        assert!(matches!(err, Err(GpError::InvalidOption { .. })), "{err:?}");
    }

    /// `kfold_log_predictive` equals the same computation done by hand through the public API:
    /// per fold a model of the other points, refitted by `fit_hyperparameters` with one start
    /// (the given hyper-parameters, the default bounds), and `Σ log N(y; μ, s² + σ_n² + v)` over
    /// the held-out points — with and without per-target noise; `K` outside `2..=N` is an
    /// error.
    #[test]
    fn kfold_cv_equals_refitting_each_fold_by_hand() {
        use rand::SeedableRng;
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (d, n) = (3, 23);
        let x: Vec<f64> = (0..n * d).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f64> = x.chunks(d).map(|r| (2.0 * r[0]).sin() + 0.3 * r[1] + 0.1 * rng.random_range(-1.7..1.7)).collect();
        let v: Vec<f64> = (0..n).map(|i| if i % 4 == 1 { 0.02 * (1 + i % 3) as f64 } else { 0.0 }).collect();
        let h = Hyper::new(1.1, 0.15, vec![0.8, 2.0, 30.0]).unwrap();
        for noisy in [false, true] {
            let mut gp = GpRegression::from_data(d, h.clone(), GpConfig::default(), &x, &y).unwrap();
            if noisy {
                gp.set_targets_and_noise(&y, &v).unwrap();
            }
            for k in [2, 5, n] {
                let cv = gp.kfold_log_predictive(&h, k).unwrap();
                let mut by_hand = 0.0;
                for j in 0..k {
                    let keep: Vec<usize> = (0..n).filter(|i| i % k != j).collect();
                    let out: Vec<usize> = (0..n).filter(|i| i % k == j).collect();
                    let xt: Vec<f64> = keep.iter().flat_map(|&i| x[i * d..(i + 1) * d].to_vec()).collect();
                    let yt: Vec<f64> = keep.iter().map(|&i| y[i]).collect();
                    let mut m = GpRegression::from_data(d, h.clone(), GpConfig::default(), &xt, &yt).unwrap();
                    if noisy {
                        let vt: Vec<f64> = keep.iter().map(|&i| v[i]).collect();
                        m.set_targets_and_noise(&yt, &vt).unwrap();
                    }
                    let bounds = HyperBounds::from_data(&x, &y, d, 0.0);
                    let opts = HyperFitOptions { restarts: 1, bounds: Some(bounds), ..HyperFitOptions::default() };
                    m.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).unwrap();
                    let sn2 = m.hyper().sigma_n * m.hyper().sigma_n;
                    for &i in &out {
                        let p = m.predict(&x[i * d..(i + 1) * d]);
                        let s2 = p.variance + sn2 + if noisy { v[i] } else { 0.0 };
                        by_hand += -0.5 * ((y[i] - p.mean).powi(2) / s2 + (2.0 * std::f64::consts::PI * s2).ln());
                    }
                }
                assert!((cv - by_hand).abs() <= 1e-9 * (1.0 + by_hand.abs()), "noisy {noisy}, K = {k}: {cv} vs {by_hand}");
            }
            for k in [0, 1, n + 1] {
                assert!(matches!(gp.kfold_log_predictive(&h, k), Err(GpError::InvalidOption { .. })), "K = {k}");
            }
        }
    }

    /// With `cv_folds`, the check runs after a pruning that switched something off, and the
    /// installed model is the pruned one exactly when its CV score is not below ML-II's (else
    /// ML-II's optimum, with its BIC and log ML in the report); `cv_folds` outside `2..=N` is an
    /// error.
    #[test]
    fn cv_check_installs_the_model_it_prefers() {
        use rand::SeedableRng;
        let plain = small_pruning_problem();
        let n = plain.len();
        let opts = HyperFitOptions {
            relevance: Relevance::Prune(PruneOptions { max_rejections: usize::MAX, cv_folds: Some(4), ..PruneOptions::default() }),
            ..HyperFitOptions::default()
        };
        let mut gp = plain.clone();
        let rep = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).unwrap();
        let p = rep.pruning.as_ref().unwrap();
        assert!(p.steps.iter().any(|s| s.kept), "something is switched off here: {:?}", p.steps);
        let c = p.cv_check.as_ref().expect("the check ran");
        assert_eq!(c.folds, 4);
        assert_eq!(c.kept_pruned, c.pruned >= c.ml_ii);
        assert_eq!(gp.hyper(), &rep.hyper);
        if c.kept_pruned {
            assert!(rep.hyper != p.ml_ii_hyper);
        } else {
            assert_eq!(rep.hyper, p.ml_ii_hyper);
            assert_eq!(p.bic, p.ml_ii_bic);
        }
        assert!((gp.log_marginal_likelihood() - rep.log_marginal_likelihood).abs() < 1e-6 * n as f64);
        for k in [1, n + 1] {
            let bad = HyperFitOptions { relevance: Relevance::Prune(PruneOptions { cv_folds: Some(k), ..PruneOptions::default() }), ..HyperFitOptions::default() };
            let err = plain.clone().fit_hyperparameters(&bad, &mut rand::rngs::StdRng::seed_from_u64(0));
            assert!(matches!(err, Err(GpError::InvalidOption { .. })), "K = {k}: {err:?}");
        }
    }

    #[test]
    fn bounds_cover_the_starts_and_reject_bad_intervals() {
        let gp = model();
        let b = HyperBounds::from_data(gp.inputs(), gp.targets(), 3, 0.0);
        let s = HyperBounds::start_box_from_data(gp.inputs(), gp.targets(), 3, 0.0);
        assert_eq!(s.intersect(&b).as_ref(), Some(&s), "the start box lies inside the bounds");
        let h = Hyper::smooth_start(gp.inputs(), gp.targets(), 3, 0.0).unwrap();
        for (l, (lo, hi)) in h.lengthscales.iter().zip(&b.lengthscales) {
            assert!(lo < l && l < hi);
        }
        let mut bad = b.clone();
        bad.sigma_n = (1.0, 0.5);
        assert!(matches!(bad.check(), Err(GpError::InvalidOption { .. })));
    }
}
