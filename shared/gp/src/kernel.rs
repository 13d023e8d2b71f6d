//! The ARD squared-exponential covariance function (paper Eq. 2).
//!
//! ```text
//! k(x, x') = σ_f² exp(−½ (x − x')ᵀ M (x − x')),   M = diag(ℓ)⁻²
//! ```
//!
//! (The PDF of the paper loses the minus sign and writes `M = diag(ℓ)`; we use the standard
//! length-scale parameterisation, so a large `ℓ_d` means dimension `d` matters little.)
//!
//! This module is responsible for evaluating the kernel, filling Gram and cross-covariance
//! matrices into caller-provided storage, and the kernel's gradients with respect to the
//! log-parameters `log σ_f` and `log ℓ_d`:
//!
//! ```text
//! ∂k/∂log σ_f = 2 k(x, x')
//! ∂k/∂log ℓ_d = k(x, x') · (x_d − x'_d)² / ℓ_d²
//! ```
//!
//! All inputs are row-major contiguous: point `i` of an `n × D` set is `xs[i*D..(i+1)*D]`.

use faer::MatMut;
use faer::reborrow::ReborrowMut;

use crate::GpError;

/// `exp(x)` for `x ≤ 0`, branch-free so that loops over slices vectorise.
///
/// Cody–Waite reduction `x = n ln2 + r`, `|r| ≤ ln2/2`, degree-13 Taylor polynomial of `e^r`
/// (truncation error < 1e-17 relative), scaling by `2^n` through the exponent bits. Relative
/// error ≈ 2 ulp; returns 0 for `x < −708` (where `e^x` is below the normal range). Used by the
/// bulk paths (Gram matrix, batched prediction); [`SeArd::eval`] uses `f64::exp`.
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238_2e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 · 2^52: round-to-nearest trick
    let underflow = x < -708.0;
    let xc = x.clamp(-708.0, 0.0);
    let n = (xc * LOG2E + MAGIC) - MAGIC;
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0;
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // 2^n from the integer bits of the rounded n, which sit in the low bits of n + MAGIC (two's
    // complement, |n| < 2^11): no float → int conversion, so loops over slices vectorise.
    let nbits = (xc * LOG2E + MAGIC).to_bits().wrapping_sub(MAGIC.to_bits());
    let scale = f64::from_bits(nbits.wrapping_add(1023) << 52);
    if underflow { 0.0 } else { p * scale }
}

/// [`exp_nonpositive`] with every multiply-add of the reduction and of the polynomial as one
/// fused multiply-add (`f64::mul_add`, rounded once): 14 instead of 28 operations in the
/// polynomial, the same reduction, coefficients and scaling, within 2 ulp of `exp` as well.
/// The result is the same on every CPU (a fused multiply-add is exactly specified); it is
/// fast only where the caller is compiled with the `fma` feature (without it `mul_add` is a
/// library call). Used by the opt-in fast prediction path ([`crate::PredictScratch::fast`]).
#[inline(always)]
pub fn exp_nonpositive_fma(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238_2e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    let underflow = x < -708.0;
    let xc = x.clamp(-708.0, 0.0);
    let shifted = xc.mul_add(LOG2E, MAGIC);
    let n = shifted - MAGIC;
    let r = (-n).mul_add(LN2_LO, (-n).mul_add(LN2_HI, xc));
    let mut p: f64 = 1.0 / 6_227_020_800.0;
    p = p.mul_add(r, 1.0 / 479_001_600.0);
    p = p.mul_add(r, 1.0 / 39_916_800.0);
    p = p.mul_add(r, 1.0 / 3_628_800.0);
    p = p.mul_add(r, 1.0 / 362_880.0);
    p = p.mul_add(r, 1.0 / 40_320.0);
    p = p.mul_add(r, 1.0 / 5_040.0);
    p = p.mul_add(r, 1.0 / 720.0);
    p = p.mul_add(r, 1.0 / 120.0);
    p = p.mul_add(r, 1.0 / 24.0);
    p = p.mul_add(r, 1.0 / 6.0);
    p = p.mul_add(r, 0.5);
    p = p.mul_add(r, 1.0);
    p = p.mul_add(r, 1.0);
    let nbits = shifted.to_bits().wrapping_sub(MAGIC.to_bits());
    let scale = f64::from_bits(nbits.wrapping_add(1023) << 52);
    if underflow { 0.0 } else { p * scale }
}

/// ARD squared-exponential kernel with signal deviation `σ_f` and one length-scale `ℓ_d` per
/// input dimension.
#[derive(Debug, Clone, PartialEq)]
pub struct SeArd {
    sigma_f: f64,
    lengthscales: Vec<f64>,
    /// `1/ℓ_d²`, cached.
    inv_ls2: Vec<f64>,
}

fn check_positive(name: impl FnOnce() -> String, value: f64) -> Result<(), GpError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(GpError::InvalidHyper { name: name(), value })
    }
}

impl SeArd {
    /// Creates the kernel; `σ_f` and every `ℓ_d` must be positive and finite, and there must be
    /// at least one length-scale.
    pub fn new(sigma_f: f64, lengthscales: Vec<f64>) -> Result<Self, GpError> {
        check_positive(|| "sigma_f".into(), sigma_f)?;
        if lengthscales.is_empty() {
            return Err(GpError::EmptyInput { what: "lengthscales" });
        }
        for (d, &l) in lengthscales.iter().enumerate() {
            check_positive(|| format!("lengthscale[{d}]"), l)?;
        }
        let inv_ls2 = lengthscales.iter().map(|l| 1.0 / (l * l)).collect();
        Ok(Self { sigma_f, lengthscales, inv_ls2 })
    }

    /// Input dimension `D`.
    pub fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// Signal deviation `σ_f`.
    pub fn sigma_f(&self) -> f64 {
        self.sigma_f
    }

    /// Signal variance `σ_f² = k(x, x)`.
    pub fn variance(&self) -> f64 {
        self.sigma_f * self.sigma_f
    }

    /// Length-scales `ℓ_1..ℓ_D`.
    pub fn lengthscales(&self) -> &[f64] {
        &self.lengthscales
    }

    /// Scaled squared distance `(a − b)ᵀ M (a − b)`. Panics only on a length mismatch between
    /// `a`, `b` and the kernel (a programming error; the GP checks lengths beforehand).
    #[inline(always)]
    pub fn sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        assert!(a.len() == self.dim() && b.len() == self.dim(), "SeArd: input length mismatch");
        a.iter()
            .zip(b)
            .zip(&self.inv_ls2)
            .map(|((&ai, &bi), &w)| {
                let r = ai - bi;
                r * r * w
            })
            .sum()
    }

    /// `k(a, b)` (Eq. 2).
    #[inline]
    pub fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        self.variance() * (-0.5 * self.sq_dist(a, b)).exp()
    }

    /// Fills the `n × n` Gram matrix `K_ij = k(x_i, x_j)` of the row-major points `xs`
    /// (`n = xs.len() / D`) into `out`, which must be `n × n`. Both triangles are written.
    pub fn gram_into(&self, xs: &[f64], mut out: MatMut<'_, f64>) {
        let d = self.dim();
        let n = xs.len() / d;
        assert!(out.nrows() == n && out.ncols() == n, "gram_into: output must be n × n");
        let s2 = self.variance();
        let mut col = vec![0.0; n];
        for j in 0..n {
            let xj = &xs[j * d..(j + 1) * d];
            let c = &mut col[j + 1..];
            for (ci, xi) in c.iter_mut().zip(xs[(j + 1) * d..].chunks_exact(d)) {
                *ci = -0.5 * self.sq_dist(xi, xj);
            }
            for v in c.iter_mut() {
                *v = s2 * exp_nonpositive(*v);
            }
            out[(j, j)] = s2;
            for (i, &v) in c.iter().enumerate() {
                out[(j + 1 + i, j)] = v;
                out[(j, j + 1 + i)] = v;
            }
        }
    }

    /// Like [`SeArd::gram_into`] but forms the squared distances with one GEMM,
    /// `‖z_i − z_j‖² = ‖z_i‖² + ‖z_j‖² − 2 z_iᵀz_j` on centred, scaled inputs `z = (x − x̄)/ℓ`
    /// (clamped at 0; the diagonal is exact). About 10× faster at D = 22; the expansion costs
    /// an absolute error of ~1e-16·‖z‖² in the exponent. Used inside hyper-parameter fitting.
    pub fn gram_into_fast(&self, xs: &[f64], mut out: MatMut<'_, f64>) {
        let d = self.dim();
        let n = xs.len() / d;
        assert!(out.nrows() == n && out.ncols() == n, "gram_into_fast: output must be n × n");
        if n == 0 {
            return;
        }
        let mut mean = vec![0.0; d];
        for row in xs.chunks_exact(d) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let inv_l: Vec<f64> = self.lengthscales.iter().map(|l| 1.0 / l).collect();
        let z = faer::Mat::<f64>::from_fn(n, d, |i, k| (xs[i * d + k] - mean[k]) * inv_l[k]);
        let norms: Vec<f64> = (0..n).map(|i| (0..d).map(|k| z[(i, k)] * z[(i, k)]).sum()).collect();
        faer::linalg::matmul::matmul(out.rb_mut(), faer::Accum::Replace, z.as_ref(), z.transpose(), 1.0, faer::Par::Seq);
        let s2 = self.variance();
        // The lower triangle column by column (contiguous), then the upper one by a tiled
        // transpose: the same values as writing both at once, without a strided write per entry.
        for j in 0..n {
            for i in (j + 1)..n {
                let r2 = (norms[i] + norms[j] - 2.0 * out[(i, j)]).max(0.0);
                out[(i, j)] = s2 * exp_nonpositive(-0.5 * r2);
            }
            out[(j, j)] = s2;
        }
        const TILE: usize = 32;
        for jb in (0..n).step_by(TILE) {
            for ib in (jb..n).step_by(TILE) {
                for j in jb..(jb + TILE).min(n) {
                    for i in ib.max(j + 1)..(ib + TILE).min(n) {
                        out[(j, i)] = out[(i, j)];
                    }
                }
            }
        }
    }

    /// Cross-covariance vector `k_* = [k(x_1, x_*), …, k(x_n, x_*)]` (Eq. 3) into `out`
    /// (`out.len() == xs.len() / D`).
    pub fn cross_into(&self, xs: &[f64], x_star: &[f64], out: &mut [f64]) {
        let d = self.dim();
        assert!(out.len() * d == xs.len(), "cross_into: output length must be n");
        for (o, xi) in out.iter_mut().zip(xs.chunks_exact(d)) {
            *o = self.eval(xi, x_star);
        }
    }

    /// Cross-covariance matrix `K_ij = k(a_i, b_j)` between row-major point sets `a` (`n_a`
    /// points) and `b` (`n_b` points), into `out` of shape `n_a × n_b`.
    pub fn cross_matrix_into(&self, a: &[f64], b: &[f64], mut out: MatMut<'_, f64>) {
        let d = self.dim();
        let (na, nb) = (a.len() / d, b.len() / d);
        assert!(out.nrows() == na && out.ncols() == nb, "cross_matrix_into: shape");
        for j in 0..nb {
            let bj = &b[j * d..(j + 1) * d];
            for i in 0..na {
                out[(i, j)] = self.eval(&a[i * d..(i + 1) * d], bj);
            }
        }
    }

    /// `k(a, b)` and its gradient with respect to `(log σ_f, log ℓ_1, …, log ℓ_D)` written into
    /// `grad` (length `D + 1`):
    /// `∂k/∂log σ_f = 2k`, `∂k/∂log ℓ_d = k (a_d − b_d)² / ℓ_d²`.
    pub fn eval_with_grad(&self, a: &[f64], b: &[f64], grad: &mut [f64]) -> f64 {
        let d = self.dim();
        assert!(grad.len() == d + 1, "eval_with_grad: grad must have length D + 1");
        let k = self.eval(a, b);
        grad[0] = 2.0 * k;
        for dd in 0..d {
            let r = a[dd] - b[dd];
            grad[dd + 1] = k * r * r * self.inv_ls2[dd];
        }
        k
    }

    /// `1/ℓ_d²` for every dimension.
    pub fn inv_lengthscales_sq(&self) -> &[f64] {
        &self.inv_ls2
    }
}

#[cfg(test)]
mod tests {
    use super::{exp_nonpositive, exp_nonpositive_fma};

    #[test]
    fn fast_exp_is_accurate() {
        for f in [exp_nonpositive as fn(f64) -> f64, exp_nonpositive_fma] {
            let mut worst: f64 = 0.0;
            let mut x = 0.0;
            while x > -700.0 {
                let (a, b) = (f(x), x.exp());
                worst = worst.max(((a - b) / b).abs());
                x -= 0.0137;
            }
            assert!(worst < 5e-16, "worst relative error {worst}");
            assert_eq!(f(0.0), 1.0);
            assert_eq!(f(-800.0), 0.0);
            assert_eq!(f(f64::NEG_INFINITY), 0.0);
        }
    }
}
