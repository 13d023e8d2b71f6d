//! Checks of the samples and the design matrices of an update: Ψ (N × F, ψ(s_i) per row, bias
//! first) and Ω (N × D_ω), both row-major in the workspace.

use crate::error::{RepsError, Result};
use crate::features::FeatureMap;

use super::Sample;
use super::workspace::RepsWorkspace;

pub(crate) fn validate_samples(samples: &[Sample], ds: usize, dw: usize) -> Result<()> {
    if samples.is_empty() {
        return Err(RepsError::NoSamples);
    }
    for (i, s) in samples.iter().enumerate() {
        if s.context.len() != ds {
            return Err(RepsError::DimensionMismatch { what: "sample context", expected: ds, got: s.context.len() });
        }
        if s.omega.len() != dw {
            return Err(RepsError::DimensionMismatch { what: "sample omega", expected: dw, got: s.omega.len() });
        }
        if let Some(v) = s.context.iter().chain(&s.omega).find(|v| !v.is_finite()) {
            return Err(RepsError::NonFinite { what: "sample context/omega", index: i, value: *v });
        }
        if !s.reward.is_finite() {
            return Err(RepsError::NonFinite { what: "sample reward", index: i, value: s.reward });
        }
    }
    Ok(())
}

/// Fills ws.psi (N × F) and ws.omega (N × D_ω).
pub(crate) fn fill_design<F: FeatureMap>(features: &F, samples: &[Sample], dw: usize, ws: &mut RepsWorkspace) {
    let f = features.n_features();
    let n = samples.len();
    ws.psi.resize(n * f, 0.0);
    ws.omega.resize(n * dw, 0.0);
    for (i, s) in samples.iter().enumerate() {
        features.eval_into(&s.context, &mut ws.psi[i * f..(i + 1) * f]);
        ws.omega[i * dw..(i + 1) * dw].copy_from_slice(&s.omega);
    }
}

/// Fills ws.psi from a given design `psi` (N × F, row-major, ψ(s_i) per row) and ws.omega
/// (N × D_ω); the caller checked `psi`'s length.
pub(crate) fn fill_design_given(psi: &[f64], samples: &[Sample], dw: usize, ws: &mut RepsWorkspace) {
    let n = samples.len();
    ws.psi.clear();
    ws.psi.extend_from_slice(psi);
    ws.omega.resize(n * dw, 0.0);
    for (i, s) in samples.iter().enumerate() {
        ws.omega[i * dw..(i + 1) * dw].copy_from_slice(&s.omega);
    }
}
