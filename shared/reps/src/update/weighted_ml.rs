//! Weighted maximum-likelihood policy update (after Eq. 16).
//!
//! With d_i = p_i (normalised, Σ d_i = 1), Ψ the N × F feature matrix and D = diag(d):
//!
//! W = (Ψᵀ D Ψ + λ J)⁻¹ Ψᵀ D Ω,  J = diag(0, 1, …, 1) (the bias is not shrunk),
//! Σ_ω = Σ_i d_i (ω_i − Wᵀψ_i)(ω_i − Wᵀψ_i)ᵀ / c,
//!
//! with c the bias correction of [`super::correction`]. G_λ = ΨᵀDΨ + λJ gets a jitter
//! 1e-12 · max diag (raised ×100 up to 12 times) until its Cholesky factorisation succeeds.
//! With `covariance_samples` = n only the first n samples enter the residual covariance (their
//! weights renormalised); W uses every sample. Then the entropy bound
//! ([`super::entropy`]) and the floors ([`super::floors`]) act on Σ_ω, in that order.

use crate::error::{RepsError, Result, check_finite, check_len};
use crate::features::FeatureMap;
use crate::linalg::{chol_solve_multi, cholesky_in_place, symmetrize_from_lower};
use crate::policy::LinearGaussianPolicy;

use super::config::RepsConfig;
use super::correction::correction_factor;
use super::entropy::bound_entropy_decrease;
use super::floors::apply_floors;
use super::samples::{fill_design, validate_samples};
use super::workspace::RepsWorkspace;
use super::{CovarianceCorrection, Sample};

/// Weighted maximum-likelihood fit of a linear-Gaussian policy (module docs): W by
/// ridge-regularised weighted least squares, Σ_ω the corrected weighted residual covariance with
/// the floors of `cfg` (`min_covariance_fraction` applies only if `previous` is given).
///
/// `weights` are non-negative (normalised internally). With uniform weights this is the plain
/// ML fit used to initialise a policy from data.
pub fn fit_weighted_ml<F: FeatureMap + Clone>(
    features: &F,
    samples: &[Sample],
    weights: &[f64],
    cfg: &RepsConfig,
    previous: Option<&LinearGaussianPolicy<F>>,
) -> Result<LinearGaussianPolicy<F>> {
    cfg.validate()?;
    let dw = match samples.first() {
        Some(s) => s.omega.len(),
        None => return Err(RepsError::NoSamples),
    };
    if dw == 0 {
        return Err(RepsError::InvalidParameter { what: "omega", reason: "dimension 0".into() });
    }
    validate_samples(samples, features.context_dim(), dw)?;
    check_len("weights", samples.len(), weights.len())?;
    check_finite("weights", weights)?;
    if let Some(p) = previous {
        check_len("previous policy omega dimension", dw, p.omega_dim())?;
    }
    let total: f64 = weights.iter().sum();
    if weights.iter().any(|&w| w < 0.0) || !(total > 0.0) {
        return Err(RepsError::InvalidParameter {
            what: "weights",
            reason: "must be non-negative with a positive sum".into(),
        });
    }
    let w: Vec<f64> = weights.iter().map(|w| w / total).collect();
    let mut ws = RepsWorkspace::new();
    fill_design(features, samples, dw, &mut ws);
    let (policy, _, _, _) = weighted_ml_core(features, samples.len(), dw, &w, cfg, previous, &mut ws)?;
    Ok(policy)
}

/// Weighted ML on ws.psi / ws.omega with normalised weights `d`.
/// Returns (policy, correction c, floor active, entropy bound active).
pub(super) fn weighted_ml_core<F: FeatureMap + Clone>(
    features: &F,
    n: usize,
    dw: usize,
    d: &[f64],
    cfg: &RepsConfig,
    previous: Option<&LinearGaussianPolicy<F>>,
    ws: &mut RepsWorkspace,
) -> Result<(LinearGaussianPolicy<F>, f64, bool, bool)> {
    let f = features.n_features();
    let psi = &ws.psi;
    let om = &ws.omega;
    let s = &mut ws.ml;
    s.gram.clear();
    s.gram.resize(f * f, 0.0);
    s.w.clear();
    s.w.resize(f * dw, 0.0);
    let need_g2 = cfg.covariance_correction == CovarianceCorrection::Leverage;
    s.gram2.clear();
    s.gram2.resize(if need_g2 { f * f } else { 0 }, 0.0);
    // G = Σ d ψψᵀ (lower), B = Σ d ψ ωᵀ, G₂ = Σ d² ψψᵀ.
    accumulate_moments(Moments { psi, om, d, n, f, dw, need_g2 }, &mut s.gram, &mut s.gram2, &mut s.w);
    symmetrize_from_lower(&mut s.gram, f);
    if need_g2 {
        symmetrize_from_lower(&mut s.gram2, f);
    }
    // G_λ = G + λ J + jitter I, factorised.
    let maxdiag = (0..f).fold(0.0f64, |m, j| m.max(s.gram[j * f + j]));
    let mut jitter = 1e-12 * maxdiag.max(1e-300);
    let mut ok = false;
    s.gram_l.resize(f * f, 0.0);
    for _ in 0..12 {
        s.gram_l.copy_from_slice(&s.gram);
        for j in 0..f {
            s.gram_l[j * f + j] += jitter + if j > 0 { cfg.ridge } else { 0.0 };
        }
        if cholesky_in_place(&mut s.gram_l, f) {
            ok = true;
            break;
        }
        jitter *= 100.0;
    }
    if !ok {
        return Err(RepsError::NotPositiveDefinite { what: "weighted feature Gram matrix" });
    }
    chol_solve_multi(&s.gram_l, f, &mut s.w, dw);

    // Residual covariance S = Σ d r rᵀ (over the first `covariance_samples` with d renormalised).
    let mut cov = vec![0.0; dw * dw];
    s.res.resize(dw, 0.0);
    let n_cov = cfg.covariance_samples.map_or(n, |m| m.min(n));
    let cov_total: f64 = d[..n_cov].iter().sum();
    let (n_cov, cov_scale) = if n_cov < n && cov_total > 1e-300 { (n_cov, 1.0 / cov_total) } else { (n, 1.0) };
    accumulate_residual_cov(Moments { psi, om, d: &d[..n_cov], n: n_cov, f, dw, need_g2: false }, cov_scale, &s.w, &mut s.res, &mut cov);
    symmetrize_from_lower(&mut cov, dw);

    let c = correction_factor(cfg.covariance_correction, d, n_cov, cov_scale, f, s);
    let c = if c.is_finite() { c.max(1.0 / n as f64) } else { 1.0 };
    for v in &mut cov {
        *v /= c;
    }

    let entropy_active = bound_entropy_decrease(cfg.max_entropy_decrease, cfg.entropy_bound_shape, previous, &mut cov, dw);

    let floor_active = apply_floors(cfg, previous, &mut cov, dw)?;

    let policy = LinearGaussianPolicy::from_parts(features.clone(), s.w.clone(), cov)?;
    Ok((policy, c, floor_active, entropy_active))
}

/// The inputs of the accumulations of [`weighted_ml_core`]: design ψ (N × F), ω (N × D_ω),
/// weights d, and whether G₂ is needed.
#[derive(Clone, Copy)]
struct Moments<'a> {
    psi: &'a [f64],
    om: &'a [f64],
    d: &'a [f64],
    n: usize,
    f: usize,
    dw: usize,
    need_g2: bool,
}

avx2_dispatch! {
    /// G = Σ d ψψᵀ (lower), B = Σ d ψ ωᵀ (in `b`, F × D_ω), G₂ = Σ d² ψψᵀ (lower), samples with
    /// d_i = 0 skipped; dispatched to an AVX2 build of the same loops where the CPU has it (every
    /// entry the same sum in the same order: bit-identical).
    fn accumulate_moments(m: Moments<'_>, gram: &mut [f64], gram2: &mut [f64], b: &mut [f64]) => accumulate_moments_generic;
}

#[inline(always)]
fn accumulate_moments_generic(m: Moments<'_>, gram: &mut [f64], gram2: &mut [f64], b: &mut [f64]) {
    let Moments { psi, om, d, n, f, dw, need_g2 } = m;
    for i in 0..n {
        let di = d[i];
        if di == 0.0 {
            continue;
        }
        let row = &psi[i * f..(i + 1) * f];
        let oi = &om[i * dw..(i + 1) * dw];
        for j in 0..f {
            let dj = di * row[j];
            for (g, &x) in gram[j * f..j * f + j + 1].iter_mut().zip(&row[..=j]) {
                *g += dj * x;
            }
            if need_g2 {
                let dj2 = dj * di;
                for (g, &x) in gram2[j * f..j * f + j + 1].iter_mut().zip(&row[..=j]) {
                    *g += dj2 * x;
                }
            }
            for (bv, &o) in b[j * dw..(j + 1) * dw].iter_mut().zip(oi) {
                *bv += dj * o;
            }
        }
    }
}

avx2_dispatch! {
    /// S = Σ_i (d_i · scale) r_i r_iᵀ (lower), r_i = ω_i − Wᵀψ_i, over the `m.n` samples given;
    /// AVX2 dispatch as [`accumulate_moments`] (bit-identical).
    fn accumulate_residual_cov(m: Moments<'_>, scale: f64, w: &[f64], res: &mut [f64], cov: &mut [f64]) => accumulate_residual_cov_generic;
}

#[inline(always)]
fn accumulate_residual_cov_generic(m: Moments<'_>, scale: f64, w: &[f64], res: &mut [f64], cov: &mut [f64]) {
    let Moments { psi, om, d, n, f, dw, .. } = m;
    for i in 0..n {
        let di = d[i] * scale;
        if di == 0.0 {
            continue;
        }
        let row = &psi[i * f..(i + 1) * f];
        res.copy_from_slice(&om[i * dw..(i + 1) * dw]);
        for (wr, &p) in w.chunks_exact(dw).zip(row) {
            for (r, &wv) in res.iter_mut().zip(wr) {
                *r -= p * wv;
            }
        }
        for a in 0..dw {
            let da = di * res[a];
            for bb in 0..=a {
                cov[a * dw + bb] += da * res[bb];
            }
        }
    }
}
