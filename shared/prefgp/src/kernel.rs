//! The preference GP's kernel and its comparison-space Gram matrix.
//!
//! `k_SE(x, x') = σ_f² exp(−½ Σ_d (x_d − x'_d)² / ℓ_d²)` (paper Eq. 2) is `prefhrl_gp::SeArd`,
//! shared with the regression GP. Optionally (not the paper; `PreferenceHyper::linear`) a linear
//! term is added: `k(x, x') = k_SE(x, x') + Σ_d w_d² x_d x'_d`, the prior of a latent utility
//! that is a smooth bump plus a linear trend `bᵀx`, `b ~ N(0, diag(w²))`. Preferences see only
//! differences, and the linear part of a difference is `bᵀ(x_v − x_u)`: every answer informs
//! the same D slopes, so a trend (farther from the goal is worse, faster is worse) is learned
//! from all answers together instead of locally around each outcome, where the SE part alone
//! reverts to the prior. This module builds [`PrefKernel`] from a [`PreferenceHyper`] and forms
//! the matrices the Laplace machinery needs.
//!
//! For preferences `v_j ≻ u_j` (rows of the `M × N` comparison matrix `A`, `A_{j v_j} = +1`,
//! `A_{j u_j} = −1`) the prior covariance of the latent differences `g = A f` is
//! `C = A K Aᵀ`, i.e. `C_{jk} = K(v_j, v_k) − K(v_j, u_k) − K(u_j, v_k) + K(u_j, u_k)`.
//! All of the Laplace machinery works with `C` and never forms (or inverts) `K⁻¹`.

use prefhrl_gp::{GpError, SeArd};

use crate::{PrefGpError, PreferenceHyper};

/// The shared ARD SE kernel with `h`'s `σ_f` and length-scales.
pub(crate) fn se_kernel(h: &PreferenceHyper) -> Result<SeArd, PrefGpError> {
    SeArd::new(h.sigma_f, h.lengthscales.clone()).map_err(|e| match e {
        GpError::InvalidHyper { value, .. } => PrefGpError::InvalidHyper { name: "sigma_f or a length-scale", value },
        _ => PrefGpError::LengthscaleCount { expected: 1, got: 0 },
    })
}

/// `k(x, x') = k_SE(x, x') + Σ_d w_d² x_d x'_d` (the linear term only if `h.linear` is not
/// empty; without it every value is `SeArd`'s, bit for bit).
#[derive(Clone, Debug)]
pub(crate) struct PrefKernel {
    pub(crate) se: SeArd,
    /// `w_d²`, one per outcome dimension, or empty (no linear term).
    pub(crate) linear_sq: Vec<f64>,
}

impl PrefKernel {
    pub(crate) fn new(h: &PreferenceHyper) -> Result<Self, PrefGpError> {
        Ok(Self { se: se_kernel(h)?, linear_sq: h.linear.iter().map(|w| w * w).collect() })
    }

    /// `Σ_d w_d² x_d y_d` (0 without a linear term).
    #[inline]
    pub(crate) fn linear(&self, x: &[f64], y: &[f64]) -> f64 {
        self.linear_sq.iter().zip(x.iter().zip(y)).map(|(w2, (a, b))| w2 * a * b).sum()
    }

    /// `k(x, y)`.
    #[inline]
    pub(crate) fn eval(&self, x: &[f64], y: &[f64]) -> f64 {
        let v = self.se.eval(x, y);
        if self.linear_sq.is_empty() { v } else { v + self.linear(x, y) }
    }

    /// `k(x, x)`: `σ_f²` plus the linear term's `Σ_d w_d² x_d²`.
    #[inline]
    pub(crate) fn diag(&self, x: &[f64]) -> f64 {
        let v = self.se.variance();
        if self.linear_sq.is_empty() { v } else { v + self.linear(x, x) }
    }
}

/// Fills the symmetric `N × N` Gram matrix (column-major) of the row-major outcomes `x`.
///
/// Entry by entry with [`SeArd::eval`] (`f64::exp`), not with the vectorised exponential of
/// `SeArd::gram_into` (about 2 ulp): the Laplace-Newton iteration stops at `‖∇‖ ≤ 1e-10`, and
/// with the cheaper exponential it stalls at ‖∇‖ ≈ 4e-9 on the 120-outcome test problem;
/// at N ≤ a few hundred the Gram matrix is not where the time goes.
pub(crate) fn gram(x: &[f64], dim: usize, k: &PrefKernel, out: &mut Vec<f64>) {
    let n = x.len() / dim;
    out.clear();
    out.resize(n * n, 0.0);
    for j in 0..n {
        let xj = &x[j * dim..(j + 1) * dim];
        out[j * n + j] = k.diag(xj);
        for i in (j + 1)..n {
            let v = k.eval(&x[i * dim..(i + 1) * dim], xj);
            out[j * n + i] = v;
            out[i * n + j] = v;
        }
    }
}

/// `C = A K Aᵀ` (column-major `M × M`) from the `N × N` Gram matrix.
pub(crate) fn comparison_gram(kmat: &[f64], n: usize, pairs: &[(usize, usize)], out: &mut Vec<f64>) {
    let m = pairs.len();
    out.clear();
    out.resize(m * m, 0.0);
    for (b, &(vb, ub)) in pairs.iter().enumerate() {
        let kv = &kmat[vb * n..(vb + 1) * n];
        let ku = &kmat[ub * n..(ub + 1) * n];
        for (a, &(va, ua)) in pairs.iter().enumerate().skip(b) {
            let v = kv[va] - kv[ua] - ku[va] + ku[ua];
            out[b * m + a] = v;
            out[a * m + b] = v;
        }
    }
}
