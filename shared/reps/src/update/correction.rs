//! Bias correction c of the weighted residual covariance, Σ_ω = S / c with
//! S = Σ_i d_i r_i r_iᵀ, r_i = ω_i − Wᵀψ_i ([`CovarianceCorrection`]):
//!
//! * `None`: c = 1.
//! * `Weights`: the classic reliability-weights factor c = 1 − Σ d_i².
//! * `Leverage` (default): also accounts for the F fitted mean parameters,
//!   c = E[Σ d_i r_i²]/σ² = 1 − 2 tr(G_λ⁻¹G₂) + tr(G_λ⁻¹G₂G_λ⁻¹G) with G = ΨᵀDΨ, G₂ = ΨᵀD²Ψ and
//!   G_λ the ridge-regularised G. This reduces to 1 − Σ d_i² for a bias-only policy and to
//!   (N − F)/N for uniform weights.
//!
//! The caller clamps c at ≥ 1/N. The plain weighted covariance under-estimates the spread when
//! the effective sample size is not much larger than F, which is one cause of REPS' premature
//! convergence.

use crate::linalg::chol_solve_multi;

use super::CovarianceCorrection;
use super::workspace::MlScratch;

/// The factor c for normalised weights `d`; `n_cov`, `cov_scale`: the samples and weight
/// renormalisation of the residual covariance; `s` holds G, G₂ and the factor of G_λ (F × F).
pub(super) fn correction_factor(
    kind: CovarianceCorrection,
    d: &[f64],
    n_cov: usize,
    cov_scale: f64,
    f: usize,
    s: &mut MlScratch,
) -> f64 {
    match kind {
        CovarianceCorrection::None => 1.0,
        CovarianceCorrection::Weights => 1.0 - d[..n_cov].iter().map(|x| (x * cov_scale).powi(2)).sum::<f64>(),
        CovarianceCorrection::Leverage => {
            // X = G_λ⁻¹ G₂, Y = G_λ⁻¹ G; c = 1 − 2 tr X + tr(X Y).
            s.x.clone_from(&s.gram2);
            chol_solve_multi(&s.gram_l, f, &mut s.x, f);
            s.y.clone_from(&s.gram);
            chol_solve_multi(&s.gram_l, f, &mut s.y, f);
            let t1: f64 = (0..f).map(|j| s.x[j * f + j]).sum();
            let mut t2 = 0.0;
            for j in 0..f {
                for l in 0..f {
                    t2 += s.x[j * f + l] * s.y[l * f + j];
                }
            }
            1.0 - 2.0 * t1 + t2
        }
    }
}
