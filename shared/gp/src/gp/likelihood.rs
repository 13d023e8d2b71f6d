//! The log marginal likelihood and its gradient (GPML Eq. 5.8, 5.9):
//!
//! ```text
//! log p(y | X, θ) = −½ (y−m)ᵀ α − Σ_i log L_ii − (N/2) log 2π,     α = K_y⁻¹ (y − m)
//! ∂ log p / ∂θ_j  = ½ tr((ααᵀ − K_y⁻¹) ∂K_y/∂θ_j)
//! ```
//!
//! for `θ = (log σ_f, log σ_n, log ℓ_1, …, log ℓ_D)`. With `P = (ααᵀ − K_y⁻¹) ∘ K`:
//! `∂/∂log σ_f = Σ_ij P_ij`, `∂/∂log σ_n = σ_n² tr(ααᵀ − K_y⁻¹)`, and
//! `∂/∂log ℓ_d = ℓ_d⁻² [Σ_i x_id² Σ_j P_ij − x_dᵀ P x_d]` (inputs centred per dimension, which
//! leaves the value unchanged and keeps the cancellation small). Other parametrisations (the
//! inverse length-scales of [`super::LengthscaleParam::Inverse`]) follow by the chain rule.

use faer::Mat;

use super::{GpRegression, Hyper};
use crate::cholesky::CholeskyFactor;
use crate::kernel::SeArd;
use crate::GpError;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

impl GpRegression {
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
        if let Some(g) = grad.as_ref()
            && g.len() != d + 2
        {
            return Err(GpError::DimensionMismatch { what: "grad", expected: d + 2, got: g.len() });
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
            ky[(i, i)] += s2n + self.noise[i];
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
}
