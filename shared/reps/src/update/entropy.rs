//! Optional entropy bound `max_entropy_decrease` γ (as the entropy constraint of MORE,
//! Abdolmaleki et al. 2015, here applied to the weighted-ML fit).
//!
//! With ΔH = H(π_new) − H(π_old) = ½ (ln det Σ_new − ln det Σ_old), if ΔH < −γ the fitted
//! Σ_new is scaled by c = exp(2 (−γ − ΔH) / D_ω), which raises ΔH by exactly ½ D_ω ln c, so
//! ΔH = −γ, and keeps the fitted shape (eigenvectors and eigenvalue ratios); W is unchanged.
//! The spread then shrinks by at most the factor e^{−γ/D_ω} per update on average over the
//! directions, so REPS cannot converge faster than a fixed entropy schedule.

use crate::features::FeatureMap;
use crate::linalg::{cholesky_in_place, log_det_from_chol};
use crate::policy::LinearGaussianPolicy;

/// Scales `cov` (D_ω × D_ω) up to ΔH = −γ if it lost more entropy than γ against `previous`.
/// Returns whether it did. Inactive without γ or a previous policy, or if `cov` is not
/// positive definite (the floors then repair it).
pub(super) fn bound_entropy_decrease<F: FeatureMap>(
    max_entropy_decrease: Option<f64>,
    previous: Option<&LinearGaussianPolicy<F>>,
    cov: &mut [f64],
    dw: usize,
) -> bool {
    let mut entropy_active = false;
    if let (Some(gamma), Some(prev)) = (max_entropy_decrease, previous) {
        let mut l = cov.to_vec();
        if cholesky_in_place(&mut l, dw) {
            let dh = 0.5 * (log_det_from_chol(&l, dw) - log_det_from_chol(prev.cholesky(), dw));
            if dh < -gamma {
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
