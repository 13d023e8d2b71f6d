//! Centring and whitening of the value features φ(s) of the dual.
//!
//! With [`super::ValueFeatures::PolicyFeatures`] φ(s) is the policy's ψ(s) without the bias (a
//! constant feature is redundant with the normalisation constraint: the dual is invariant to
//! adding a constant to it, so its Hessian would be singular). φ̃_i = φ(s_i) − φ̂ and, with
//! (1/N) Σ φ̃_i φ̃_iᵀ = V Λ Vᵀ, the dual is minimised over u with ν = V Λ^{−1/2} u, keeping only
//! the eigen-directions with λ > 1e-10 λ_max (the numerical rank: SE features with wide
//! bandwidths are nearly collinear, and without this the Newton iterations crawl along
//! near-null directions). Dropped directions are features (numerically) constant on the data.

use crate::error::{RepsError, Result};

use super::workspace::RepsWorkspace;

/// Centred value features φ̃_i = ψ_i[1..=k] − mean (written to `ws.phi_c`, N × k) from the
/// design `ws.psi` (N × F, bias first).
pub(super) fn centre_value_features(n: usize, f: usize, k: usize, ws: &mut RepsWorkspace) {
    ws.phi_c.resize(n * k, 0.0);
    if k > 0 {
        let mut mean = vec![0.0; k];
        for row in ws.psi.chunks_exact(f).take(n) {
            for (m, &x) in mean.iter_mut().zip(&row[1..=k]) {
                *m += x;
            }
        }
        for m in &mut mean {
            *m /= n as f64;
        }
        for (out, row) in ws.phi_c.chunks_exact_mut(k).zip(ws.psi.chunks_exact(f)) {
            for ((o, &x), &m) in out.iter_mut().zip(&row[1..=k]).zip(&mean) {
                *o = x - m;
            }
        }
    }
}

/// Relative eigenvalue threshold of the value-feature whitening (numerical rank).
const WHITEN_REL: f64 = 1e-10;

/// Whitens the centred value features: with C = (1/N) Σ φ̃_i φ̃_iᵀ = V Λ Vᵀ, keeps the
/// eigen-directions with λ > 1e-10 λ_max, T = V_kept Λ_kept^{−1/2}, z_i = Tᵀ φ̃_i.
/// Returns the number kw of kept directions.
pub(super) fn whiten_value_features(n: usize, k: usize, ws: &mut RepsWorkspace) -> Result<usize> {
    ws.phi.clear();
    ws.transform.clear();
    ws.kept_eigenvalues.clear();
    if k == 0 {
        return Ok(0);
    }
    let mut c = vec![0.0; k * k];
    second_moment(&ws.phi_c, k, &mut c);
    let inv_n = 1.0 / n as f64;
    let mat = faer::Mat::<f64>::from_fn(k, k, |a, b| {
        let (i, j) = if a >= b { (a, b) } else { (b, a) };
        c[i * k + j] * inv_n
    });
    let evd = mat
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| RepsError::Eigen { what: "value-feature whitening" })?;
    let lam = evd.S().column_vector();
    let u = evd.U();
    let lmax = (0..k).fold(0.0f64, |m, j| m.max(lam[j]));
    if !(lmax > 1e-300) || !lmax.is_finite() {
        return Ok(0);
    }
    let kept: Vec<usize> = (0..k).filter(|&j| lam[j] > WHITEN_REL * lmax).collect();
    let kw = kept.len();
    ws.transform.resize(k * kw, 0.0);
    ws.kept_eigenvalues.extend(kept.iter().map(|&j| lam[j]));
    for a in 0..k {
        for (jj, &j) in kept.iter().enumerate() {
            ws.transform[a * kw + jj] = u[(a, j)] / lam[j].sqrt();
        }
    }
    ws.phi.resize(n * kw, 0.0);
    if ws.n_groups > 0 && kw > 0 {
        // Grouped (super::reps_update_grouped): the rows of a group are equal, so each group's
        // z is computed once (from its first sample) and copied (the same values).
        ws.g_phi.clear();
        ws.g_phi.resize(ws.n_groups * kw, 0.0);
        for (c, &i) in ws.group_first.iter().enumerate() {
            transform_rows(&ws.phi_c[i * k..(i + 1) * k], k, &ws.transform, kw, &mut ws.g_phi[c * kw..(c + 1) * kw]);
        }
        for (zrow, &g) in ws.phi.chunks_exact_mut(kw).zip(&ws.groups) {
            zrow.copy_from_slice(&ws.g_phi[g as usize * kw..(g as usize + 1) * kw]);
        }
    } else {
        transform_rows(&ws.phi_c, k, &ws.transform, kw, &mut ws.phi);
    }
    Ok(kw)
}

avx2_dispatch! {
    /// C = Σ_i φ̃_i φ̃_iᵀ (lower) over the rows of `phi_c` (k wide); AVX2 build of the same loop
    /// where the CPU has it (the same sums in the same order: bit-identical).
    fn second_moment(phi_c: &[f64], k: usize, c: &mut [f64]) => second_moment_generic;
}

#[inline(always)]
fn second_moment_generic(phi_c: &[f64], k: usize, c: &mut [f64]) {
    for row in phi_c.chunks_exact(k) {
        for a in 0..k {
            let ra = row[a];
            for (cv, &rb) in c[a * k..a * k + a + 1].iter_mut().zip(&row[..=a]) {
                *cv += ra * rb;
            }
        }
    }
}

avx2_dispatch! {
    /// z_i = Tᵀ φ̃_i for every row (k wide in, kw wide out); AVX2 dispatch as [`second_moment`].
    fn transform_rows(phi_c: &[f64], k: usize, transform: &[f64], kw: usize, phi: &mut [f64]) => transform_rows_generic;
}

#[inline(always)]
fn transform_rows_generic(phi_c: &[f64], k: usize, transform: &[f64], kw: usize, phi: &mut [f64]) {
    for (zrow, prow) in phi.chunks_exact_mut(kw).zip(phi_c.chunks_exact(k)) {
        zrow.fill(0.0);
        for (a, &pa) in prow.iter().enumerate() {
            for (z, &t) in zrow.iter_mut().zip(&transform[a * kw..(a + 1) * kw]) {
                *z += pa * t;
            }
        }
    }
}
