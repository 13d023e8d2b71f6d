//! The surrogate of model-based improvement (`learner.model_iterations`, not the paper): the
//! forward model of the context-free outcome, and the score of an ω at a context through it.
//! Gating fits the models and sends them in every update's Dataset; the learner scores the ω it
//! draws with [`ball_score`]; gating's upper level can score options with it
//! (`gating.option_mean = "model"`).
//!
//! Per option k a least-squares model c(ω) ≈ Bᵀ φ(x(ω)) of the context-free outcome
//! c = (p_hit,x, p_hit,z, v0) of a throw (docs/TASKS.md), fitted to the option's latest
//! `gating.forward_model_window` throws. Its input x(ω) = (p, ṗ) ∈ R⁴ is the arm's release
//! state from the arm's own forward kinematics ([`prefhrl_ball::release_state`]) of the ω the
//! joint encoders measured ([`Outcome::measured_omega`]); φ(x) = (1, x, x_i x_j (i ≤ j)) has
//! 15 entries ([`ForwardModel::regressors`]). The model knows the robot's body, not the ball's
//! flight, the landscape or the goal; it never sees a reward.
//!
//! The [`Surrogate`] bundles, for the learner, these models and R̄ as a function of the outcome:
//! the preference model's weights of the [`RewardTable`] (or, for the true-reward reference,
//! the task's true reward R(o)).

use std::collections::VecDeque;

use faer::linalg::solvers::Solve;
use prefhrl_ball::{BallOption, BallParams, ContextFreeOutcome, release_state, true_reward};
use prefhrl_gp::exp_nonpositive;
use prefhrl_protocol::*;

use crate::ballistic::{BallisticModel, KIND_BALLISTIC, LandscapeSamples};

/// Outputs of the ball's context-free outcome: p_hit,x, p_hit,z, v0.
pub const BALL_CONTEXT_FREE_LEN: usize = 3;

/// The forward model's input x(ω): the release state (p_x, p_z, ṗ_x, ṗ_z) of option k's arm.
pub fn ball_model_input(params: &BallParams, option: u32, omega: &[f64]) -> Option<[f64; 4]> {
    let option = BallOption::from_index(option as usize).ok()?;
    let w: [f64; 6] = omega.get(..6)?.try_into().ok()?;
    let (p, v) = release_state(params, option, &w);
    let x = [p[0], p[1], v[0], v[1]];
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The latest throws of one option: (context s, x(ω_measured), context-free outcome), and
/// how the model fitted to them is used (`bandwidth` h: 0 global, > 0 local in the context).
#[derive(Debug, Clone, Default)]
pub struct ThrowWindow {
    capacity: usize,
    bandwidth: f64,
    throws: VecDeque<(f64, [f64; 4], [f64; BALL_CONTEXT_FREE_LEN])>,
}

impl ThrowWindow {
    /// A global model on the latest `capacity` throws.
    pub fn new(capacity: usize) -> Self {
        Self::local(capacity, 0.0)
    }

    /// A model local in the context with bandwidth h (`gating.forward_model_bandwidth`; 0 =
    /// global). A local window keeps at most [`MAX_FORWARD_THROWS`] throws (they travel with the
    /// model).
    pub fn local(capacity: usize, bandwidth: f64) -> Self {
        let capacity = if bandwidth > 0.0 { capacity.min(MAX_FORWARD_THROWS) } else { capacity };
        ThrowWindow { capacity, bandwidth: bandwidth.max(0.0), throws: VecDeque::with_capacity(capacity + 1) }
    }

    pub fn push(&mut self, s: f64, x: [f64; 4], c: [f64; BALL_CONTEXT_FREE_LEN]) {
        self.throws.push_back((s, x, c));
        while self.throws.len() > self.capacity {
            self.throws.pop_front();
        }
    }

    pub fn len(&self) -> usize {
        self.throws.len()
    }

    /// The kernel count of throws near context s: Σ_i exp(−½ (s_i − s)²/h²).
    pub fn count_near(&self, s: f64, h: f64) -> f64 {
        self.throws.iter().map(|(si, _, _)| exp_nonpositive(-0.5 * ((si - s) / h).powi(2))).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.throws.is_empty()
    }

    /// The unweighted fit ([`weighted_fit`]) and, for a local model, the throws; `n_features`
    /// 0 (no model) with fewer throws than regressors or a singular system.
    pub fn fit(&self) -> ForwardModel {
        let mut model = ForwardModel {
            n_features: 0,
            output_len: BALL_CONTEXT_FREE_LEN as u32,
            n_throws: 0,
            kind: crate::ballistic::KIND_QUADRATIC,
            local_bandwidth: 0.0,
            coefficients: [[0.0; MAX_CONTEXT_FREE_DIM]; MAX_FORWARD_FEATURES],
            throws: [ForwardThrow { context: 0.0, input: [0.0; 4], output: [0.0; MAX_CONTEXT_FREE_DIM] }; MAX_FORWARD_THROWS],
        };
        let Some(fit) = weighted_fit(self.throws.iter().map(|(_, x, c)| (x, c, 1.0))) else { return model };
        model.n_features = fit.n_features as u32;
        model.coefficients = fit.coefficients;
        if self.bandwidth > 0.0 {
            model.local_bandwidth = self.bandwidth;
            model.n_throws = self.throws.len() as u32;
            for (slot, (s, x, c)) in model.throws.iter_mut().zip(&self.throws) {
                slot.context = *s;
                slot.input = *x;
                slot.output[..BALL_CONTEXT_FREE_LEN].copy_from_slice(c);
            }
        }
        model
    }
}

/// One fitted forward model (what scores ω at one context): the coefficients B of the
/// least-squares model, or the ballistic model over the observed ground
/// ([`crate::ballistic`]), which then predicts instead.
#[derive(Debug, Clone)]
pub struct FittedModel {
    pub n_features: usize,
    pub coefficients: [[f64; MAX_CONTEXT_FREE_DIM]; MAX_FORWARD_FEATURES],
    pub ballistic: Option<std::sync::Arc<BallisticModel>>,
}

impl FittedModel {
    /// ĉ = (p̂_hit,x, p̂_hit,z, v̂0) into `out`: Bᵀ φ(x), or the ballistic model's prediction.
    pub fn predict(&self, x: &[f64; 4], phi: &mut Vec<f64>, out: &mut [f64; BALL_CONTEXT_FREE_LEN]) -> Option<()> {
        if let Some(b) = &self.ballistic {
            *out = b.predict(x)?;
            return Some(());
        }
        ForwardModel::regressors(x, phi);
        if phi.len() != self.n_features {
            return None;
        }
        for (t, o) in out.iter_mut().enumerate() {
            *o = phi.iter().zip(&self.coefficients[..self.n_features]).map(|(p, c)| p * c[t]).sum();
        }
        Some(())
    }
}

/// Weighted ridge least squares B = (ΦᵀWΦ + λI)⁻¹ ΦᵀW C over (x_i, c_i, w_i), λ = 1e-6 ·
/// tr(ΦᵀWΦ)/F (relative, so a common scale of the weights changes nothing); `None` with fewer
/// throws than regressors, a singular system or a non-finite coefficient.
pub fn weighted_fit<'a>(throws: impl Iterator<Item = (&'a [f64; 4], &'a [f64; BALL_CONTEXT_FREE_LEN], f64)> + Clone) -> Option<FittedModel> {
    let mut phi = Vec::with_capacity(MAX_FORWARD_FEATURES);
    ForwardModel::regressors(&[0.0; 4], &mut phi);
    let f = phi.len();
    if throws.clone().count() < f || f > MAX_FORWARD_FEATURES {
        return None;
    }
    let mut g = faer::Mat::<f64>::zeros(f, f);
    let mut b = faer::Mat::<f64>::zeros(f, BALL_CONTEXT_FREE_LEN);
    for (x, c, wt) in throws {
        ForwardModel::regressors(x, &mut phi);
        for i in 0..f {
            let wp = wt * phi[i];
            for j in 0..f {
                g[(i, j)] += wp * phi[j];
            }
            for (t, ct) in c.iter().enumerate() {
                b[(i, t)] += wp * ct;
            }
        }
    }
    let ridge = 1e-6 * (0..f).map(|i| g[(i, i)]).sum::<f64>() / f as f64;
    if !(ridge > 0.0) {
        return None;
    }
    for i in 0..f {
        g[(i, i)] += ridge;
    }
    let llt = g.llt(faer::Side::Lower).ok()?;
    let coef = llt.solve(&b);
    let mut out = FittedModel { n_features: f, coefficients: [[0.0; MAX_CONTEXT_FREE_DIM]; MAX_FORWARD_FEATURES], ballistic: None };
    for i in 0..f {
        for t in 0..BALL_CONTEXT_FREE_LEN {
            if !coef[(i, t)].is_finite() {
                return None;
            }
            out.coefficients[i][t] = coef[(i, t)];
        }
    }
    Some(out)
}

/// The model that scores ω at context s: the global fit, or for a local model
/// (`local_bandwidth` h > 0) the fit with weights w_i = exp(−½ (s_i − s)²/h²) on the option's
/// throws. Where few throws are near s (effective count (Σw)²/Σw² below twice the number of
/// regressors) h is widened by 1.5× up to four times, then the global fit is used. A ballistic
/// model ([`crate::ballistic`], kind 1) is the same at every s. `None` without a model.
pub fn model_at(fm: &ForwardModel, s: f64, params: &BallParams) -> Option<FittedModel> {
    let f = fm.n_features as usize;
    if fm.kind == KIND_BALLISTIC {
        let ballistic = Some(std::sync::Arc::new(BallisticModel::from_message(params.gravity, fm)?));
        return Some(FittedModel { n_features: f.min(MAX_FORWARD_FEATURES), coefficients: fm.coefficients, ballistic });
    }
    if f == 0 || f > MAX_FORWARD_FEATURES {
        return None;
    }
    let global = FittedModel { n_features: f, coefficients: fm.coefficients, ballistic: None };
    let n = (fm.n_throws as usize).min(MAX_FORWARD_THROWS);
    if !(fm.local_bandwidth > 0.0) || n == 0 {
        return Some(global);
    }
    let throws = &fm.throws[..n];
    let mut h = fm.local_bandwidth;
    for _ in 0..5 {
        let weight = |t: &ForwardThrow| exp_nonpositive(-0.5 * ((t.context - s) / h).powi(2));
        let (sw, sw2) = throws.iter().map(weight).fold((0.0, 0.0), |(a, b), w| (a + w, b + w * w));
        if sw2 > 0.0 && sw * sw / sw2 >= 2.0 * f as f64 {
            let items = throws.iter().map(move |t| {
                let c: &[f64; BALL_CONTEXT_FREE_LEN] = t.output[..BALL_CONTEXT_FREE_LEN].try_into().unwrap_or(&[0.0; BALL_CONTEXT_FREE_LEN]);
                (&t.input, c, weight(t))
            });
            return Some(weighted_fit(items).unwrap_or_else(|| global.clone()));
        }
        h *= 1.5;
    }
    Some(global)
}

/// R̄(o) = offset + Σ_i β_i σ_f² exp(−½ Σ_d (o_d − o_i,d)² / ℓ_d²) [+ Σ_d c_d o_d, the
/// preference kernel's linear term when it has one] laid out for speed: the
/// support scaled by 1/ℓ per dimension, one slice per dimension, β_i σ_f² in one slice, and
/// the branch-free [`exp_nonpositive`] so the loop vectorises. Same value as
/// [`Surrogate::preference_mean`] (the definition) to round-off.
#[derive(Debug, Clone, Default)]
pub struct RewardFunction {
    inv_lengthscales: Vec<f64>,
    /// `scaled[d][i]` = o_i,d / ℓ_d.
    scaled: Vec<Vec<f64>>,
    weights: Vec<f64>,
    offset: f64,
    /// The linear term's slopes c_d; empty when they are all 0 (the SE kernel alone).
    slopes: Vec<f64>,
    /// Per dimension the range [min_i o_i,d, max_i o_i,d] of the outcomes the reward model was
    /// fitted on (empty without support).
    support_box: Vec<(f64, f64)>,
    /// The same range over the outcomes with a weight β_i ≠ 0: those in at least one answered
    /// preference (at the Laplace mode β = ∇ ln p(D | f), which is 0 for an outcome no answer
    /// names). Empty when no weight is ≠ 0.
    answered_box: Vec<(f64, f64)>,
    /// [`RewardFunction::within_support`] / [`RewardFunction::within_answers`]: an outcome is
    /// scored at its nearest point of this box.
    clamp_box: Option<Vec<(f64, f64)>>,
    /// The slopes' posterior covariance Σ_c (row-major `d × d`; empty without a linear term).
    slope_cov: Vec<f64>,
    /// The mean of the outcomes with a weight β_i ≠ 0 (empty when none is).
    answered_centre: Vec<f64>,
    /// [`RewardFunction::with_trend_penalty`]'s κ (0: off).
    trend_penalty: f64,
}

impl RewardFunction {
    /// R̄ of a [`SurrogateKind::PreferenceMean`] surrogate; `None` for the other kinds.
    pub fn from_surrogate(s: &Surrogate) -> Option<Self> {
        if s.kind() != SurrogateKind::PreferenceMean {
            return None;
        }
        let d = (s.outcome_len as usize).min(MAX_OUTCOME_DIM);
        let n = (s.n_support as usize).min(MAX_OUTCOMES);
        let inv: Vec<f64> = s.lengthscales[..d].iter().map(|l| 1.0 / l).collect();
        let scaled = (0..d).map(|j| s.support[..n].iter().map(|x| x[j] * inv[j]).collect()).collect();
        let s2 = s.sigma_f * s.sigma_f;
        let weights = s.weights[..n].iter().map(|b| b * s2).collect();
        let slopes = if s.linear_slopes[..d].iter().all(|c| *c == 0.0) { Vec::new() } else { s.linear_slopes[..d].to_vec() };
        let range = |keep: &dyn Fn(usize) -> bool| -> Vec<(f64, f64)> {
            if !(0..n).any(keep) {
                return Vec::new();
            }
            (0..d).map(|j| (0..n).filter(|&i| keep(i)).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), i| (lo.min(s.support[i][j]), hi.max(s.support[i][j])))).collect()
        };
        let support_box = range(&|_| true);
        let answered_box = range(&|i| s.weights[i] != 0.0);
        let slope_cov = if slopes.is_empty() { Vec::new() } else { (0..d * d).map(|k| s.linear_slope_cov[(k / d) * MAX_OUTCOME_DIM + k % d]).collect() };
        let named: Vec<usize> = (0..n).filter(|&i| s.weights[i] != 0.0).collect();
        let answered_centre = if named.is_empty() { Vec::new() } else { (0..d).map(|j| named.iter().map(|&i| s.support[i][j]).sum::<f64>() / named.len() as f64).collect() };
        Some(RewardFunction {
            inv_lengthscales: inv,
            scaled,
            weights,
            offset: s.offset,
            slopes,
            support_box,
            answered_box,
            clamp_box: None,
            slope_cov,
            answered_centre,
            trend_penalty: 0.0,
        })
    }

    /// The same R̄, but an outcome outside the box of the support's outcomes (per dimension
    /// their min and max) is scored at its nearest point in the box: R̄ is constant beyond the
    /// outcomes the reward model has seen, so a trend fitted to few answers cannot reward an
    /// outcome far from every answer (`learner.model_outcomes = "seen"`). No support: unchanged.
    pub fn within_support(mut self) -> Self {
        self.clamp_box = (!self.support_box.is_empty()).then(|| self.support_box.clone());
        self
    }

    /// As [`RewardFunction::within_support`], with the box of the outcomes some answered
    /// preference names (`learner.model_outcomes = "answered"`): the policies' own throws widen
    /// it only once a question is asked about them. No answered outcome: unchanged.
    pub fn within_answers(self) -> Self {
        self.within_answers_by(0.0)
    }

    /// As [`RewardFunction::within_answers`], the box widened on each side by `margin` times
    /// its width per dimension (`learner.model_outcome_margin`): the policies may move a little
    /// beyond the answered outcomes, where R̄ still follows the answers' trend, and their
    /// throws there are what the next questions ask about. `margin = 0` is `within_answers`.
    pub fn within_answers_by(mut self, margin: f64) -> Self {
        self.clamp_box = (!self.answered_box.is_empty()).then(|| widened(&self.answered_box, margin));
        self
    }

    /// The same R̄ less `kappa` posterior standard deviations of the trend's part of
    /// R̄(o) − R̄(ō), ō the mean of the answered outcomes (`learner.model_trend_penalty`):
    /// `R̄(o) − κ √((o − ō)ᵀ Σ_c (o − ō))`, with Σ_c the slopes' Laplace posterior covariance.
    /// A trend that few answers support (a wide Σ_c along it) then moves the policies only as
    /// far as its mean outweighs its doubt; with many answers Σ_c shrinks and R̄ is what is
    /// left. Applied after the box (an outcome is penalised at the point it is scored at).
    /// Without a linear term, an answered outcome or with κ = 0: unchanged.
    pub fn with_trend_penalty(mut self, kappa: f64) -> Self {
        self.trend_penalty = kappa;
        self
    }

    pub fn eval(&self, o: &[f64]) -> f64 {
        if let Some(bounds) = &self.clamp_box {
            let mut clamped = [0.0; MAX_OUTCOME_DIM];
            let d = o.len().min(MAX_OUTCOME_DIM);
            for (j, (slot, x)) in clamped[..d].iter_mut().zip(o).enumerate() {
                *slot = bounds.get(j).map_or(*x, |&(lo, hi)| x.clamp(lo, hi));
            }
            return self.eval_unbounded(&clamped[..d]) - self.trend_doubt(&clamped[..d]);
        }
        self.eval_unbounded(o) - self.trend_doubt(o)
    }

    /// κ √((o − ō)ᵀ Σ_c (o − ō)), 0 when the penalty is off or has nothing to act on.
    fn trend_doubt(&self, o: &[f64]) -> f64 {
        let d = self.answered_centre.len();
        if self.trend_penalty == 0.0 || d == 0 || self.slope_cov.len() != d * d || o.len() < d {
            return 0.0;
        }
        let mut q = 0.0;
        for i in 0..d {
            for j in 0..d {
                q += (o[i] - self.answered_centre[i]) * self.slope_cov[i * d + j] * (o[j] - self.answered_centre[j]);
            }
        }
        self.trend_penalty * q.max(0.0).sqrt()
    }

    fn eval_unbounded(&self, o: &[f64]) -> f64 {
        let bump = self.eval_se(o);
        if self.slopes.is_empty() { bump } else { bump + self.slopes.iter().zip(o).map(|(c, x)| c * x).sum::<f64>() }
    }

    /// The SE part (with the offset).
    fn eval_se(&self, o: &[f64]) -> f64 {
        let mut acc = 0.0;
        match self.scaled.as_slice() {
            [x0, x1] => {
                let (a, b) = (o[0] * self.inv_lengthscales[0], o[1] * self.inv_lengthscales[1]);
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512dq") {
                    // SAFETY: the CPU has the features the function is compiled for.
                    return self.offset + unsafe { sum_2d_avx512(a, b, x0, x1, &self.weights) };
                }
                acc = sum_2d(a, b, x0, x1, &self.weights);
            }
            dims => {
                let z: Vec<f64> = o.iter().zip(&self.inv_lengthscales).map(|(x, l)| x * l).collect();
                for (i, w) in self.weights.iter().enumerate() {
                    let q: f64 = dims.iter().zip(&z).map(|(x, zj)| (zj - x[i]) * (zj - x[i])).sum();
                    acc += w * exp_nonpositive(-0.5 * q);
                }
            }
        }
        self.offset + acc
    }
}

/// Each interval [lo, hi] of `bounds` widened to [lo − m (hi − lo), hi + m (hi − lo)].
fn widened(bounds: &[(f64, f64)], margin: f64) -> Vec<(f64, f64)> {
    bounds.iter().map(|&(lo, hi)| (lo - margin * (hi - lo), hi + margin * (hi - lo))).collect()
}

/// Σ_i w_i exp(−½((a − u_i)² + (b − v_i)²)) in blocks of 64: the exponents of a block into
/// one array, their exponentials (a branch-free copy of [`exp_nonpositive`] written on whole
/// arrays, so each step vectorises), then eight partial sums; the result differs from a
/// sequential sum by round-off only.
#[inline(always)]
fn sum_2d(a: f64, b: f64, u: &[f64], v: &[f64], w: &[f64]) -> f64 {
    const B: usize = 64;
    let n = w.len().min(u.len()).min(v.len());
    let mut total = 0.0;
    let mut x = [0.0f64; B];
    let mut start = 0;
    while start < n {
        let m = (n - start).min(B);
        let (uu, vv, ww) = (&u[start..start + m], &v[start..start + m], &w[start..start + m]);
        for i in 0..m {
            x[i] = -0.5 * ((a - uu[i]) * (a - uu[i]) + (b - vv[i]) * (b - vv[i]));
        }
        exp_block(&mut x[..m]);
        // acc[i % 8] += e_i w_i, written on whole lanes so it vectorises.
        let mut acc = [0.0f64; 8];
        let (xe, we) = (x[..m].chunks_exact(8), ww.chunks_exact(8));
        let (xr, wr) = (xe.remainder(), we.remainder());
        for (ec, wc) in xe.zip(we) {
            for l in 0..8 {
                acc[l] += ec[l] * wc[l];
            }
        }
        for (l, (e, wi)) in xr.iter().zip(wr).enumerate() {
            acc[l] += e * wi;
        }
        total += acc.iter().sum::<f64>();
        start += m;
    }
    total
}

/// `x ← exp(x)` for x ≤ 0 element-wise ([`exp_nonpositive`], branch-free: the loop vectorises).
#[inline(always)]
fn exp_block(x: &mut [f64]) {
    for xi in x.iter_mut() {
        *xi = exp_nonpositive(*xi);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn sum_2d_avx512(a: f64, b: f64, u: &[f64], v: &[f64], w: &[f64]) -> f64 {
    sum_2d(a, b, u, v, w)
}

/// R̄'s parts as [`crate::tabulated`] reads them (2-D SE part only).
pub(crate) struct RewardParts<'a> {
    pub inv_lengthscales: &'a [f64],
    /// `scaled[d][i]` = o_i,d / ℓ_d.
    pub scaled: &'a [Vec<f64>],
    /// β_i σ_f².
    pub weights: &'a [f64],
    pub offset: f64,
    /// c_d of the linear term (empty: none).
    pub slopes: &'a [f64],
    /// Whether an outcome is scored at its nearest point of a box first, or less a trend
    /// penalty ([`RewardFunction::with_trend_penalty`]): the table then does not apply.
    pub bounded: bool,
}

impl RewardFunction {
    /// The parts [`crate::tabulated::TabulatedReward`] tabulates.
    pub(crate) fn parts(&self) -> RewardParts<'_> {
        RewardParts {
            inv_lengthscales: &self.inv_lengthscales,
            scaled: &self.scaled,
            weights: &self.weights,
            offset: self.offset,
            slopes: &self.slopes,
            bounded: self.clamp_box.is_some() || self.trend_penalty != 0.0,
        }
    }
}

/// How a predicted outcome is scored: R̄ of the preference model, or the task's true reward
/// (the true-reward reference).
#[derive(Debug, Clone)]
pub enum OutcomeScore {
    Preference(RewardFunction),
    TrueReward,
}

impl OutcomeScore {
    /// `None` for a surrogate of kind None.
    pub fn of(s: &Surrogate) -> Option<Self> {
        match s.kind() {
            SurrogateKind::PreferenceMean => RewardFunction::from_surrogate(s).map(OutcomeScore::Preference),
            SurrogateKind::TrueReward => Some(OutcomeScore::TrueReward),
            SurrogateKind::None => None,
        }
    }
}

/// R̄ (or R, for the true-reward reference) of the outcome the forward model of option k
/// predicts for ω at context s: o = (‖p_goal(s) − p̂_hit‖, v̂0) from ĉ = Bᵀφ(x(ω)). Refits a
/// local model at s on every call: a caller scoring many ω at one context takes
/// [`model_at`] once and [`ball_score_with`].
pub fn ball_score(surrogate: &Surrogate, score: &OutcomeScore, params: &BallParams, k: usize, omega: &[f64], s: f64, phi: &mut Vec<f64>) -> Option<f64> {
    let model = model_at(surrogate.forward.get(k)?, s, params)?;
    ball_score_with(&model, score, params, k, omega, s, phi)
}

/// [`ball_score`] with the model of option k at context s already fitted ([`model_at`]).
pub fn ball_score_with(model: &FittedModel, score: &OutcomeScore, params: &BallParams, k: usize, omega: &[f64], s: f64, phi: &mut Vec<f64>) -> Option<f64> {
    let o = ball_outcome_with(model, params, k, omega, s, phi)?;
    let r = match score {
        OutcomeScore::Preference(f) => f.eval(&o),
        OutcomeScore::TrueReward => true_reward(params, o),
    };
    r.is_finite().then_some(r)
}

/// The outcome o(ω, s) = (‖p_goal(s) − p̂_hit‖, v̂0) the fitted model of option k predicts for ω
/// at context s (what [`ball_score_with`] scores); `None` where the model has no prediction.
pub fn ball_outcome_with(model: &FittedModel, params: &BallParams, k: usize, omega: &[f64], s: f64, phi: &mut Vec<f64>) -> Option<[f64; 2]> {
    let x = ball_model_input(params, k as u32, omega)?;
    let mut c = [0.0; 3];
    model.predict(&x, phi, &mut c)?;
    let free = ContextFreeOutcome::new([c[0], c[1]], c[2].max(0.0)).ok()?;
    free.outcome_at(params, s).ok()
}

/// The score of an observed outcome o (R̄(o), or R(o) for the true-reward reference).
pub fn outcome_value(score: &OutcomeScore, params: &BallParams, o: [f64; 2]) -> f64 {
    match score {
        OutcomeScore::Preference(f) => f.eval(&o),
        OutcomeScore::TrueReward => true_reward(params, o),
    }
}

/// The model's local bias at context s: the Nadaraya–Watson mean (Gaussian weights of bandwidth
/// h in the context) of the residuals r_i = score(ω_i, s_i) − value(o_i) of an option's real
/// throws (s_i, measured ω_i, outcome o_i); 0 where the weights sum below 0.5 (no throw near
/// s). Subtracting it from the model's mean corrects the forward model where the option's own
/// throws showed it wrong (typically: extrapolated to contexts the arm throws to badly).
pub fn local_bias(residuals: &[(f64, f64)], s: f64, h: f64) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for &(si, r) in residuals {
        let t = (s - si) / h;
        let wgt = (-0.5 * t * t).exp();
        num += wgt * r;
        den += wgt;
    }
    if den >= 0.5 { num / den } else { 0.0 }
}

/// Whether option k can be scored: a reward model and a fitted forward model.
pub fn can_score(surrogate: &Surrogate, k: usize) -> bool {
    surrogate.kind() != SurrogateKind::None && surrogate.forward.get(k).is_some_and(|f| f.has_model())
}

/// Fills `s` with R̄ of the table (kind [`SurrogateKind::PreferenceMean`]) or the true-reward
/// kind, and the forward models. A table without weights (a model without preferences yet)
/// gives kind None: the learner then takes the paper's single step. With `ground`
/// (`gating.forward_model = "ballistic"`) every option's model is the ballistic one over those
/// hit points once there is one (one ground for all options; an option need not have thrown).
pub fn fill_surrogate(s: &mut Surrogate, table: &RewardTable, true_reward: bool, windows: &[ThrowWindow], ground: Option<&LandscapeSamples>) {
    s.kind = SurrogateKind::None as u32;
    if true_reward {
        s.kind = SurrogateKind::TrueReward as u32;
    } else if table.outcome_len > 0 && table.n_support > 0 {
        let (d, n) = (table.outcome_len as usize, table.n_support as usize);
        s.kind = SurrogateKind::PreferenceMean as u32;
        s.outcome_len = d as u32;
        s.n_support = n as u32;
        s.sigma_f = table.kernel_sigma_f;
        s.lengthscales = table.kernel_lengthscales;
        s.linear_slopes = table.linear_slopes;
        s.linear_slope_cov = table.linear_slope_cov;
        s.offset = 0.0;
        s.support[..n].copy_from_slice(&table.support[..n]);
        s.weights[..n].copy_from_slice(&table.weights[..n]);
    }
    for (slot, w) in s.forward.iter_mut().zip(windows) {
        *slot = w.fit();
        if let Some(g) = ground.filter(|g| !g.is_empty()) {
            g.write_into(slot);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// On an exactly quadratic map the fit recovers it (to round-off) and predicts it anywhere.
    #[test]
    fn the_fit_recovers_a_quadratic_map() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let truth = |x: &[f64; 4]| [1.0 + 2.0 * x[0] - x[2] * x[3] + 0.5 * x[1] * x[1], -0.3 * x[0] * x[2] + x[3], 4.0 + x[2] * x[2]];
        let mut w = ThrowWindow::new(60);
        for _ in 0..100 {
            let x: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * 4.0 - 2.0);
            w.push(0.0, x, truth(&x));
        }
        assert_eq!(w.len(), 60);
        let m = w.fit();
        assert_eq!(m.n_features, 15);
        let (mut phi, mut out) = (Vec::new(), [0.0; 3]);
        for _ in 0..20 {
            let x: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * 4.0 - 2.0);
            m.predict(&x, &mut phi, &mut out).unwrap();
            for (a, b) in out.iter().zip(truth(&x)) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            }
        }
    }

    /// With a ground, every option has the ballistic model — also one without enough throws
    /// for a quadratic fit — and it predicts the ballistic flight; without a ground, the
    /// quadratic fit decides.
    #[test]
    fn the_ground_gives_every_option_the_ballistic_model() {
        let params = BallParams::default();
        let mut d = Dataset::boxed_zeroed();
        let table = RewardTable::boxed_zeroed();
        let mut ground = LandscapeSamples::new();
        for i in 0..40 {
            let x = -6.0 + 0.6 * i as f64;
            ground.push([x, params.landscape.height(x)]);
        }
        let windows = [ThrowWindow::new(80), ThrowWindow::new(80)];
        fill_surrogate(&mut d.surrogate, &table, true, &windows, None);
        assert!(!can_score(&d.surrogate, 0), "no throws, no ground: no model");
        fill_surrogate(&mut d.surrogate, &table, true, &windows, Some(&ground));
        assert!(can_score(&d.surrogate, 0) && can_score(&d.surrogate, 1));
        let m = model_at(&d.surrogate.forward[1], 5.0, &params).expect("a ballistic model");
        let b = BallisticModel::new(params.gravity, ground.points().collect()).unwrap();
        let (x, mut phi, mut out) = ([16.5, 2.0, -5.0, 3.0], Vec::new(), [0.0; 3]);
        m.predict(&x, &mut phi, &mut out).unwrap();
        assert_eq!(out, b.predict(&x).unwrap());
    }

    /// The fast R̄ equals the definition ([`Surrogate::preference_mean`]).
    #[test]
    fn the_fast_reward_function_equals_the_definition() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut d = Dataset::boxed_zeroed();
        let s = &mut d.surrogate;
        (s.kind, s.outcome_len, s.n_support, s.sigma_f, s.offset) = (SurrogateKind::PreferenceMean as u32, 2, 300, 1.7, -0.4);
        s.lengthscales[..2].copy_from_slice(&[0.8, 2.5]);
        for i in 0..300 {
            s.support[i][..2].copy_from_slice(&[rng.random::<f64>() * 6.0, 4.0 + rng.random::<f64>() * 6.0]);
            s.weights[i] = rng.random::<f64>() - 0.5;
        }
        let f = RewardFunction::from_surrogate(s).unwrap();
        for _ in 0..100 {
            let o = [rng.random::<f64>() * 8.0 - 1.0, rng.random::<f64>() * 12.0];
            let (a, b) = (f.eval(&o), s.preference_mean(&o));
            assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
        // With the linear term's slopes: both add Σ_d c_d o_d.
        s.linear_slopes[..2].copy_from_slice(&[-0.7, 0.05]);
        let g = RewardFunction::from_surrogate(s).unwrap();
        for _ in 0..100 {
            let o = [rng.random::<f64>() * 8.0 - 1.0, rng.random::<f64>() * 12.0];
            let (a, b, se) = (g.eval(&o), s.preference_mean(&o), f.eval(&o));
            assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
            assert!((a - se - (-0.7 * o[0] + 0.05 * o[1])).abs() < 1e-12 * (1.0 + a.abs()));
        }
    }

    /// The blocked sum equals, bit for bit, its definition with eight partial sums per block of
    /// 64 (acc[i % 8] += e_i w_i, then the lanes in order), for lengths with remainders.
    /// `within_support`: inside the box of the support's outcomes R̄ is the same bit for bit;
    /// outside it is R̄ at the nearest point of the box, so a positive trend stops at the box.
    #[test]
    fn within_the_support_r_bar_is_unchanged_and_constant_beyond_it() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
        let mut d = Dataset::boxed_zeroed();
        let s = &mut d.surrogate;
        (s.kind, s.outcome_len, s.n_support, s.sigma_f, s.offset) = (SurrogateKind::PreferenceMean as u32, 2, 50, 1.1, 0.2);
        s.lengthscales[..2].copy_from_slice(&[0.5, 1.5]);
        for i in 0..50 {
            s.support[i][..2].copy_from_slice(&[0.1 + rng.random::<f64>() * 0.9, 6.0 + rng.random::<f64>() * 3.0]);
            s.weights[i] = rng.random::<f64>() - 0.5;
        }
        s.linear_slopes[..2].copy_from_slice(&[-0.7, 0.3]);
        let (lo0, hi0) = (0..50).map(|i| s.support[i][0]).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
        let (lo1, hi1) = (0..50).map(|i| s.support[i][1]).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
        let plain = RewardFunction::from_surrogate(s).unwrap();
        let bounded = plain.clone().within_support();
        for _ in 0..200 {
            let o = [lo0 + rng.random::<f64>() * (hi0 - lo0), lo1 + rng.random::<f64>() * (hi1 - lo1)];
            assert_eq!(bounded.eval(&o).to_bits(), plain.eval(&o).to_bits(), "inside the box at {o:?}");
            let far = [o[0] + 3.0, o[1] + 10.0 + rng.random::<f64>() * 20.0];
            assert_eq!(bounded.eval(&far).to_bits(), plain.eval(&[hi0, hi1]).to_bits(), "beyond the box at {far:?}");
            let below = [o[0], lo1 - 1.0 - rng.random::<f64>()];
            assert_eq!(bounded.eval(&below).to_bits(), plain.eval(&[o[0], lo1]).to_bits());
        }
        // Unbounded, the trend in o_1 keeps rising past the seen release speeds; bounded it stops.
        // (Nine length-scales and more from every support point the SE part is below 1e-15.)
        let rise = plain.eval(&[0.5, hi1 + 15.0]) - plain.eval(&[0.5, hi1 + 14.0]);
        assert!((rise - 0.3).abs() < 1e-9, "{rise}");
        assert_eq!(bounded.eval(&[0.5, hi1 + 15.0]), bounded.eval(&[0.5, hi1]));
    }

    /// `d`'s surrogate as a 2-D preference mean (σ_f = 1, ℓ = (0.5, 1), slopes (−0.7, 0.3)) on
    /// the given support outcomes and weights β_i.
    fn answered_surrogate<'a>(d: &'a mut Dataset, support: &[([f64; 2], f64)]) -> &'a mut Surrogate {
        let s = &mut d.surrogate;
        (s.kind, s.outcome_len, s.n_support, s.sigma_f, s.offset) = (SurrogateKind::PreferenceMean as u32, 2, support.len() as u32, 1.0, 0.0);
        s.lengthscales[..2].copy_from_slice(&[0.5, 1.0]);
        for (i, (o, w)) in support.iter().enumerate() {
            s.support[i][..2].copy_from_slice(o);
            s.weights[i] = *w;
        }
        s.linear_slopes[..2].copy_from_slice(&[-0.7, 0.3]);
        s
    }

    /// `within_answers`: the box is that of the outcomes with a weight ≠ 0 (those some answer
    /// names); an outcome only seen (weight 0) does not widen it.
    #[test]
    fn within_the_answers_the_box_ignores_outcomes_no_answer_names() {
        let mut d = Dataset::boxed_zeroed();
        // Two answered outcomes (v0 6 and 8), two seen only (v0 20 and 3: a runaway's throws).
        let s = answered_surrogate(&mut d, &[([0.2, 6.0], 0.4), ([0.3, 8.0], -0.4), ([0.5, 20.0], 0.0), ([0.1, 3.0], 0.0)]);
        let plain = RewardFunction::from_surrogate(s).unwrap();
        let answered = plain.clone().within_answers();
        let seen = plain.clone().within_support();
        assert_eq!(answered.eval(&[0.25, 7.0]).to_bits(), plain.eval(&[0.25, 7.0]).to_bits());
        assert_eq!(answered.eval(&[0.25, 15.0]).to_bits(), plain.eval(&[0.25, 8.0]).to_bits());
        assert_eq!(answered.eval(&[0.4, 15.0]).to_bits(), plain.eval(&[0.3, 8.0]).to_bits());
        assert_eq!(seen.eval(&[0.25, 15.0]).to_bits(), plain.eval(&[0.25, 15.0]).to_bits());
        // Widened by a quarter of its width: Δp [0.2, 0.3] → [0.175, 0.325], v0 [6, 8] → [5.5, 8.5].
        let margin = plain.clone().within_answers_by(0.25);
        assert_eq!(margin.eval(&[0.25, 8.4]).to_bits(), plain.eval(&[0.25, 8.4]).to_bits());
        assert_eq!(margin.eval(&[0.25, 15.0]).to_bits(), plain.eval(&[0.25, 8.5]).to_bits());
        assert_eq!(margin.eval(&[0.0, 2.0]).to_bits(), plain.eval(&[0.175, 5.5]).to_bits());
        assert_eq!(plain.clone().within_answers_by(0.0).eval(&[0.4, 15.0]).to_bits(), answered.eval(&[0.4, 15.0]).to_bits());
        // No answered outcome: unchanged.
        s.weights[..4].fill(0.0);
        let none = RewardFunction::from_surrogate(s).unwrap();
        assert_eq!(none.clone().within_answers().eval(&[0.25, 15.0]).to_bits(), none.eval(&[0.25, 15.0]).to_bits());
    }

    /// `with_trend_penalty`: R̄ less κ √((o − ō)ᵀ Σ_c (o − ō)) with ō the answered outcomes'
    /// mean and Σ_c from the surrogate's row-stride layout; zero at ō, off with κ = 0, applied
    /// at the boxed point.
    #[test]
    fn the_trend_penalty_is_kappa_posterior_stds_from_the_answered_centre() {
        let mut d = Dataset::boxed_zeroed();
        let s = answered_surrogate(&mut d, &[([0.2, 6.0], 0.4), ([0.4, 8.0], -0.4), ([0.5, 20.0], 0.0)]);
        // Σ_c = [[0.04, 0.01], [0.01, 0.09]] at row stride MAX_OUTCOME_DIM.
        (s.linear_slope_cov[0], s.linear_slope_cov[1], s.linear_slope_cov[MAX_OUTCOME_DIM], s.linear_slope_cov[MAX_OUTCOME_DIM + 1]) = (0.04, 0.01, 0.01, 0.09);
        let plain = RewardFunction::from_surrogate(s).unwrap();
        let kappa = 2.0;
        let doubt = |o: [f64; 2]| {
            let (a, b) = (o[0] - 0.3, o[1] - 7.0);
            kappa * (0.04 * a * a + 0.02 * a * b + 0.09 * b * b).sqrt()
        };
        let penalised = plain.clone().with_trend_penalty(kappa);
        for o in [[0.3, 7.0], [0.0, 5.0], [1.0, 9.5]] {
            let want = plain.eval(&o) - doubt(o);
            assert!((penalised.eval(&o) - want).abs() < 1e-12, "{o:?}: {} vs {want}", penalised.eval(&o));
        }
        assert_eq!(penalised.eval(&[0.3, 7.0]).to_bits(), plain.eval(&[0.3, 7.0]).to_bits());
        assert_eq!(plain.clone().with_trend_penalty(0.0).eval(&[1.0, 9.5]).to_bits(), plain.eval(&[1.0, 9.5]).to_bits());
        // The interpolation table does not apply to a penalised R̄ (the learner scores it exactly).
        assert!(crate::tabulated::TabulatedReward::new(&penalised).is_none());
        assert!(crate::tabulated::TabulatedReward::new(&plain).is_some());
        // Boxed: scored (and penalised) at the nearest point of the answered box.
        let boxed = plain.clone().within_answers().with_trend_penalty(kappa);
        let want = plain.eval(&[0.4, 8.0]) - doubt([0.4, 8.0]);
        assert!((boxed.eval(&[0.9, 15.0]) - want).abs() < 1e-12);
    }

    #[test]
    fn the_blocked_kernel_sum_is_its_lane_definition_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        for n in [1usize, 7, 8, 63, 64, 65, 130, 551] {
            let u: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * 6.0).collect();
            let v: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * 6.0).collect();
            let w: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
            let (a, b) = (rng.random::<f64>() * 6.0, rng.random::<f64>() * 6.0);
            let mut expect = 0.0;
            for start in (0..n).step_by(64) {
                let mut acc = [0.0f64; 8];
                for i in start..n.min(start + 64) {
                    let e = exp_nonpositive(-0.5 * ((a - u[i]) * (a - u[i]) + (b - v[i]) * (b - v[i])));
                    acc[(i - start) % 8] += e * w[i];
                }
                expect += acc.iter().sum::<f64>();
            }
            assert_eq!(sum_2d(a, b, &u, &v, &w).to_bits(), expect.to_bits(), "n = {n}");
        }
    }

    /// A local model with a bandwidth far wider than the contexts weighs every throw alike:
    /// it is the global fit (to round-off).
    #[test]
    fn a_very_wide_local_model_is_the_global_fit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut w = ThrowWindow::local(100, 1e6);
        for _ in 0..100 {
            let x: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * 2.0 - 1.0);
            let c = [x[0].sin() + x[1] * x[3], x[2].exp(), 3.0 + x[0] * x[1]];
            w.push(2.0 + 8.0 * rng.random::<f64>(), x, c);
        }
        let fm = w.fit();
        assert_eq!(fm.n_throws, 100);
        let (local, global) = (model_at(&fm, 4.0, &BallParams::default()).unwrap(), model_at(&ThrowWindow::new(100).fit(), 4.0, &BallParams::default()));
        assert!(global.is_none(), "an empty window has no model");
        for (a, b) in local.coefficients.iter().flatten().zip(fm.coefficients.iter().flatten()) {
            assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    /// Where the map from the input to the outcome changes with the context (two quadratic maps,
    /// one for s < 6 and one for s ≥ 6), the local model at a context recovers that context's map
    /// far better than the one global quadratic; far from every throw it widens its bandwidth and
    /// still gives a model.
    #[test]
    fn a_local_model_follows_a_map_that_changes_with_the_context() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let a = |x: &[f64; 4]| [1.0 + x[0] * x[0] - 2.0 * x[2], x[1] * x[3], 5.0 + x[3]];
        let b = |x: &[f64; 4]| [-3.0 + 2.0 * x[1] + x[2] * x[2], -x[0], 7.0 - x[0] * x[2]];
        let mut window = ThrowWindow::local(200, 0.5);
        for _ in 0..200 {
            let s = 2.0 + 8.0 * rng.random::<f64>();
            let x: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * 2.0 - 1.0);
            window.push(s, x, if s < 6.0 { a(&x) } else { b(&x) });
        }
        let fm = window.fit();
        let global = model_at(&ForwardModel { local_bandwidth: 0.0, ..fm }, 3.0, &BallParams::default()).unwrap();
        let (mut phi, mut out) = (Vec::new(), [0.0; 3]);
        let mut err = |m: &FittedModel, truth: &dyn Fn(&[f64; 4]) -> [f64; 3], rng: &mut rand_chacha::ChaCha8Rng| {
            let mut e = 0.0;
            for _ in 0..50 {
                let x: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * 2.0 - 1.0);
                m.predict(&x, &mut phi, &mut out).unwrap();
                e += out.iter().zip(truth(&x)).map(|(p, t)| (p - t).abs()).sum::<f64>();
            }
            e / 50.0
        };
        let (at3, at9) = (model_at(&fm, 3.0, &BallParams::default()).unwrap(), model_at(&fm, 9.0, &BallParams::default()).unwrap());
        let (e_local3, e_local9, e_global) = (err(&at3, &a, &mut rng), err(&at9, &b, &mut rng), err(&global, &a, &mut rng));
        assert!(e_local3 < 0.02 && e_local9 < 0.02, "local errors {e_local3} / {e_local9}");
        assert!(e_global > 1.0, "the global fit should not represent both maps: error {e_global}");
        assert!(model_at(&fm, 30.0, &BallParams::default()).is_some(), "far from the throws: a model all the same");
    }

    /// The kernel count is the number of throws at s, and falls off with the distance.
    #[test]
    fn the_kernel_count_counts_the_throws_near_a_context() {
        let mut w = ThrowWindow::new(10);
        for s in [3.0, 3.0, 3.0, 8.0] {
            w.push(s, [0.0; 4], [0.0; 3]);
        }
        assert!((w.count_near(3.0, 0.5) - 3.0).abs() < 1e-12);
        assert!((w.count_near(8.0, 0.5) - 1.0).abs() < 1e-9);
        assert!(w.count_near(5.5, 0.5) < 1e-4);
    }

    #[test]
    fn too_few_throws_give_no_model() {
        let mut w = ThrowWindow::new(80);
        for i in 0..14 {
            w.push(0.0, [i as f64, 0.0, 1.0, 2.0], [0.0; 3]);
        }
        assert_eq!(w.fit().n_features, 0);
    }

    /// The local bias is the kernel-weighted mean residual near s and 0 far from every throw.
    #[test]
    fn local_bias_is_the_weighted_mean_residual_near_the_throws() {
        let r = [(3.0, 1.0), (3.2, 1.0), (7.0, -2.0)];
        assert!((local_bias(&r, 3.1, 0.5) - 1.0).abs() < 1e-3);
        assert!((local_bias(&r, 7.0, 0.5) + 2.0).abs() < 1e-6);
        assert_eq!(local_bias(&r, 5.2, 0.2), 0.0);
        let mid = local_bias(&r, 5.0, 1.0);
        assert!(mid > -2.0 && mid < 1.0);
    }

    /// The model input is the release state of the task's own kinematics.
    #[test]
    fn the_input_is_the_release_state() {
        let p = BallParams::default();
        let w = [2.36, 0.1, -0.2, -2.0, -1.0, -0.5];
        let (pos, vel) = release_state(&p, BallOption::Left, &w);
        assert_eq!(ball_model_input(&p, 0, &w), Some([pos[0], pos[1], vel[0], vel[1]]));
        assert_eq!(ball_model_input(&p, 7, &w), None);
    }
}
