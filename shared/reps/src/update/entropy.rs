//! Optional entropy bound `max_entropy_decrease` γ (as the entropy constraint of MORE,
//! Abdolmaleki et al. 2015, here applied to the weighted-ML fit).
//!
//! With ΔH = H(π_new) − H(π_old) = ½ (ln det Σ_new − ln det Σ_old), if ΔH < −γ the fitted
//! Σ_new is scaled by c = exp(2 (−γ − ΔH) / D_ω), which raises ΔH by exactly ½ D_ω ln c, so
//! ΔH = −γ, and keeps the fitted shape (eigenvectors and eigenvalue ratios); W is unchanged.
//! The spread then shrinks by at most the factor e^{−γ/D_ω} per update on average over the
//! directions, so REPS cannot converge faster than a fixed entropy schedule.
//!
//! That uniform factor also inflates the directions the fit did not shrink (those the reward
//! does not select, such as the arm's null space), by c each time the bound is active; over
//! many updates their spread grows without limit. [`EntropyBoundShape::TowardsPrevious`]
//! restores the entropy instead along the segment Σ(t) = (1 − t) Σ_fit + t Σ_old, t ∈ [0, 1]:
//! ln det Σ(t) is concave in t with ΔH(0) < −γ and ΔH(1) = 0, so the least t with ΔH(t) = −γ
//! is found by bisection (to |Δt| ≤ 2⁻⁴⁰, on the side with ΔH ≥ −γ), and each direction's
//! variance lies between its fitted and its previous value (Σ(t) ⪯ max in the Loewner order
//! of the two ends' quadratic forms: vᵀΣ(t)v ≤ max(vᵀΣ_fit v, vᵀΣ_old v)).

use super::config::EntropyBoundShape;
use crate::features::FeatureMap;
use crate::linalg::{cholesky_in_place, log_det_from_chol};
use crate::policy::LinearGaussianPolicy;

/// Scales `cov` (D_ω × D_ω) up to ΔH = −γ if it lost more entropy than γ against `previous`.
/// Returns whether it did. Inactive without γ or a previous policy, or if `cov` is not
/// positive definite (the floors then repair it).
pub(super) fn bound_entropy_decrease<F: FeatureMap>(
    max_entropy_decrease: Option<f64>,
    shape: EntropyBoundShape,
    previous: Option<&LinearGaussianPolicy<F>>,
    cov: &mut [f64],
    dw: usize,
) -> bool {
    let mut entropy_active = false;
    if let (Some(gamma), Some(prev)) = (max_entropy_decrease, previous) {
        let mut l = cov.to_vec();
        if cholesky_in_place(&mut l, dw) {
            let old_log_det = log_det_from_chol(prev.cholesky(), dw);
            let dh = 0.5 * (log_det_from_chol(&l, dw) - old_log_det);
            if dh < -gamma && shape == EntropyBoundShape::TowardsPrevious {
                let old = prev.covariance();
                let mix = |t: f64, out: &mut Vec<f64>| {
                    out.clear();
                    out.extend(cov.iter().zip(old).map(|(f, o)| (1.0 - t) * f + t * o));
                };
                // ΔH(t) ≥ −γ at `hi` always (ΔH(1) = 0); < −γ at `lo`.
                let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
                let mut m = Vec::with_capacity(cov.len());
                for _ in 0..40 {
                    let t = 0.5 * (lo + hi);
                    mix(t, &mut m);
                    let ok = cholesky_in_place(&mut m, dw) && 0.5 * (log_det_from_chol(&m, dw) - old_log_det) >= -gamma;
                    if ok { hi = t } else { lo = t }
                }
                mix(hi, &mut m);
                cov.copy_from_slice(&m);
                entropy_active = true;
            } else if dh < -gamma {
                let scale = (2.0 * (-gamma - dh) / dw as f64).exp();
                for v in cov.iter_mut() {
                    *v *= scale;
                }
                entropy_active = true;
            }
        }
    }
    entropy_active
}
