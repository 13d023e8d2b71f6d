//! Prediction (paper Eqs. 4, 5): with `α = K_y⁻¹ (y − m)` and `K_y = L Lᵀ`,
//!
//! ```text
//! µ_R(x_*)  = m + k_*ᵀ α
//! σ_R²(x_*) = k_** − ‖L⁻¹ k_*‖²     (latent: no σ_n²)
//! ```
//!
//! one point at a time ([`GpRegression::predict`]) or in blocks with one GEMM and one blocked
//! triangular solve per block ([`GpRegression::predict_batch`]).

use faer::{MatMut, MatRef};

use super::GpRegression;
use crate::cholesky::matmul_abt;
use crate::kernel::exp_nonpositive;
use crate::GpError;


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

impl GpRegression {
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
        if !xs_row_major.len().is_multiple_of(d) {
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

}
