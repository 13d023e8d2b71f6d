//! The covariance floors, both in the Loewner order: eigenvalues raised in a whitened metric,
//! so Σ_ω stays positive definite and directions already above the floor are untouched.
//!
//! 1. optional `min_covariance_fraction` α: Σ_new ⪰ α Σ_old, i.e. no direction's variance
//!    shrinks by more than the factor α in one update (guards against collapse of the spread
//!    when the reward model is noisy or the effective sample size small);
//! 2. `min_variance` v: Σ_new ⪰ diag(v);
//! 3. optional `max_variance` u (a ceiling, applied last): Σ_new ⪯ diag(u), eigenvalues
//!    lowered in the metric of diag(u) — no direction explores more than u allows.

use crate::error::Result;
use crate::features::FeatureMap;
use crate::linalg::{ceil_covariance, floor_covariance};
use crate::policy::LinearGaussianPolicy;

use super::config::RepsConfig;

/// Applies the floors of `cfg` to `cov` (α only with a previous policy). Returns whether one
/// raised it.
pub(super) fn apply_floors<F: FeatureMap>(
    cfg: &RepsConfig,
    previous: Option<&LinearGaussianPolicy<F>>,
    cov: &mut [f64],
    dw: usize,
) -> Result<bool> {
    let mut floor_active = false;
    if let (Some(alpha), Some(prev)) = (cfg.min_covariance_fraction, previous) {
        let sa = alpha.sqrt();
        let l: Vec<f64> = prev.cholesky().iter().map(|x| x * sa).collect();
        floor_active |= floor_covariance(cov, &l, dw)?;
    }
    let minv = cfg.min_variance_for(dw)?;
    let mut l = vec![0.0; dw * dw];
    for j in 0..dw {
        l[j * dw + j] = minv[j].sqrt();
    }
    floor_active |= floor_covariance(cov, &l, dw)?;
    if let Some(maxv) = cfg.max_variance_for(dw)? {
        for j in 0..dw {
            l[j * dw + j] = maxv[j].sqrt();
        }
        floor_active |= ceil_covariance(cov, &l, dw)?;
    }
    Ok(floor_active)
}
