//! Hyper-parameters by maximising the Laplace-approximated evidence (type-II ML).
//!
//! `ln q(D|θ) = Σ_k ln Φ(z_k) − ½ r̂ᵀ K⁻¹ r̂ − ½ ln |I + K Γ|`
//! `          = Σ_k ln Φ(z_k) − ½ αᵀ ĝ − ½ ln |B|` (comparison space; `r̂ = K Aᵀ α`,
//! `r̂ᵀK⁻¹r̂ = αᵀ A K Aᵀ α = αᵀ ĝ`, and `|I + KAᵀΛA| = |I + Λ^½ A K Aᵀ Λ^½| = |B|`).
//!
//! **Gradient** (analytic, GPML Alg. 5.1 applied in `g`-space with prior covariance `C = AKAᵀ`
//! and diagonal `W = Λ`; checked against finite differences in the tests).  With
//! `R = Λ^½ B⁻¹ Λ^½`, `Σ_g = diag((C⁻¹ + Λ)⁻¹) = (1 − diag B⁻¹)/λ`, and for each kernel
//! hyper-parameter `θ_j` (`Ċ = A (∂K/∂θ_j) Aᵀ`):
//!
//! * explicit part `s₁ = ½ αᵀ Ċ α − ½ tr(R Ċ)`,
//! * implicit part through `ĝ(θ)`: `s₂ = ∂ ln q/∂ĝ = −½ ∂ ln|B|/∂ĝ = ½ Σ_g ∘ ∂³ ln p/∂g³`
//!   (since `∂λ_k/∂g_k = −∂³ ln p/∂g_k³`), `b = Ċ ∇ln p`,
//!   `s₃ = b − C R b`,
//! * `∂ ln q/∂θ_j = s₁ + s₂ᵀ s₃`.
//!
//! The traces and products with `Ċ` are done in outcome space (`tr(R Ċ) = Σ (AᵀRA) ∘ ∂K`), so
//! each hyper-parameter costs `O(N² + M²)` after one `O(M³)` inverse of `B`.
//!
//! **Identifiability.** Replacing `(R_o, σ_f, σ_h)` by `(c R_o, c σ_f, c σ_h)` leaves every
//! preference probability and the (Laplace) evidence unchanged, so only `ρ = σ_f/σ_h` is
//! identifiable; `∂ ln q/∂ ln σ_h = −∂ ln q/∂ ln σ_f`.  By default ([`ScaleMode::FitSigmaF`]) σ_h
//! is held at its given value — `σ_h = 1` matches the paper's synthetic oracle, which adds
//! `N(0, 1)` noise to each utility — and σ_f is fitted with `ρ` bounded (default
//! `[10⁻², 10²]`: perfectly separable preferences would otherwise drive `ρ → ∞`).
//!
//! **Hyper-prior (MAP-II, opt-in).** With [`HyperOptions::lengthscale_prior`] a Gamma prior on
//! every length-scale, `p(ℓ) ∝ ℓ^{a−1} e^{−bℓ}` (a density in `ℓ`, as BoTorch's PairwiseGP adds
//! it to its objective), the search maximises `ln q(D|θ) + Σ_d ln p(ℓ_d)` instead; in the
//! search's variables `u_d = ln ℓ_d` the added gradient is `∂ ln p(ℓ_d)/∂ ln ℓ_d = (a − 1) − b ℓ_d`
//! ([`PreferenceGp::log_evidence_with_prior_and_gradient`], checked against finite differences
//! in the tests).

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::RngExt;

use prefhrl_gp::{LbfgsOptions, minimize};

use crate::kernel::{PrefKernel, comparison_gram, gram};
use crate::laplace::{Laplace, NewtonOptions, newton};
use crate::linalg::{Scratch, inverse_b, symv};
use faer::MatMut;
use crate::model::{FitReport, PreferenceGp, PreferenceHyper};
use crate::PrefGpError;

/// Which of the two jointly-identifiable scale parameters is fitted (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ScaleMode {
    /// Hold σ_h, fit σ_f (default).
    #[default]
    FitSigmaF,
    /// Hold σ_f, fit σ_h.
    FitSigmaH,
    /// Hold both; fit only the length-scales.
    Fixed,
}

/// A Gamma prior `p(ℓ) = bᵃ ℓ^{a−1} e^{−bℓ} / Γ(a)` (shape `a`, rate `b`) on a positive
/// hyper-parameter, as a density in `ℓ` itself (no Jacobian of the search's `ln ℓ`: the
/// objective BoTorch/GPyTorch maximise). Mode `(a − 1)/b` for `a ≥ 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GammaPrior {
    /// Shape `a > 0`.
    pub concentration: f64,
    /// Rate `b > 0`.
    pub rate: f64,
}

impl GammaPrior {
    /// BoTorch PairwiseGP's default length-scale prior, `Gamma(2.4, 2.7)` (mode 0.52).
    pub const BOTORCH_LENGTHSCALE: Self = Self { concentration: 2.4, rate: 2.7 };

    /// `ln p(ℓ) − (a ln b − ln Γ(a))`, i.e. `(a − 1) ln ℓ − b ℓ`: the log density without its
    /// constant (which moves no optimum), and `∂/∂ ln ℓ` of it, `(a − 1) − b ℓ`.
    pub fn log_density_ln_gradient(&self, l: f64) -> (f64, f64) {
        let a1 = self.concentration - 1.0;
        (a1 * l.ln() - self.rate * l, a1 - self.rate * l)
    }

    fn is_valid(&self) -> bool {
        self.concentration > 0.0 && self.rate > 0.0 && self.concentration.is_finite() && self.rate.is_finite()
    }
}

/// Options of [`PreferenceGp::fit_hyperparameters`].
#[derive(Clone, Debug, PartialEq)]
pub struct HyperOptions {
    /// Which scale parameter is fitted.
    pub scale: ScaleMode,
    /// Extra random starts after the one from the current hyper-parameters.
    pub restarts: usize,
    /// Seed of the restart generator (the fit is deterministic).
    pub seed: u64,
    /// L-BFGS iterations per start.
    pub max_iterations: usize,
    /// Absolute bounds `(lo, hi)` per length-scale; `None` → `[10⁻², 10²] × span_d`, the
    /// range of the outcomes in dimension `d`.
    pub lengthscale_bounds: Option<Vec<(f64, f64)>>,
    /// Bounds on `ρ = σ_f/σ_h`.
    pub ratio_bounds: (f64, f64),
    /// With a linear term: one prior scale for every dimension's slope, `w_d = w / span_d`
    /// (one fitted `w`), instead of one `w_d` per dimension. Per-dimension scales are
    /// relevance determination: a dimension whose effect on the answers is weak (release speed
    /// beside miss distance) can be pruned to `w_d → 0`, after which no answer moves its slope.
    pub tie_linear: bool,
    /// With a linear term: the lower bound of each slope's prior std, as a multiple of the held
    /// scale over the outcome span (`w_d ≥ floor · σ_h / span_d`; the upper bound is `10²`
    /// times it). Default `10⁻³`: a slope can be switched off; a higher floor keeps every
    /// dimension's trend learnable.
    pub linear_floor: f64,
    /// With a linear term: the upper bound of each slope's prior std, in the same units as
    /// `linear_floor` (`w_d ≤ ceiling · σ_h / span_d`). Default `10²`. When the answers
    /// separate the outcomes along a dimension (the closer throw always wins), the evidence
    /// grows with `w_d` until the bound, and the Laplace posterior, flat along the saturated
    /// probit terms, keeps the slope's prior std: every later pair that differs in `o_d` then
    /// looks informative. A lower ceiling keeps that uncertainty at the scale of the data.
    pub linear_ceiling: f64,
    /// The L-BFGS stopping rule: projected gradient `‖·‖_∞ ≤ pgtol` (in `ln θ`), or relative
    /// evidence change `≤ ftol` per iteration. Default `(1e-5, 1e-9)`.
    pub stopping: (f64, f64),
    /// Newton's gradient tolerance `‖∇_r ln p(r|D)‖₂` for the MAP fits inside the search;
    /// `None` (default) uses the model's [`NewtonOptions`]. The final MAP at the selected `θ`
    /// always uses the model's. See [`HyperOptions::fast`].
    pub search_newton_tolerance: Option<f64>,
    /// Cheaper evidence evaluations inside the search, at different rounding (default
    /// `false`: the outcome model's results stay bit-identical):
    /// * each MAP fit starts from the first-order prediction of the MAP at the new `θ`
    ///   (implicit differentiation of the MAP condition, with the evidence gradient's own
    ///   products; `EvidenceEvaluator::predicted_start`) instead of the previous MAP;
    /// * the Gram matrix by `SeArd::gram_into` (vectorised exponential, ~2 ulp) instead of
    ///   `SeArd::eval` per entry;
    /// * the gradient's explicit terms by one pass over the lower triangle of `K` (both
    ///   matrices are symmetric) with vectorisable inner loops (`explicit_terms_symmetric`);
    /// * Newton takes full steps where its line search cannot resolve the gain
    ///   ([`NewtonOptions::full_steps_at_rounding`]);
    /// * the final MAP (the model's own fit, its own Newton options) starts from the search's
    ///   MAP at the selected `θ` instead of the model's previous MAP.
    pub fast_evaluations: bool,
    /// A prior on every length-scale: the search maximises `ln q(D|θ) + Σ_d ln p(ℓ_d)` (MAP-II,
    /// see the module docs) instead of the evidence alone. Default `None` (ML-II).
    pub lengthscale_prior: Option<GammaPrior>,
}

impl HyperOptions {
    /// Opt-in cheaper search (the default stays what the outcome model has always used):
    /// L-BFGS stops at a relative evidence change of `1e-6` per iteration (`≈ 10⁻⁴` nats at
    /// `|ln q| ≈ 100`, far below the Laplace approximation's own error) or a projected gradient
    /// of `1e-3`, and the MAP fits inside the search stop at `‖∇‖ ≤ 1e-8`: with Newton's
    /// quadratic convergence the remaining error of `r̂` moves `ln q` and its gradient by
    /// `O(‖∇‖²)`, and iterations that the default's `1e-10` spends at the rounding floor
    /// (three stalled steps before it gives up) are saved; each MAP fit starts from the
    /// first-order prediction of the MAP, with a vectorised Gram matrix and gradient pass
    /// ([`HyperOptions::fast_evaluations`]). Same starts and
    /// bounds.
    pub fn fast() -> Self {
        Self { stopping: (1e-3, 1e-6), search_newton_tolerance: Some(1e-8), fast_evaluations: true, ..Self::default() }
    }

    /// [`HyperOptions::fast`] with BoTorch PairwiseGP's length-scale prior
    /// ([`GammaPrior::BOTORCH_LENGTHSCALE`]): MAP-II on the objective `fit_gpytorch_mll`
    /// maximises (its output-scale prior, a box over `σ_f² ∈ [10⁻², 10²]`, is flat there and
    /// not modelled; our `ρ` bounds stay).
    pub fn fast_botorch_prior() -> Self {
        Self { lengthscale_prior: Some(GammaPrior::BOTORCH_LENGTHSCALE), ..Self::fast() }
    }
}

impl Default for HyperOptions {
    fn default() -> Self {
        Self {
            scale: ScaleMode::FitSigmaF,
            restarts: 1,
            seed: 0x5eed,
            max_iterations: 40,
            lengthscale_bounds: None,
            ratio_bounds: (1e-2, 1e2),
            tie_linear: false,
            linear_floor: 1e-3,
            linear_ceiling: 1e2,
            stopping: (1e-5, 1e-9),
            search_newton_tolerance: None,
            fast_evaluations: false,
            lengthscale_prior: None,
        }
    }
}

/// Result of [`PreferenceGp::fit_hyperparameters`].
#[derive(Clone, Debug, PartialEq)]
pub struct HyperReport {
    /// The selected hyper-parameters (now set on the model).
    pub hyper: PreferenceHyper,
    /// Laplace `ln q(D|θ)` at `hyper`.
    pub log_evidence: f64,
    /// `Σ_d ln p(ℓ_d)` at `hyper` without the prior's constant
    /// ([`GammaPrior::log_density_ln_gradient`]); 0 without [`HyperOptions::lengthscale_prior`].
    pub log_prior: f64,
    /// Evidence evaluations (each one MAP fit + gradient) over all starts.
    pub evaluations: usize,
    /// Number of starts run.
    pub starts: usize,
    /// Newton steps of the MAP fits over all evaluations (each step one `M × M` factorisation;
    /// every fit factors once more to test convergence).
    pub newton_iterations: usize,
    /// The final MAP fit at `hyper`.
    pub fit: FitReport,
}

/// Evaluates `ln q(D|θ)` and its gradient with reusable buffers and a warm-started MAP.
pub(crate) struct EvidenceEvaluator<'a> {
    x: &'a [f64],
    dim: usize,
    pairs: &'a [(usize, usize)],
    newton_options: NewtonOptions,
    kmat: Vec<f64>,
    /// The SE part of `kmat` (filled only with a linear term; else `kmat` is it).
    kse: Vec<f64>,
    c: Vec<f64>,
    binv: Vec<f64>,
    gmat: Vec<f64>,
    scratch: Scratch,
    pub(crate) warm: Vec<f64>,
    /// [`HyperOptions::fast_evaluations`].
    fast: bool,
    /// `R Ċ_p β` for `p = (ln σ_f, ln ℓ_1, …, ln ℓ_D[, ln w_1, …])`, row `p` of a row-major array.
    tangent: Vec<f64>,
    /// `(σ_h, ln σ_f, ln ℓ_1, …[, ln w_1, …])` at which `tangent` and `warm` were computed.
    tangent_at: Option<Vec<f64>>,
    /// Newton steps taken so far.
    newton_iterations: usize,
    /// With `fast`: the highest objective (evidence plus `prior`'s term) evaluated so far and
    /// its MAP's `α`.
    best_map: Option<(f64, Vec<f64>)>,
    /// [`HyperOptions::lengthscale_prior`], for ranking evaluations in `best_map` by the search's
    /// objective ([`EvidenceEvaluator::eval`] itself returns the evidence).
    prior: Option<GammaPrior>,
}

impl<'a> EvidenceEvaluator<'a> {
    pub(crate) fn new(gp: &'a PreferenceGp) -> Self {
        let m = gp.pairs.len();
        let mut warm = vec![0.0; m];
        let old = gp.state.lap.alpha.len().min(m);
        warm[..old].copy_from_slice(&gp.state.lap.alpha[..old]);
        Self {
            x: &gp.x,
            dim: gp.dim,
            pairs: &gp.pairs,
            newton_options: gp.newton_options.clone(),
            kmat: Vec::new(),
            kse: Vec::new(),
            c: Vec::new(),
            binv: Vec::new(),
            gmat: Vec::new(),
            scratch: Scratch::default(),
            warm,
            fast: false,
            tangent: Vec::new(),
            tangent_at: None,
            newton_iterations: 0,
            best_map: None,
            prior: None,
        }
    }

    /// Restarts the warm start from `alpha` (no predictor until the next gradient).
    fn reset_warm(&mut self, alpha: &[f64]) {
        self.warm.copy_from_slice(alpha);
        self.tangent_at = None;
    }

    /// The warm start for the MAP at `hyper`. By default the previous MAP's `α`. With the
    /// predictor, its first-order continuation: differentiating the MAP condition
    /// `α = ∇_g ln p(D | Cα)` gives `(I + ΛC) dα = −Λ dC α`, and
    /// `(I + ΛC)⁻¹Λ = Λ^½ B⁻¹ Λ^½ = R`, so
    /// `α(θ + Δ) ≈ α − Σ_p Δ_p R Ċ_p α` — the vectors `R Ċ_p β` (`β = α` at the MAP) are the
    /// gradient's own `R b_p`, kept from the last evaluation. Only for a change of the kernel's
    /// parameters (σ_h held); `newton` still discards a start worse than `α = 0`.
    fn predicted_start(&self, hyper: &PreferenceHyper, out: &mut [f64]) {
        out.copy_from_slice(&self.warm);
        let Some(at) = self.tangent_at.as_deref().filter(|at| self.fast && at[0] == hyper.sigma_h) else {
            return;
        };
        let m = out.len();
        let now = std::iter::once(hyper.sigma_f).chain(hyper.lengthscales.iter().copied()).chain(hyper.linear.iter().copied());
        for (p, (theta, &was)) in now.zip(&at[1..]).enumerate() {
            let delta = theta.ln() - was;
            if delta != 0.0 {
                for (o, t) in out.iter_mut().zip(&self.tangent[p * m..(p + 1) * m]) {
                    *o -= delta * t;
                }
            }
        }
    }

    /// `ln q(D|θ)`; if `grad` is given (length `2 + D`, or `2 + 2D` with a linear term) it
    /// receives `∂/∂(ln σ_f, ln σ_h, ln ℓ_1, …, ln ℓ_D[, ln w_1, …, ln w_D])`.
    pub(crate) fn eval(&mut self, hyper: &PreferenceHyper, grad: Option<&mut [f64]>) -> Result<f64, PrefGpError> {
        let n = self.x.len() / self.dim;
        let m = self.pairs.len();
        let kern = PrefKernel::new(hyper)?;
        if kern.linear_sq.is_empty() && self.fast {
            self.kmat.resize(n * n, 0.0);
            kern.se.gram_into(self.x, MatMut::from_column_major_slice_mut(&mut self.kmat, n, n));
        } else if kern.linear_sq.is_empty() {
            gram(self.x, self.dim, &kern, &mut self.kmat);
        } else {
            let se_only = PrefKernel { se: kern.se.clone(), linear_sq: Vec::new() };
            gram(self.x, self.dim, &se_only, &mut self.kse);
            self.kmat.clear();
            self.kmat.extend_from_slice(&self.kse);
            let dim = self.dim;
            for j in 0..n {
                let xj = &self.x[j * dim..(j + 1) * dim];
                for i in 0..n {
                    self.kmat[j * n + i] += kern.linear(&self.x[i * dim..(i + 1) * dim], xj);
                }
            }
        }
        comparison_gram(&self.kmat, n, self.pairs, &mut self.c);
        let s = std::f64::consts::SQRT_2 * hyper.sigma_h;
        let lap = if self.fast && self.tangent_at.is_some() {
            let mut start = vec![0.0; m];
            self.predicted_start(hyper, &mut start);
            newton(&self.c, self.pairs, n, s, &start, &self.newton_options, &mut self.scratch)?
        } else {
            newton(&self.c, self.pairs, n, s, &self.warm, &self.newton_options, &mut self.scratch)?
        };
        self.newton_iterations += lap.iterations;
        let value = lap.log_evidence();
        if !value.is_finite() {
            return Err(PrefGpError::NonFinite("log evidence"));
        }
        self.warm.copy_from_slice(&lap.alpha);
        self.tangent_at = None;
        if self.fast {
            let objective = value + add_lengthscale_prior(self.prior.as_ref(), hyper, None);
            if self.best_map.as_ref().is_none_or(|(best, _)| objective > *best) {
                self.best_map = Some((objective, lap.alpha.clone()));
            }
        }
        if let Some(grad) = grad {
            self.gradient(&kern, &lap, n, m, grad);
            if self.fast {
                let at = std::iter::once(hyper.sigma_h)
                    .chain(std::iter::once(hyper.sigma_f.ln()))
                    .chain(hyper.lengthscales.iter().map(|l| l.ln()))
                    .chain(hyper.linear.iter().map(|w| w.ln()));
                self.tangent_at = Some(at.collect());
            }
            if grad.iter().any(|v| !v.is_finite()) {
                return Err(PrefGpError::NonFinite("evidence gradient"));
            }
        }
        Ok(value)
    }

    fn gradient(&mut self, kern: &PrefKernel, lap: &Laplace, n: usize, m: usize, grad: &mut [f64]) {
        let dim = self.dim;
        grad.iter_mut().for_each(|v| *v = 0.0);
        if m == 0 {
            return;
        }
        inverse_b(&lap.chol, m, &mut self.binv, &mut self.scratch);
        let sl = &lap.sqrt_lambda;
        // R = Λ^½ B⁻¹ Λ^½ (in place in binv, keeping diag(B⁻¹) first).
        let binv_diag: Vec<f64> = (0..m).map(|k| self.binv[k * m + k]).collect();
        for j in 0..m {
            for i in 0..m {
                self.binv[j * m + i] *= sl[i] * sl[j];
            }
        }
        let r = &self.binv;
        // s₂ = ∂ ln q/∂ĝ = −½ ∂ ln|B|/∂ĝ = +½ Σ_g ∘ ∂³ ln p  (∂λ_k/∂g_k = −∂³ ln p).
        // Σ_g,kk = (1 − (B⁻¹)_kk)/λ_k.  Where λ_k is tiny the division amplifies rounding in
        // (B⁻¹)_kk, but there ∂³ln p/∂g³ ≈ z·s·λ_k as well, so the error of s₂ stays at the
        // rounding level; the clamp to the prior variance C_kk keeps it bounded.
        let mut s2 = vec![0.0; m];
        for k in 0..m {
            let ckk = self.c[k * m + k].max(0.0);
            let var = if lap.lambda[k] > 0.0 { ((1.0 - binv_diag[k]) / lap.lambda[k]).clamp(0.0, ckk) } else { ckk };
            s2[k] = 0.5 * var * lap.d3[k];
        }
        // G = Aᵀ R A (N × N), a = Aᵀα, aβ = Aᵀβ.
        self.gmat.clear();
        self.gmat.resize(n * n, 0.0);
        let mut a = vec![0.0; n];
        let mut ab = vec![0.0; n];
        for (k, &(v, u)) in self.pairs.iter().enumerate() {
            a[v] += lap.alpha[k];
            a[u] -= lap.alpha[k];
            ab[v] += lap.beta[k];
            ab[u] -= lap.beta[k];
            let rk = &r[k * m..(k + 1) * m];
            let (gv, gu) = (v * n, u * n);
            for (j, &(vj, uj)) in self.pairs.iter().enumerate() {
                let x = rk[j];
                self.gmat[gv + vj] += x;
                self.gmat[gv + uj] -= x;
                self.gmat[gu + vj] -= x;
                self.gmat[gu + uj] += x;
            }
        }
        // Fused pass over K_SE: explicit terms s₁ and h_p = (∂K_p) aβ for p = (ln σ_f, ln ℓ_d).
        let nl = kern.linear_sq.len();
        let np = 1 + dim + nl;
        let inv_ell2 = kern.se.inv_lengthscales_sq();
        let mut s1 = vec![0.0; np];
        let mut h = vec![0.0; np * n];
        let mut e = vec![0.0; dim];
        let kse = if nl == 0 { &self.kmat } else { &self.kse };
        if self.fast {
            explicit_terms_symmetric(self.x, dim, kse, &self.gmat, &a, &ab, inv_ell2, &mut s1, &mut h);
        } else {
            for j in 0..n {
                let xj = &self.x[j * dim..(j + 1) * dim];
                let kcol = &kse[j * n..(j + 1) * n];
                let gcol = &self.gmat[j * n..(j + 1) * n];
                for i in 0..n {
                    let kij = kcol[i];
                    if kij == 0.0 {
                        continue;
                    }
                    let w = 0.5 * (a[i] * a[j] - gcol[i]);
                    let xi = &self.x[i * dim..(i + 1) * dim];
                    // p = 0: ∂K/∂ln σ_f = 2K.
                    s1[0] += w * 2.0 * kij;
                    h[i] += 2.0 * kij * ab[j];
                    for d in 0..dim {
                        let dx = xi[d] - xj[d];
                        e[d] = kij * dx * dx * inv_ell2[d];
                        s1[1 + d] += w * e[d];
                        h[(1 + d) * n + i] += e[d] * ab[j];
                    }
                }
            }
        }
        // The linear term's p = ln w_d: ∂K/∂ln w_d = 2 w_d² x_d x_dᵀ, so
        // s₁ = w_d² ((Σ_i a_i x_id)² − x_dᵀ G x_d) and h_p = 2 w_d² x_d (x_dᵀ aβ).
        let mut xcol = Vec::with_capacity(if nl > 0 { n } else { 0 });
        for d in 0..nl {
            let w2 = kern.linear_sq[d];
            let xd = |i: usize| self.x[i * dim + d];
            let ax: f64 = (0..n).map(|i| a[i] * xd(i)).sum();
            let abx: f64 = (0..n).map(|i| ab[i] * xd(i)).sum();
            xcol.clear();
            xcol.extend((0..n).map(xd));
            let xgx = quadratic_form(&self.gmat, &xcol);
            let p = 1 + dim + d;
            s1[p] = w2 * (ax * ax - xgx);
            for i in 0..n {
                h[p * n + i] = 2.0 * w2 * xd(i) * abx;
            }
        }
        // Implicit terms: b = A h_p, s₃ = b − C R b.
        let mut b = vec![0.0; m];
        let mut rb = vec![0.0; m];
        let mut crb = vec![0.0; m];
        for p in 0..np {
            let hp = &h[p * n..(p + 1) * n];
            for (k, &(v, u)) in self.pairs.iter().enumerate() {
                b[k] = hp[v] - hp[u];
            }
            symv(r, m, &b, &mut rb);
            if self.fast {
                self.tangent.resize(np * m, 0.0);
                self.tangent[p * m..(p + 1) * m].copy_from_slice(&rb);
            }
            symv(&self.c, m, &rb, &mut crb);
            let implicit: f64 = (0..m).map(|k| s2[k] * (b[k] - crb[k])).sum();
            let total = s1[p] + implicit;
            if p == 0 {
                grad[0] = total;
            } else {
                grad[1 + p] = total;
            }
        }
        // Scaling (σ_f, σ_h, w) together leaves the evidence unchanged (module docs), so
        // ∂/∂ln σ_h = −(∂/∂ln σ_f + Σ_d ∂/∂ln w_d).
        grad[1] = -(grad[0] + grad[2 + dim..2 + dim + nl].iter().sum::<f64>());
    }
}

/// `xᵀ G x` for the column-major `n × n` `G`, as `Σ_j x_j (Σ_i G_ij x_i)`: each column's
/// inner sum sequential over `i` from −0 (the order and start of `Iterator::sum`), the outer
/// sum sequential over `j`. Eight columns' inner sums run side by side (independent chains,
/// so the adds overlap instead of waiting on each other); every sum is the same sum in the
/// same order as the plain double loop's, bit for bit.
fn quadratic_form(g: &[f64], x: &[f64]) -> f64 {
    const C: usize = 8;
    let n = x.len();
    let mut total = 0.0;
    let mut j = 0;
    while j + C <= n {
        let cols: [&[f64]; C] = std::array::from_fn(|c| &g[(j + c) * n..(j + c + 1) * n]);
        let mut acc = [-0.0f64; C];
        for (i, &xi) in x.iter().enumerate() {
            for c in 0..C {
                acc[c] += cols[c][i] * xi;
            }
        }
        for c in 0..C {
            total += x[j + c] * acc[c];
        }
        j += C;
    }
    for jj in j..n {
        let col = &g[jj * n..(jj + 1) * n];
        total += x[jj] * col.iter().zip(x).map(|(gi, xi)| gi * xi).sum::<f64>();
    }
    total
}

/// `Σ_i a_i b_i` in eight interleaved partial sums (the loop vectorises).
fn dot8(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f64>() + tail
}

/// The gradient's explicit terms over the lower triangle only ([`HyperOptions::fast_evaluations`]):
/// with `W = ½(a aᵀ − G)` (`a = Aᵀα`, `G = AᵀRA`) and `∂K_0 = 2K`,
/// `∂K_d = K ∘ (x_{·d} − x_{·d}ᵀ)²/ℓ_d²` (derivatives in `ln σ_f`, `ln ℓ_d`):
/// `s₁[p] += Σ_ij W_ij (∂K_p)_ij` and `h_p += (∂K_p) aβ` (`aβ = Aᵀβ`). `W`, `K` and `∂K_p` are
/// symmetric, so an entry below the diagonal stands for two (`2 W_ij (∂K_p)_ij`, and
/// `h_p[i] += (∂K_p)_ij aβ_j`, `h_p[j] += (∂K_p)_ij aβ_i`); on the diagonal only `p = 0` is
/// non-zero. Column `j`'s rows `i > j` are contiguous in the column-major `K` and `G`, and
/// the sums over them run in eight lanes ([`dot8`]): the same terms as the full double loop,
/// summed in another order.
#[allow(clippy::too_many_arguments)]
fn explicit_terms_symmetric(
    x: &[f64],
    dim: usize,
    kmat: &[f64],
    gmat: &[f64],
    a: &[f64],
    ab: &[f64],
    inv_ell2: &[f64],
    s1: &mut [f64],
    h: &mut [f64],
) {
    let n = a.len();
    // x by dimension (contiguous over outcomes).
    let xcol: Vec<f64> = (0..dim).flat_map(|d| (0..n).map(move |i| x[i * dim + d])).collect();
    let mut w = vec![0.0; n];
    let mut e = vec![0.0; n];
    for j in 0..n {
        let kjj = kmat[j * n + j];
        s1[0] += 0.5 * (a[j] * a[j] - gmat[j * n + j]) * 2.0 * kjj;
        h[j] += 2.0 * kjj * ab[j];
        let lo = j + 1;
        let len = n - lo;
        if len == 0 {
            continue;
        }
        let kc = &kmat[j * n + lo..(j + 1) * n];
        let gc = &gmat[j * n + lo..(j + 1) * n];
        let (aj, abj) = (a[j], ab[j]);
        let (ai, abi) = (&a[lo..], &ab[lo..]);
        let w = &mut w[..len];
        for ((wi, &g), &av) in w.iter_mut().zip(gc).zip(ai) {
            *wi = 0.5 * (av * aj - g);
        }
        s1[0] += 4.0 * dot8(w, kc);
        h[j] += 2.0 * dot8(kc, abi);
        for (hi, &k) in h[lo..n].iter_mut().zip(kc) {
            *hi += 2.0 * k * abj;
        }
        for d in 0..dim {
            let xd = &xcol[d * n..(d + 1) * n];
            let (xj, xi) = (xd[j], &xd[lo..]);
            let e = &mut e[..len];
            for ((ev, &k), &xv) in e.iter_mut().zip(kc).zip(xi) {
                let dx = xv - xj;
                *ev = k * dx * dx * inv_ell2[d];
            }
            s1[1 + d] += 2.0 * dot8(w, e);
            let hd = &mut h[(1 + d) * n..(2 + d) * n];
            hd[j] += dot8(e, abi);
            for (hi, &ev) in hd[lo..].iter_mut().zip(e.iter()) {
                *hi += ev * abj;
            }
        }
    }
}

/// `Σ_d ln p(ℓ_d)` (without the constant) for `prior`, 0 for `None`; with `grad` (the layout of
/// [`EvidenceEvaluator::eval`]: `ln ℓ_d` at index `2 + d`) adds `∂/∂ ln ℓ_d` to it.
fn add_lengthscale_prior(prior: Option<&GammaPrior>, hyper: &PreferenceHyper, mut grad: Option<&mut [f64]>) -> f64 {
    let Some(prior) = prior else {
        return 0.0;
    };
    let mut total = 0.0;
    for (d, &l) in hyper.lengthscales.iter().enumerate() {
        let (v, g) = prior.log_density_ln_gradient(l);
        total += v;
        if let Some(grad) = grad.as_deref_mut() {
            grad[2 + d] += g;
        }
    }
    total
}

/// Per-dimension range of the outcomes that appear in preferences (1 if degenerate).
fn spans(gp: &PreferenceGp) -> Vec<f64> {
    let dim = gp.dim;
    let mut lo = vec![f64::INFINITY; dim];
    let mut hi = vec![f64::NEG_INFINITY; dim];
    for &(v, u) in &gp.pairs {
        for i in [v, u] {
            for d in 0..dim {
                let x = gp.x[i * dim + d];
                lo[d] = lo[d].min(x);
                hi[d] = hi[d].max(x);
            }
        }
    }
    (0..dim)
        .map(|d| {
            let s = hi[d] - lo[d];
            if s.is_finite() && s > 1e-300 { s } else { 1.0 }
        })
        .collect()
}

impl PreferenceGp {
    /// Laplace `ln q(D|θ)` at `hyper` and its analytic gradient with respect to
    /// `(ln σ_f, ln σ_h, ln ℓ_1, …, ln ℓ_D)`, then `ln w_1, …, ln w_D` if `hyper` has a linear
    /// term (the model is not changed).
    pub fn log_evidence_with_gradient(&self, hyper: &PreferenceHyper) -> Result<(f64, Vec<f64>), PrefGpError> {
        hyper.validate(self.dim)?;
        let mut ev = EvidenceEvaluator::new(self);
        let mut g = vec![0.0; 2 + self.dim + hyper.linear.len()];
        let v = ev.eval(hyper, Some(&mut g))?;
        Ok((v, g))
    }

    /// `ln q(D|θ) + Σ_d ln p(ℓ_d)` (the MAP-II objective of [`HyperOptions::lengthscale_prior`],
    /// the prior without its constant) and its gradient in the coordinates of
    /// [`PreferenceGp::log_evidence_with_gradient`]; `prior = None` is that function.
    pub fn log_evidence_with_prior_and_gradient(
        &self,
        hyper: &PreferenceHyper,
        prior: Option<&GammaPrior>,
    ) -> Result<(f64, Vec<f64>), PrefGpError> {
        let (v, mut g) = self.log_evidence_with_gradient(hyper)?;
        let lp = add_lengthscale_prior(prior, hyper, Some(&mut g));
        Ok((v + lp, g))
    }

    /// Fits `θ` by maximising the Laplace evidence with the bounded L-BFGS of
    /// `prefhrl_gp::minimize` in log space, from the
    /// current hyper-parameters and `opts.restarts` random starts, then refits the MAP at the
    /// best `θ` and keeps it.
    pub fn fit_hyperparameters(&mut self, opts: &HyperOptions) -> Result<HyperReport, PrefGpError> {
        let dim = self.dim;
        let (rlo, rhi) = opts.ratio_bounds;
        if !(opts.linear_floor > 0.0 && opts.linear_floor < 1e2) {
            return Err(PrefGpError::InvalidOption("linear_floor must be in (0, 100)"));
        }
        if !(opts.linear_ceiling > opts.linear_floor && opts.linear_ceiling.is_finite()) {
            return Err(PrefGpError::InvalidOption("linear_ceiling must be finite and above linear_floor"));
        }
        if !(rlo > 0.0 && rhi >= rlo && rhi.is_finite()) || opts.max_iterations == 0 {
            return Err(PrefGpError::InvalidOption("ratio_bounds must satisfy 0 < lo ≤ hi < ∞, max_iterations ≥ 1"));
        }
        let (pgtol, ftol) = opts.stopping;
        if !(pgtol >= 0.0 && ftol >= 0.0) || opts.search_newton_tolerance.is_some_and(|t| !(t > 0.0)) {
            return Err(PrefGpError::InvalidOption("stopping tolerances must be ≥ 0 and the search's Newton tolerance > 0"));
        }
        if opts.lengthscale_prior.is_some_and(|p| !p.is_valid()) {
            return Err(PrefGpError::InvalidOption("the length-scale prior's shape and rate must be finite and > 0"));
        }
        let span = spans(self);
        let lbounds: Vec<(f64, f64)> = match &opts.lengthscale_bounds {
            Some(b) if b.len() != dim => return Err(PrefGpError::LengthscaleCount { expected: dim, got: b.len() }),
            Some(b) => {
                if b.iter().any(|&(l, h)| !(l > 0.0 && h >= l && h.is_finite())) {
                    return Err(PrefGpError::InvalidOption("length-scale bounds must satisfy 0 < lo ≤ hi < ∞"));
                }
                b.clone()
            }
            None => span.iter().map(|&s| (1e-2 * s, 1e2 * s)).collect(),
        };
        let base = self.hyper.clone();
        let has_scale = opts.scale != ScaleMode::Fixed;
        let off = usize::from(has_scale);
        // The linear term's slopes w_d, if the model has one, after the length-scales; bounded
        // by the scale held fixed over the outcome span: a full-span change in dimension d
        // moves the utility by `linear_floor` … `linear_ceiling` of it (default 10⁻³ … 10²; a prior
        // std; the data decide within).
        let nl = base.linear.len();
        let slope_ref = if opts.scale == ScaleMode::FitSigmaH { base.sigma_f } else { base.sigma_h };
        // Variables of the linear term: one per dimension, or one shared (`tie_linear`).
        let tied = nl > 0 && opts.tie_linear;
        let nlv = if tied { 1 } else { nl };
        let nv = off + dim + nlv;
        let mut lower = vec![0.0; nv];
        let mut upper = vec![0.0; nv];
        match opts.scale {
            ScaleMode::FitSigmaF => {
                lower[0] = (base.sigma_h * rlo).ln();
                upper[0] = (base.sigma_h * rhi).ln();
            }
            ScaleMode::FitSigmaH => {
                lower[0] = (base.sigma_f / rhi).ln();
                upper[0] = (base.sigma_f / rlo).ln();
            }
            ScaleMode::Fixed => {}
        }
        for d in 0..dim {
            lower[off + d] = lbounds[d].0.ln();
            upper[off + d] = lbounds[d].1.ln();
        }
        for d in 0..nlv {
            // Tied: the variable is ln w with w_d = w / span_d.
            let w0 = if tied { slope_ref.ln() } else { (slope_ref / span[d]).ln() };
            lower[off + dim + d] = w0 + opts.linear_floor.ln();
            upper[off + dim + d] = w0 + opts.linear_ceiling.ln();
        }
        let to_hyper = |u: &[f64]| -> PreferenceHyper {
            let mut h = base.clone();
            match opts.scale {
                ScaleMode::FitSigmaF => h.sigma_f = u[0].exp(),
                ScaleMode::FitSigmaH => h.sigma_h = u[0].exp(),
                ScaleMode::Fixed => {}
            }
            for d in 0..dim {
                h.lengthscales[d] = u[off + d].exp();
            }
            for d in 0..nl {
                h.linear[d] = if tied { u[off + dim].exp() / span[d] } else { u[off + dim + d].exp() };
            }
            h
        };
        let mut starts: Vec<Vec<f64>> = Vec::new();
        let mut u0 = vec![0.0; nv];
        match opts.scale {
            ScaleMode::FitSigmaF => u0[0] = base.sigma_f.ln(),
            ScaleMode::FitSigmaH => u0[0] = base.sigma_h.ln(),
            ScaleMode::Fixed => {}
        }
        for d in 0..dim {
            u0[off + d] = base.lengthscales[d].ln();
        }
        if tied {
            // The geometric mean of the current w_d · span_d.
            let u: f64 = (0..nl).map(|d| (base.linear[d] * span[d]).ln()).sum::<f64>() / nl as f64;
            u0[off + dim] = u.clamp(lower[off + dim], upper[off + dim]);
        } else {
            for d in 0..nl {
                u0[off + dim + d] = base.linear[d].ln().clamp(lower[off + dim + d], upper[off + dim + d]);
            }
        }
        starts.push(u0);
        let mut rng = StdRng::seed_from_u64(opts.seed);
        for _ in 0..opts.restarts {
            let mut u = vec![0.0; nv];
            if has_scale {
                let rho: f64 = rng.random_range(0.5f64.ln()..10f64.ln());
                u[0] = match opts.scale {
                    ScaleMode::FitSigmaF => base.sigma_h.ln() + rho,
                    _ => base.sigma_f.ln() - rho,
                };
            }
            for d in 0..dim {
                u[off + d] = span[d].ln() + rng.random_range(0.05f64.ln()..0.7f64.ln());
            }
            for d in 0..nlv {
                let w0 = if tied { slope_ref.ln() } else { (slope_ref / span[d]).ln() };
                u[off + dim + d] = w0 + rng.random_range(0.3f64.ln()..10f64.ln());
            }
            starts.push(u);
        }
        // A handful of variables; steps of at most 2 in log units (a factor e² ≈ 7.4).
        let lopts = LbfgsOptions {
            max_iter: opts.max_iterations,
            memory: 6,
            pgtol,
            ftol,
            max_step: 2.0,
            ..LbfgsOptions::default()
        };
        let mut ev = EvidenceEvaluator::new(self);
        if let Some(tol) = opts.search_newton_tolerance {
            ev.newton_options.gradient_tolerance = tol;
        }
        ev.newton_options.full_steps_at_rounding |= opts.fast_evaluations;
        ev.fast = opts.fast_evaluations;
        ev.prior = opts.lengthscale_prior;
        let mut evaluations = 0;
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut full = vec![0.0; 2 + dim + nl];
        let initial_warm = ev.warm.clone();
        for u in &starts {
            ev.reset_warm(&initial_warm);
            let res = minimize(
                |u: &[f64], g: &mut [f64]| {
                    let h = to_hyper(u);
                    match ev.eval(&h, Some(&mut full)) {
                        Ok(v) => {
                            let v = v + add_lengthscale_prior(opts.lengthscale_prior.as_ref(), &h, Some(&mut full));
                            if has_scale {
                                g[0] = -if opts.scale == ScaleMode::FitSigmaF { full[0] } else { full[1] };
                            }
                            for d in 0..dim {
                                g[off + d] = -full[2 + d];
                            }
                            if tied {
                                // ∂ln w_d/∂ln w = 1 for every d.
                                g[off + dim] = -full[2 + dim..2 + dim + nl].iter().sum::<f64>();
                            } else {
                                for d in 0..nl {
                                    g[off + dim + d] = -full[2 + dim + d];
                                }
                            }
                            -v
                        }
                        Err(_) => f64::INFINITY,
                    }
                },
                u,
                &lower,
                &upper,
                &lopts,
            );
            // A start where the evidence is not finite is skipped (one evaluation spent).
            let Ok(res) = res else {
                evaluations += 1;
                continue;
            };
            evaluations += res.evaluations;
            if res.f.is_finite() && best.as_ref().is_none_or(|(f, _)| res.f < *f) {
                best = Some((res.f, res.x));
            }
        }
        let Some((_, ubest)) = best else {
            return Err(PrefGpError::NonFinite("evidence at every start"));
        };
        let hyper = to_hyper(&ubest);
        let newton_iterations = ev.newton_iterations;
        // With `fast_evaluations` the final MAP starts from the search's MAP at the best θ
        // (the best point L-BFGS returns is its best evaluation) instead of the model's
        // previous one.
        let fit = match ev.best_map.take().filter(|_| opts.fast_evaluations) {
            Some((_, alpha)) => {
                let previous = std::mem::replace(&mut self.state.lap.alpha, alpha);
                self.set_hyper(hyper.clone()).inspect_err(|_| self.state.lap.alpha = previous)?
            }
            None => self.set_hyper(hyper.clone())?,
        };
        let log_prior = add_lengthscale_prior(opts.lengthscale_prior.as_ref(), &hyper, None);
        Ok(HyperReport { hyper, log_evidence: fit.log_evidence, log_prior, evaluations, starts: starts.len(), newton_iterations, fit })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` outcomes in `[0,1)³` (xorshift), `m` random preferences by the sign of a smooth
    /// utility plus noise; hyper-parameters away from the start.
    fn problem(n: usize, m: usize, seed: u64) -> (PreferenceGp, PreferenceHyper) {
        let mut state = seed | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut gp = PreferenceGp::new(3, PreferenceHyper::isotropic(3, 1.0, 1.0, 0.5)).unwrap();
        let mut u = Vec::new();
        for _ in 0..n {
            let o = [next(), next(), next()];
            u.push((3.0 * o[0]).sin() + o[1] * o[2]);
            gp.add_outcome(&o).unwrap();
        }
        for _ in 0..m {
            let (a, b) = ((next() * n as f64) as usize, (next() * n as f64) as usize);
            if a == b {
                continue;
            }
            let (w, l) = if u[a] + 0.3 * (next() - 0.5) > u[b] { (a, b) } else { (b, a) };
            gp.add_preference(w, l).unwrap();
        }
        gp.fit().unwrap();
        (gp, PreferenceHyper { sigma_f: 2.3, sigma_h: 1.0, lengthscales: vec![0.4, 0.9, 0.25], linear: Vec::new() })
    }

    fn evaluate(gp: &PreferenceGp, hyper: &PreferenceHyper, fast: bool) -> (f64, Vec<f64>) {
        let mut ev = EvidenceEvaluator::new(gp);
        ev.fast = fast;
        let mut g = vec![0.0; 2 + gp.dim + hyper.linear.len()];
        let v = ev.eval(hyper, Some(&mut g)).unwrap();
        (v, g)
    }

    /// The fast evaluation (vectorised Gram matrix, lower-triangle gradient pass) gives the
    /// default's evidence and gradient up to rounding, also with a linear kernel term.
    #[test]
    fn the_quadratic_form_is_the_double_loop_bit_for_bit() {
        let mut rng = StdRng::seed_from_u64(17);
        for n in [0usize, 1, 7, 8, 9, 64, 131] {
            let g: Vec<f64> = (0..n * n).map(|_| rng.random::<f64>() - 0.5).collect();
            let x: Vec<f64> = (0..n).map(|_| 3.0 * rng.random::<f64>() - 1.0).collect();
            let mut plain = 0.0;
            for j in 0..n {
                let gcol = &g[j * n..(j + 1) * n];
                plain += x[j] * (0..n).map(|i| gcol[i] * x[i]).sum::<f64>();
            }
            assert_eq!(quadratic_form(&g, &x).to_bits(), plain.to_bits(), "n = {n}");
        }
    }

    #[test]
    fn fast_evaluation_equals_the_default_one() {
        for (n, m, seed, linear) in [(40, 70, 3, false), (90, 120, 11, false), (50, 80, 4, true)] {
            let (gp, mut hyper) = problem(n, m, seed);
            if linear {
                hyper.linear = vec![0.5, 0.3, 0.8];
            }
            let (v0, g0) = evaluate(&gp, &hyper, false);
            let (v1, g1) = evaluate(&gp, &hyper, true);
            assert!((v0 - v1).abs() <= 1e-10 * v0.abs(), "evidence {v0} vs {v1}");
            let scale = g0.iter().fold(1.0f64, |s, g| s.max(g.abs()));
            for (p, (a, b)) in g0.iter().zip(&g1).enumerate() {
                assert!((a - b).abs() <= 1e-9 * scale, "n {n}: ∂_{p} {a} vs {b}");
            }
        }
    }

    /// The predicted start is a first-order continuation of the MAP: halving the step `Δ` in
    /// `ln θ` divides its distance to the new MAP by about 4 (`O(Δ²)`), while the previous MAP
    /// as the start is `O(Δ)` away (halving divides by about 2).
    #[test]
    fn predicted_start_is_second_order_accurate() {
        let (gp, hyper) = problem(60, 90, 7);
        let m = gp.pairs.len();
        let mut ev = EvidenceEvaluator::new(&gp);
        ev.fast = true;
        ev.newton_options.gradient_tolerance = 1e-12;
        let mut g = vec![0.0; 5];
        ev.eval(&hyper, Some(&mut g)).unwrap();
        let dir: [f64; 4] = [0.7, -0.4, 0.5, 0.9];
        let (mut pred_err, mut prev_err) = (Vec::new(), Vec::new());
        for step in [0.04, 0.02, 0.01] {
            let mut h = hyper.clone();
            h.sigma_f *= (dir[0] * step).exp();
            for d in 0..3 {
                h.lengthscales[d] *= (dir[1 + d] * step).exp();
            }
            let mut start = vec![0.0; m];
            ev.predicted_start(&h, &mut start);
            let mut exact = EvidenceEvaluator::new(&gp);
            exact.newton_options.gradient_tolerance = 1e-12;
            exact.reset_warm(&ev.warm);
            exact.eval(&h, None).unwrap();
            let dist = |x: &[f64]| x.iter().zip(&exact.warm).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
            pred_err.push(dist(&start));
            prev_err.push(dist(&ev.warm));
        }
        for k in 0..2 {
            let (rp, rw) = (pred_err[k] / pred_err[k + 1], prev_err[k] / prev_err[k + 1]);
            assert!((3.3..4.7).contains(&rp), "predicted start: error ratio {rp} ({pred_err:?})");
            assert!((1.7..2.3).contains(&rw), "previous MAP: error ratio {rw} ({prev_err:?})");
            assert!(pred_err[k] < 0.2 * prev_err[k]);
        }
    }

    /// `HyperOptions::fast` reaches the default's optimum of the evidence (same starts) to
    /// within its looser stopping rule, in fewer Newton steps.
    #[test]
    fn fast_search_reaches_the_default_optimum() {
        let (gp, _) = problem(80, 120, 5);
        let (mut a, mut b) = (gp.clone(), gp);
        let ra = a.fit_hyperparameters(&HyperOptions::default()).unwrap();
        let rb = b.fit_hyperparameters(&HyperOptions::fast()).unwrap();
        assert!((ra.log_evidence - rb.log_evidence).abs() < 1e-3, "{} vs {}", ra.log_evidence, rb.log_evidence);
        assert!(rb.newton_iterations < ra.newton_iterations, "{} vs {}", rb.newton_iterations, ra.newton_iterations);
    }
}
