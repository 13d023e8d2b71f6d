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

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::RngExt;

use prefhrl_gp::{LbfgsOptions, minimize};

use crate::kernel::{PrefKernel, comparison_gram, gram};
use crate::laplace::{Laplace, NewtonOptions, newton};
use crate::linalg::{Scratch, inverse_b, symv};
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
    /// Evidence evaluations (each one MAP fit + gradient) over all starts.
    pub evaluations: usize,
    /// Number of starts run.
    pub starts: usize,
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
        }
    }

    /// `ln q(D|θ)`; if `grad` is given (length `2 + D`, or `2 + 2D` with a linear term) it
    /// receives `∂/∂(ln σ_f, ln σ_h, ln ℓ_1, …, ln ℓ_D[, ln w_1, …, ln w_D])`.
    pub(crate) fn eval(&mut self, hyper: &PreferenceHyper, grad: Option<&mut [f64]>) -> Result<f64, PrefGpError> {
        let n = self.x.len() / self.dim;
        let m = self.pairs.len();
        let kern = PrefKernel::new(hyper)?;
        if kern.linear_sq.is_empty() {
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
        let lap = newton(&self.c, self.pairs, n, s, &self.warm, &self.newton_options, &mut self.scratch)?;
        let value = lap.log_evidence();
        if !value.is_finite() {
            return Err(PrefGpError::NonFinite("log evidence"));
        }
        self.warm.copy_from_slice(&lap.alpha);
        if let Some(grad) = grad {
            self.gradient(&kern, &lap, n, m, grad);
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
        // The linear term's p = ln w_d: ∂K/∂ln w_d = 2 w_d² x_d x_dᵀ, so
        // s₁ = w_d² ((Σ_i a_i x_id)² − x_dᵀ G x_d) and h_p = 2 w_d² x_d (x_dᵀ aβ).
        for d in 0..nl {
            let w2 = kern.linear_sq[d];
            let xd = |i: usize| self.x[i * dim + d];
            let ax: f64 = (0..n).map(|i| a[i] * xd(i)).sum();
            let abx: f64 = (0..n).map(|i| ab[i] * xd(i)).sum();
            let mut xgx = 0.0;
            for j in 0..n {
                let gcol = &self.gmat[j * n..(j + 1) * n];
                xgx += xd(j) * (0..n).map(|i| gcol[i] * xd(i)).sum::<f64>();
            }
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

    /// Fits `θ` by maximising the Laplace evidence with the bounded L-BFGS of
    /// `prefhrl_gp::minimize` in log space, from the
    /// current hyper-parameters and `opts.restarts` random starts, then refits the MAP at the
    /// best `θ` and keeps it.
    pub fn fit_hyperparameters(&mut self, opts: &HyperOptions) -> Result<HyperReport, PrefGpError> {
        let dim = self.dim;
        let (rlo, rhi) = opts.ratio_bounds;
        if !(rlo > 0.0 && rhi >= rlo && rhi.is_finite()) || opts.max_iterations == 0 {
            return Err(PrefGpError::InvalidOption("ratio_bounds must satisfy 0 < lo ≤ hi < ∞, max_iterations ≥ 1"));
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
        // moves the utility by 10⁻³ … 10² of it (a prior std; the data decide within).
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
            lower[off + dim + d] = w0 + 1e-3f64.ln();
            upper[off + dim + d] = w0 + 1e2f64.ln();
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
            pgtol: 1e-5,
            ftol: 1e-9,
            max_step: 2.0,
            ..LbfgsOptions::default()
        };
        let mut ev = EvidenceEvaluator::new(self);
        let mut evaluations = 0;
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut full = vec![0.0; 2 + dim + nl];
        let initial_warm = ev.warm.clone();
        for u in &starts {
            ev.warm.copy_from_slice(&initial_warm);
            let res = minimize(
                |u: &[f64], g: &mut [f64]| {
                    let h = to_hyper(u);
                    match ev.eval(&h, Some(&mut full)) {
                        Ok(v) => {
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
        let fit = self.set_hyper(hyper.clone())?;
        Ok(HyperReport { hyper, log_evidence: fit.log_evidence, evaluations, starts: starts.len(), fit })
    }
}
