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
//!
//! Cost per evaluation with the gradient: the Gram matrix (one `N × N × D` GEMM), the Cholesky
//! factor (`N³/3`), `K_y⁻¹` (`2N³/3`), one `O(N²)` pass for `P` and one `N × N × D` GEMM for
//! the length-scale terms. ML-II keeps the `N × N` buffers between evaluations
//! ([`GpRegression::lml_at_in`]; fresh ones cost a page fault per 4 KiB on every call).

use faer::Mat;

use super::{GpRegression, Hyper};
use crate::cholesky::CholeskyFactor;
use crate::kernel::SeArd;
use crate::GpError;

pub(super) const LN_2PI: f64 = 1.837_877_066_409_345_5;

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
        self.lml_at_in(hyper, grad, &mut LmlWorkspace::default())
    }

    /// The kernel at `hyper`, its Gram matrix `K` into `ws.k`, the Cholesky factor of
    /// `K_y = K + diag(σ_n² + v_i)` (formed inside the factorisation, jitter escalated by the
    /// model's policy) and the residuals `y − m`: what [`GpRegression::lml_at_in`] and
    /// [`GpRegression::loo_at_in`] both start from.
    fn factor_k_y(&self, hyper: &Hyper, n: usize, ws: &mut LmlWorkspace) -> Result<(SeArd, CholeskyFactor, Vec<f64>), GpError> {
        let kernel = SeArd::new(hyper.sigma_f, hyper.lengthscales.clone())?;
        let k = ws.k.get(n, n);
        kernel.gram_into_fast(&self.x, k.as_mut());
        let s2n = hyper.sigma_n * hyper.sigma_n;
        ws.diag.clear();
        ws.diag.extend(self.noise.iter().map(|v| s2n + v));
        let chol = CholeskyFactor::factor_into(k.as_ref(), &ws.diag, self.config.jitter, 0.0, ws.l.take(), &mut ws.mem)?;
        let mean = self.compute_mean();
        Ok((kernel, chol, self.y.iter().map(|y| y - mean).collect()))
    }

    /// [`GpRegression::lml_at`] with the `N × N` buffers kept in `ws` between calls (the same
    /// arithmetic, so bit for bit the same value and gradient): an ML-II fit evaluates this a
    /// few hundred times, and fresh `N × N` allocations cost page faults on every call.
    pub(crate) fn lml_at_in(&self, hyper: &Hyper, grad: Option<&mut [f64]>, ws: &mut LmlWorkspace) -> Result<f64, GpError> {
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
        let (kernel, chol, mut alpha) = self.factor_k_y(hyper, n, ws)?;
        let s2n = hyper.sigma_n * hyper.sigma_n;
        chol.solve_lower_in_place(&mut alpha);
        let fit: f64 = alpha.iter().map(|v| v * v).sum();
        let lml = -0.5 * fit - 0.5 * chol.log_det() - 0.5 * n as f64 * LN_2PI;
        let Some(g) = grad else {
            ws.l = Some(chol.into_storage());
            return Ok(lml);
        };
        chol.solve_upper_in_place(&mut alpha);
        // P = (ααᵀ − K_y⁻¹) ∘ K   (overwrites the inverse in place).
        let p = ws.p.get(n, n);
        chol.inverse_into_with(p.as_mut(), &mut ws.mem);
        ws.l = Some(chol.into_storage());
        let k = &ws.k.0;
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
        let xc = ws.xc.get(n, d);
        for dd in 0..d {
            let mean = (0..n).map(|i| self.x[i * d + dd]).sum::<f64>() / n as f64;
            for i in 0..n {
                xc[(i, dd)] = self.x[i * d + dd] - mean;
            }
        }
        let px = ws.px.get(n, d);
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

/// Closed-form leave-one-out predictive distributions of the targets (GPML §5.4.2,
/// Eqs. 5.10–5.12), from [`GpRegression::loo_at`].
///
/// With `K_y = K + diag(σ_n² + v_i)` (plus any jitter), `α = K_y⁻¹ (y − m)` and the prior mean
/// `m` held fixed, the predictive distribution of `y_i` from the other `N − 1` targets is
/// `N(μ_i, s_i²)` with
///
/// ```text
/// μ_i  = y_i − α_i / [K_y⁻¹]_ii,        s_i² = 1 / [K_y⁻¹]_ii,
/// log p(y_i | X, y_−i, θ) = −½ log s_i² − (y_i − μ_i)² / (2 s_i²) − ½ log 2π,
/// L_LOO(θ) = Σ_i log p(y_i | X, y_−i, θ)
/// ```
///
/// — exactly the prediction (mean, latent variance plus the point's own noise) of the model
/// refitted without point `i` at the same `θ`, at the cost of one factorisation and one inverse.
#[derive(Debug, Clone, PartialEq)]
pub struct LooPredictive {
    /// `μ_i`, the predictive mean of `y_i` from the other targets.
    pub mean: Vec<f64>,
    /// `s_i²`, its predictive variance (including the noise of target `i`).
    pub variance: Vec<f64>,
    /// `L_LOO = Σ_i log p(y_i | X, y_−i, θ)`.
    pub log_predictive: f64,
}

impl GpRegression {
    /// [`LooPredictive`] at the current hyper-parameters.
    pub fn loo(&self) -> Result<LooPredictive, GpError> {
        self.loo_at(&self.hyper.clone())
    }

    /// [`LooPredictive`] at arbitrary hyper-parameters for the model's data and mean (jitter
    /// escalated as in [`GpRegression::lml_at`]). `O(N³)`: one factor and one inverse.
    pub fn loo_at(&self, hyper: &Hyper) -> Result<LooPredictive, GpError> {
        self.loo_at_in(hyper, &mut LmlWorkspace::default())
    }

    /// [`GpRegression::loo_at`] with the `N × N` buffers of `ws`.
    pub(crate) fn loo_at_in(&self, hyper: &Hyper, ws: &mut LmlWorkspace) -> Result<LooPredictive, GpError> {
        hyper.validate()?;
        if hyper.dim() != self.dim {
            return Err(GpError::DimensionMismatch { what: "lengthscales", expected: self.dim, got: hyper.dim() });
        }
        let n = self.len();
        if n == 0 {
            return Err(GpError::EmptyData);
        }
        let (_, chol, mut alpha) = self.factor_k_y(hyper, n, ws)?;
        chol.solve_in_place(&mut alpha);
        let inv = ws.p.get(n, n);
        chol.inverse_into_with(inv.as_mut(), &mut ws.mem);
        ws.l = Some(chol.into_storage());
        let (mut mu, mut var) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut total = 0.0;
        for i in 0..n {
            let kii = inv[(i, i)];
            if !(kii.is_finite() && kii > 0.0) {
                return Err(GpError::NotPositiveDefinite { jitter: 0.0 });
            }
            let r = alpha[i] / kii;
            mu.push(self.y[i] - r);
            var.push(1.0 / kii);
            total += 0.5 * kii.ln() - 0.5 * r * r * kii - 0.5 * LN_2PI;
        }
        Ok(LooPredictive { mean: mu, variance: var, log_predictive: total })
    }
}

/// A matrix buffer resized on demand (its entries are overwritten by every user).
#[derive(Debug)]
pub(crate) struct Buf(Mat<f64>);

impl Default for Buf {
    fn default() -> Self {
        Self(Mat::zeros(0, 0))
    }
}

impl Buf {
    fn get(&mut self, r: usize, c: usize) -> &mut Mat<f64> {
        if self.0.nrows() != r || self.0.ncols() != c {
            self.0 = Mat::zeros(r, c);
        }
        &mut self.0
    }
}

/// The buffers of [`GpRegression::lml_at_in`], reused from one evaluation to the next.
#[derive(Default)]
pub(crate) struct LmlWorkspace {
    k: Buf,
    /// `σ_n² + v_i`.
    diag: Vec<f64>,
    p: Buf,
    xc: Buf,
    px: Buf,
    /// Storage of the last factor, handed to the next one.
    l: Option<Mat<f64>>,
    mem: Option<faer::dyn_stack::MemBuffer>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::GpConfig;

    /// The closed-form leave-one-out predictions equal, point by point, the prediction of the
    /// model refitted without that point at the same hyper-parameters (posterior mean, latent
    /// variance plus the point's noise `σ_n² + v_i`), on a small random problem with and
    /// without per-target noise; `L_LOO` is the sum of the Gaussian log densities.
    #[test]
    fn closed_form_loo_equals_refitting_without_each_point() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let (d, n) = (3, 25);
        let x: Vec<f64> = (0..n * d).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f64> = x.chunks(d).map(|r| (2.0 * r[0]).sin() + r[1] * r[2] + 0.1 * rng.random_range(-1.0..1.0)).collect();
        let extra: Vec<f64> = (0..n).map(|i| if i % 3 == 0 { rng.random_range(0.0..0.05) } else { 0.0 }).collect();
        let h = Hyper::new(1.3, 0.15, vec![0.6, 1.4, 2.5]).unwrap();
        for noisy in [false, true] {
            let mut gp = GpRegression::from_data(d, h.clone(), GpConfig::default(), &x, &y).unwrap();
            let v = if noisy { extra.clone() } else { vec![0.0; n] };
            gp.set_targets_and_noise(&y, &v).unwrap();
            assert_eq!(gp.factor().jitter(), 0.0, "the comparison needs the exact factor");
            let loo = gp.loo().unwrap();
            let mut total = 0.0;
            for i in 0..n {
                let keep = |j: &usize| *j != i;
                let xi: Vec<f64> = (0..n).filter(keep).flat_map(|j| x[j * d..(j + 1) * d].to_vec()).collect();
                let yi: Vec<f64> = (0..n).filter(keep).map(|j| y[j]).collect();
                let vi: Vec<f64> = (0..n).filter(keep).map(|j| v[j]).collect();
                let mut rest = GpRegression::from_data(d, h.clone(), GpConfig::default(), &xi, &yi).unwrap();
                rest.set_targets_and_noise(&yi, &vi).unwrap();
                let p = rest.predict(&x[i * d..(i + 1) * d]);
                let var = p.variance + h.sigma_n * h.sigma_n + v[i];
                assert!((loo.mean[i] - p.mean).abs() <= 1e-10 * (1.0 + p.mean.abs()), "noisy {noisy}, point {i}: mean {} vs {}", loo.mean[i], p.mean);
                assert!((loo.variance[i] - var).abs() <= 1e-10 * var, "noisy {noisy}, point {i}: variance {} vs {var}", loo.variance[i]);
                total += -0.5 * var.ln() - 0.5 * (y[i] - p.mean).powi(2) / var - 0.5 * LN_2PI;
            }
            assert!((loo.log_predictive - total).abs() <= 1e-9 * (1.0 + total.abs()), "noisy {noisy}: L_LOO {} vs {total}", loo.log_predictive);
            let at = gp.loo_at(&Hyper::new(0.8, 0.3, vec![1.0, 1.0, 1.0]).unwrap()).unwrap();
            assert!(at.log_predictive != loo.log_predictive, "loo_at uses its own hyper-parameters");
        }
    }

    /// Reusing the workspace gives the values and gradients of fresh buffers bit for bit, across
    /// hyper-parameters that need no jitter and one that does (a near-duplicate input with tiny
    /// noise), whatever the previous call left in the buffers.
    #[test]
    fn reused_workspace_is_bit_identical_to_fresh_buffers() {
        let d = 3;
        let n = 40;
        let mut x: Vec<f64> = (0..n * d).map(|i| ((i as f64) * 0.61).sin()).collect();
        let first = x[..d].to_vec();
        x[d..2 * d].copy_from_slice(&first);
        x[d] += 1e-9;
        let y: Vec<f64> = x.chunks(d).map(|r| (2.0 * r[0]).sin() + r[1] * r[2]).collect();
        let h0 = Hyper::new(1.0, 0.1, vec![0.5, 1.0, 2.0]).unwrap();
        let gp = GpRegression::from_data(d, h0.clone(), GpConfig::default(), &x, &y).unwrap();
        let hypers = [
            h0,
            Hyper::new(2.0, 0.3, vec![0.2, 5.0, 0.9]).unwrap(),
            Hyper::new(1.5, 1e-8, vec![3.0, 3.0, 3.0]).unwrap(),
            Hyper::new(0.7, 0.05, vec![1.0, 0.4, 8.0]).unwrap(),
        ];
        let jittered = GpRegression::from_data(d, hypers[2].clone(), GpConfig::default(), &x, &y).unwrap();
        assert!(jittered.factor().jitter() > 0.0, "hyper 2 must need jitter");
        let mut ws = LmlWorkspace::default();
        for (i, h) in hypers.iter().enumerate() {
            let (mut g_fresh, mut g_reused) = (vec![0.0; d + 2], vec![0.0; d + 2]);
            let fresh = gp.lml_at(h, Some(&mut g_fresh)).unwrap();
            let reused = gp.lml_at_in(h, Some(&mut g_reused), &mut ws).unwrap();
            assert_eq!(fresh.to_bits(), reused.to_bits(), "hyper {i}: value");
            for (a, b) in g_fresh.iter().zip(&g_reused) {
                assert_eq!(a.to_bits(), b.to_bits(), "hyper {i}: gradient {g_fresh:?} vs {g_reused:?}");
            }
            let value_only = gp.lml_at_in(h, None, &mut ws).unwrap();
            assert_eq!(fresh.to_bits(), value_only.to_bits(), "hyper {i}: value without gradient");
        }
    }
}
