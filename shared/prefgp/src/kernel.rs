//! ARD squared-exponential kernel (paper Eq. 2) and the comparison-space Gram matrix.
//!
//! `k_SE(x, x') = σ_f² exp(−½ Σ_d (x_d − x'_d)² / ℓ_d²)`.
//!
//! For preferences `v_j ≻ u_j` (rows of the `M × N` comparison matrix `A`, `A_{j v_j} = +1`,
//! `A_{j u_j} = −1`) the prior covariance of the latent differences `g = A f` is
//! `C = A K Aᵀ`, i.e. `C_{jk} = K(v_j, v_k) − K(v_j, u_k) − K(u_j, v_k) + K(u_j, u_k)`.
//! All of the Laplace machinery works with `C` and never forms (or inverts) `K⁻¹`.
//!
//! This is a private copy; `prefhrl_gp::kernel::SeArd` is the shared implementation.

use crate::PreferenceHyper;

/// The ARD SE kernel with pre-computed `1/ℓ_d²`.
#[derive(Clone, Debug)]
pub(crate) struct SeArd {
    pub(crate) sf2: f64,
    pub(crate) inv_ell2: Vec<f64>,
}

impl SeArd {
    pub(crate) fn new(h: &PreferenceHyper) -> Self {
        Self {
            sf2: h.sigma_f * h.sigma_f,
            inv_ell2: h.lengthscales.iter().map(|l| 1.0 / (l * l)).collect(),
        }
    }

    /// `k(a, b)`.
    #[inline]
    pub(crate) fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let mut q = 0.0;
        for ((x, y), w) in a.iter().zip(b).zip(&self.inv_ell2) {
            let d = x - y;
            q += d * d * w;
        }
        self.sf2 * (-0.5 * q).exp()
    }
}

/// Fills the symmetric `N × N` Gram matrix (column-major) of the row-major outcomes `x`.
pub(crate) fn gram(x: &[f64], dim: usize, k: &SeArd, out: &mut Vec<f64>) {
    let n = x.len() / dim;
    out.clear();
    out.resize(n * n, 0.0);
    for j in 0..n {
        let xj = &x[j * dim..(j + 1) * dim];
        out[j * n + j] = k.sf2;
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
