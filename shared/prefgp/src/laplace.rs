//! Newton's method for the MAP latent utilities and the Laplace approximation (paper Sec.
//! III-A.2, following Chu & Ghahramani 2005), in comparison space.
//!
//! With `A` the `M × N` comparison matrix, the likelihood `p(D|f) = Π_k Φ(g_k / (√2 σ_h))`
//! depends on `f` only through `g = A f`, whose prior is `N(0, C)` with `C = A K Aᵀ`.  In
//! `g`-space the likelihood factorises, so its negative Hessian `Λ = diag(λ_k)` is diagonal and
//! GPML Alg. 3.1 applies verbatim with `K → C`, `W → Λ`:
//!
//! * `B = I + Λ^½ C Λ^½ = L Lᵀ` (eigenvalues ≥ 1, never singular even if `K` or `C` is),
//! * Newton step `b = Λ g + ∇ log p`, `α_new = b − Λ^½ B⁻¹ Λ^½ C b`, `g = C α`.
//!
//! In outcome space the latent rewards are `r = K Aᵀ α`; the Hessian of the negative log
//! likelihood is `Γ = Aᵀ Λ A` (the paper's `Γ_MAP`), and the posterior is
//! `N(r_MAP, (K⁻¹ + Γ_MAP)⁻¹)`.  At the MAP, `α = ∇_g log p(D|g)`, so
//! `r_MAP = K ∇_r log p(D|r_MAP)`; the gradient of the log posterior in `r`-space is
//! `Aᵀ(∇_g log p − α)` exactly (`K⁻¹ r = Aᵀ α` by construction), which is what the
//! convergence test uses.
//!
//! Step control: the Newton direction is taken in `α` and backtracked (Armijo) on
//! `Ψ(α) = Σ_k ln Φ(z_k) − ½ αᵀ C α`, which is concave, so the iteration cannot diverge.
//! Warm starts come from the previous MAP; if the warm start is worse than `α = 0` it is
//! discarded.
//!
//! Laplace evidence (GPML Eq. 3.32 in `g`-space, equal to the `r`-space expression by
//! Sylvester's determinant identity `|I + K Γ| = |B|`):
//! `ln q(D|θ) = Σ_k ln Φ(z_k) − ½ αᵀ g − ½ ln |B|`.

use crate::linalg::{Scratch, factor_b, log_det, solve_b, symv};
use crate::normal::probit_terms;
use crate::PrefGpError;

/// Newton iteration controls.
#[derive(Clone, Debug, PartialEq)]
pub struct NewtonOptions {
    /// Maximum Newton iterations per fit.
    pub max_iterations: usize,
    /// Stop when `‖∇_r ln p(r | D)‖₂` is below this.
    pub gradient_tolerance: f64,
    /// Take the full Newton step without the Armijo test when the step's predicted gain
    /// `slope = (β − α)ᵀ C dα` is below the rounding of `Ψ` itself
    /// (`slope ≤ 64 ε max(|Ψ|, 1)`): there the test compares rounding noise, so it halves the
    /// step until it passes by chance, and the iteration stalls a few steps short of the
    /// tolerance (at `‖∇‖ ≈ 1e-8` on 300 preferences) where the full step would converge.
    /// Default `false` (the steps the outcome model has always taken); the hyper-parameter
    /// search's [`crate::HyperOptions::fast`] turns it on.
    pub full_steps_at_rounding: bool,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        Self { max_iterations: 100, gradient_tolerance: 1e-10, full_steps_at_rounding: false }
    }
}

/// The Laplace posterior over the comparison set.
#[derive(Clone, Debug, Default)]
pub(crate) struct Laplace {
    /// `α` with `g = C α`, `r = K Aᵀ α`.
    pub alpha: Vec<f64>,
    /// `ĝ = A r_MAP`.
    pub g: Vec<f64>,
    /// `∇_g ln p(D|g)` at the MAP.
    pub beta: Vec<f64>,
    /// `λ_k = −∂² ln p / ∂g_k²` at the MAP.
    pub lambda: Vec<f64>,
    /// `√λ_k`.
    pub sqrt_lambda: Vec<f64>,
    /// `∂³ ln p / ∂g_k³` at the MAP (for the implicit evidence-gradient term).
    pub d3: Vec<f64>,
    /// Cholesky factor `L` of `B` at the MAP (column-major, lower).
    pub chol: Vec<f64>,
    /// `Σ ln Φ(z_k)`.
    pub log_lik: f64,
    /// `ln |B|`.
    pub log_det_b: f64,
    /// Newton iterations taken.
    pub iterations: usize,
    /// `‖∇_r ln p(r|D)‖₂` at the returned point.
    pub gradient_norm: f64,
    /// Jitter added to `B` (normally 0).
    pub jitter: f64,
    /// Whether the gradient tolerance was met.
    pub converged: bool,
}

impl Laplace {
    /// Laplace-approximated log evidence `Σ ln Φ(z_k) − ½ αᵀ ĝ − ½ ln|B|`.
    pub(crate) fn log_evidence(&self) -> f64 {
        let quad: f64 = self.alpha.iter().zip(&self.g).map(|(a, g)| a * g).sum();
        self.log_lik - 0.5 * quad - 0.5 * self.log_det_b
    }
}

/// Likelihood terms at `g`: returns `Σ ln Φ(z_k)` and fills `β`, `λ`, `d3`.
fn likelihood_terms(g: &[f64], s: f64, beta: &mut [f64], lambda: &mut [f64], d3: &mut [f64]) -> f64 {
    let mut ll = 0.0;
    let (s2, s3) = (s * s, s * s * s);
    for k in 0..g.len() {
        let t = probit_terms(g[k] / s);
        ll += t.log_cdf;
        beta[k] = t.d1 / s;
        lambda[k] = (-t.d2 / s2).max(0.0);
        d3[k] = t.d3 / s3;
    }
    ll
}

fn log_lik_only(g: &[f64], s: f64) -> f64 {
    g.iter().map(|&gk| probit_terms(gk / s).log_cdf).sum()
}

/// Norm of `Aᵀ(β − α)` (the `r`-space gradient of the log posterior).
fn r_gradient_norm(pairs: &[(usize, usize)], n: usize, beta: &[f64], alpha: &[f64], buf: &mut Vec<f64>) -> f64 {
    buf.clear();
    buf.resize(n, 0.0);
    for (k, &(v, u)) in pairs.iter().enumerate() {
        let d = beta[k] - alpha[k];
        buf[v] += d;
        buf[u] -= d;
    }
    buf.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Newton's method for the MAP (see the module docs).
///
/// `c` is `C = A K Aᵀ` (column-major `m × m`), `s = √2 σ_h`, `alpha0` the warm start (length
/// `m`; zeros if none).
pub(crate) fn newton(
    c: &[f64],
    pairs: &[(usize, usize)],
    n: usize,
    s: f64,
    alpha0: &[f64],
    opts: &NewtonOptions,
    scratch: &mut Scratch,
) -> Result<Laplace, PrefGpError> {
    let m = pairs.len();
    let mut lp = Laplace {
        alpha: vec![0.0; m],
        g: vec![0.0; m],
        beta: vec![0.0; m],
        lambda: vec![0.0; m],
        sqrt_lambda: vec![0.0; m],
        d3: vec![0.0; m],
        converged: true,
        ..Default::default()
    };
    if m == 0 {
        return Ok(lp);
    }
    let psi_zero = m as f64 * 0.5f64.ln();
    if alpha0.len() == m && alpha0.iter().all(|a| a.is_finite()) {
        let mut g0 = vec![0.0; m];
        symv(c, m, alpha0, &mut g0);
        let quad: f64 = alpha0.iter().zip(&g0).map(|(a, g)| a * g).sum();
        let psi0 = log_lik_only(&g0, s) - 0.5 * quad;
        if psi0.is_finite() && psi0 > psi_zero {
            lp.alpha.copy_from_slice(alpha0);
            lp.g = g0;
        }
    }
    let mut b_vec = vec![0.0; m];
    let mut t_vec = vec![0.0; m];
    let mut d_alpha = vec![0.0; m];
    let mut d_g = vec![0.0; m];
    let mut a_try = vec![0.0; m];
    let mut g_try = vec![0.0; m];
    let mut nbuf = Vec::with_capacity(n);
    let mut prev_grad = f64::INFINITY;
    let mut stalls = 0;
    let mut it = 0;
    loop {
        lp.log_lik = likelihood_terms(&lp.g, s, &mut lp.beta, &mut lp.lambda, &mut lp.d3);
        for k in 0..m {
            lp.sqrt_lambda[k] = lp.lambda[k].sqrt();
        }
        if !lp.log_lik.is_finite() {
            return Err(PrefGpError::NonFinite("log likelihood"));
        }
        lp.jitter = factor_b(c, &lp.sqrt_lambda, m, &mut lp.chol, scratch)?;
        lp.gradient_norm = r_gradient_norm(pairs, n, &lp.beta, &lp.alpha, &mut nbuf);
        lp.iterations = it;
        if lp.gradient_norm <= opts.gradient_tolerance {
            lp.converged = true;
            break;
        }
        if it >= opts.max_iterations || stalls >= 3 {
            lp.converged = false;
            break;
        }
        if lp.gradient_norm >= 0.5 * prev_grad && it > 5 {
            stalls += 1;
        }
        prev_grad = lp.gradient_norm;
        it += 1;
        // Newton step (GPML Alg. 3.1 lines 6–8).
        for k in 0..m {
            b_vec[k] = lp.lambda[k] * lp.g[k] + lp.beta[k];
        }
        symv(c, m, &b_vec, &mut t_vec);
        for k in 0..m {
            t_vec[k] *= lp.sqrt_lambda[k];
        }
        solve_b(&lp.chol, m, &mut t_vec);
        for k in 0..m {
            d_alpha[k] = b_vec[k] - lp.sqrt_lambda[k] * t_vec[k] - lp.alpha[k];
        }
        symv(c, m, &d_alpha, &mut d_g);
        // Ψ(α) = ln p(D | Cα) − ½ αᵀCα; directional derivative (β − α)ᵀ C dα.
        let quad: f64 = lp.alpha.iter().zip(&lp.g).map(|(a, g)| a * g).sum();
        let psi = lp.log_lik - 0.5 * quad;
        let slope: f64 = (0..m).map(|k| (lp.beta[k] - lp.alpha[k]) * d_g[k]).sum();
        if !(slope > 0.0) {
            // Numerically at the optimum.
            lp.converged = lp.gradient_norm <= opts.gradient_tolerance.max(1e-8);
            break;
        }
        let flat = opts.full_steps_at_rounding && slope <= 64.0 * f64::EPSILON * psi.abs().max(1.0);
        let mut step = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            for k in 0..m {
                a_try[k] = lp.alpha[k] + step * d_alpha[k];
                g_try[k] = lp.g[k] + step * d_g[k];
            }
            if flat {
                accepted = true;
                break;
            }
            let q: f64 = a_try.iter().zip(&g_try).map(|(a, g)| a * g).sum();
            let psi_try = log_lik_only(&g_try, s) - 0.5 * q;
            if psi_try.is_finite() && psi_try >= psi + 1e-4 * step * slope {
                accepted = true;
                break;
            }
            step *= 0.5;
        }
        if !accepted {
            lp.converged = lp.gradient_norm <= opts.gradient_tolerance.max(1e-8);
            break;
        }
        std::mem::swap(&mut lp.alpha, &mut a_try);
        // Recompute g = Cα exactly every few steps to avoid drift of the incremental update.
        if it % 4 == 0 {
            symv(c, m, &lp.alpha, &mut lp.g);
        } else {
            std::mem::swap(&mut lp.g, &mut g_try);
        }
    }
    lp.log_det_b = log_det(&lp.chol, m);
    Ok(lp)
}
