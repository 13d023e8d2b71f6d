//! The inner problem: min_ν g(η, ν) at fixed η, in the whitened value features.
//!
//! In the whitened coordinates u (ν = T u, [`super::whiten`]) the gradient is −m with
//! m = Σ_i p_i z_i and the Hessian H = (1/η)(Σ_i p_i z_i z_iᵀ − m mᵀ) = (1/η) Cov_p[z]. A damped
//! Newton method (H + μI, μ raised ×100 until the Cholesky factorisation succeeds) with Armijo
//! back-tracking (c₁ = 1e-4, halving) runs until max_k |m_k| ≤ `inner_tolerance` (z has unit
//! variance under q, so the tolerance means the same for any features), or the predicted
//! decrease reaches the round-off of g; then at most three full Newton steps are taken and the
//! gradient test decides. As η → 0 the problem becomes a linear program and Newton stops early;
//! the outer search ([`super::temperature`]) copes with that.

use crate::linalg::{chol_solve_multi, cholesky_in_place};

use super::dual::{Eval, eval_weights, feature_mean};
use super::workspace::RepsWorkspace;

/// Minimises the dual over the whitened ν (u, with ν = T u) at fixed η (damped Newton, analytic
/// Hessian, Armijo line search), starting from `ws.nu`. Leaves u, a, p of the minimiser in the
/// workspace.
pub(super) fn solve_inner(eta: f64, k: usize, tol: f64, max_iter: usize, ws: &mut RepsWorkspace) -> (Eval, usize) {
    if ws.n_groups > 0 && k > 0 {
        return solve_inner_grouped(eta, k, tol, max_iter, ws);
    }
    solve_inner_samples(eta, k, tol, max_iter, ws)
}

/// The grouped inner problem ([`super::reps_update_grouped`]): the same Newton iterations on
/// the M groups as pseudo-samples with rewards ρ_c(η) = η ln Σ_{i∈c} exp(r_i/η) and features
/// z_c (their f differs from the samples' by the constant η ln(M/N), which no step or test
/// depends on beyond round-off), then a, p, f and KL of the solution over the samples.
fn solve_inner_grouped(eta: f64, k: usize, tol: f64, max_iter: usize, ws: &mut RepsWorkspace) -> (Eval, usize) {
    group_rewards(eta, ws);
    swap_group_data(ws);
    let (_, iters) = solve_inner_samples(eta, k, tol, max_iter, ws);
    swap_group_data(ws);
    let ev = eval_weights(eta, &ws.nu, &ws.r, &ws.phi_t, &mut ws.a, &mut ws.p);
    (ev, iters)
}

/// Exchanges the samples' r, z (rows and columns) with the groups' ρ, z_c.
fn swap_group_data(ws: &mut RepsWorkspace) {
    std::mem::swap(&mut ws.r, &mut ws.g_rho);
    std::mem::swap(&mut ws.phi, &mut ws.g_phi);
    std::mem::swap(&mut ws.phi_t, &mut ws.g_phi_t);
}

/// ρ_c = m_c + η ln Σ_{i∈c} exp((r_i − m_c)/η), m_c = max_{i∈c} r_i (into `ws.g_rho`).
fn group_rewards(eta: f64, ws: &mut RepsWorkspace) {
    let (groups, r) = (&ws.groups, &ws.r);
    ws.g_max.fill(f64::NEG_INFINITY);
    for (&g, &ri) in groups.iter().zip(r) {
        let m = &mut ws.g_max[g as usize];
        *m = m.max(ri);
    }
    ws.g_p.fill(0.0);
    let inv_eta = 1.0 / eta;
    // x_i = (r_i − m_c)/η into `a`, exp(x_i) into `p` (both scratch here: the solve after
    // this overwrites them), then the sums per group.
    let n = r.len();
    let (x, e) = (&mut ws.a[..n], &mut ws.p[..n]);
    for ((xi, &g), &ri) in x.iter_mut().zip(groups).zip(r) {
        *xi = (ri - ws.g_max[g as usize]) * inv_eta;
    }
    exp_slice(x, e);
    for (&g, &ei) in groups.iter().zip(e.iter()) {
        ws.g_p[g as usize] += ei;
    }
    for ((rho, &m), &s) in ws.g_rho.iter_mut().zip(&ws.g_max).zip(&ws.g_p) {
        *rho = m + eta * s.ln();
    }
}

/// `e[i] = exp(x[i])`: libm's values, by [`super::exp::exp_block_fma`] where the CPU has FMA
/// and AVX2 (bit-identical to libm there), else libm.
fn exp_slice(x: &[f64], e: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for.
        unsafe { exp_slice_fma(x, e) };
        return;
    }
    for (ei, xi) in e.iter_mut().zip(x) {
        *ei = xi.exp();
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exp_slice_fma(x: &[f64], e: &mut [f64]) {
    super::exp::exp_block_fma(x, e);
}

/// [`solve_inner`] over the samples (or, swapped in, the groups) in the workspace.
fn solve_inner_samples(eta: f64, k: usize, tol: f64, max_iter: usize, ws: &mut RepsWorkspace) -> (Eval, usize) {
    let mut ev = eval_weights(eta, &ws.nu, &ws.r, &ws.phi_t, &mut ws.a, &mut ws.p);
    if k == 0 {
        return (ev, 0);
    }
    let mut iters = 0;
    let mut tiny_steps = 0;
    for _ in 0..max_iter {
        let n = ws.r.len();
        feature_mean(&ws.p[..n], &ws.phi, k, &mut ws.grad);
        let gmax = ws.grad.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if gmax <= tol {
            break;
        }
        iters += 1;
        // H = (1/η)(Σ p_i z_i z_iᵀ − m mᵀ), lower triangle. (Plain loops: a faer GEMM here
        // leaves AVX-512 state dirty and makes the following libm `exp` calls several times
        // slower on this machine.)
        accumulate_hessian(&mut ws.hess[..k * k], &ws.phi, &ws.p[..n], k);
        let h = &mut ws.hess;
        let inv_eta = 1.0 / eta;
        let mut tr = 0.0;
        for j in 0..k {
            for l in 0..=j {
                h[j * k + l] = (h[j * k + l] - ws.grad[j] * ws.grad[l]) * inv_eta;
            }
            tr += h[j * k + j];
        }
        // Damped Cholesky: H + μ I.
        let mut mu = 1e-12 * (tr / k as f64).max(1e-300);
        let mut ok = false;
        for _ in 0..30 {
            ws.step.copy_from_slice(&ws.hess[..k * k]);
            for j in 0..k {
                ws.step[j * k + j] += mu;
            }
            if cholesky_in_place(&mut ws.step[..k * k], k) {
                ok = true;
                break;
            }
            mu *= 100.0;
        }
        if !ok {
            break;
        }
        // Newton direction Δ = (H + μI)⁻¹ m.
        ws.dir.copy_from_slice(&ws.grad);
        chol_solve_multi(&ws.step[..k * k], k, &mut ws.dir, 1);
        let dir_deriv: f64 = -ws.grad.iter().zip(&ws.dir).map(|(a, b)| a * b).sum::<f64>();
        if !(dir_deriv < 0.0) {
            break;
        }
        if -dir_deriv <= 1e-12 * (1.0 + ev.f.abs()) {
            // Quadratic regime: the predicted decrease is below the round-off of f, so Armijo
            // cannot judge the step; take the full Newton step (a few times at most) and let the
            // gradient test decide.
            tiny_steps += 1;
            if tiny_steps > 3 {
                break;
            }
            for j in 0..k {
                ws.nu[j] += ws.dir[j];
            }
            ev = eval_weights(eta, &ws.nu, &ws.r, &ws.phi_t, &mut ws.a, &mut ws.p);
            continue;
        }
        let mut alpha = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            for j in 0..k {
                ws.nu_trial[j] = ws.nu[j] + alpha * ws.dir[j];
            }
            let tev = eval_weights(eta, &ws.nu_trial, &ws.r, &ws.phi_t, &mut ws.a, &mut ws.p_trial);
            if tev.f <= ev.f + 1e-4 * alpha * dir_deriv {
                ev = tev;
                std::mem::swap(&mut ws.nu, &mut ws.nu_trial);
                std::mem::swap(&mut ws.p, &mut ws.p_trial);
                accepted = true;
                break;
            }
            alpha *= 0.5;
        }
        if !accepted {
            // No decrease beyond round-off: restore a/p consistent with ν and stop.
            ev = eval_weights(eta, &ws.nu, &ws.r, &ws.phi_t, &mut ws.a, &mut ws.p);
            break;
        }
    }
    (ev, iters)
}

/// H ← Σ_i p_i z_i z_iᵀ over the rows z_i of `phi` (k wide), lower triangle (the upper
/// triangle is not used by the caller). Every entry is the same sum in the same order as a
/// scalar triangular loop's (`h_jl += (p_i z_ij) z_il` over i, separate multiply and add, no
/// fused multiply-add, samples with p_i < 1e-300 skipped), so the result is bit-identical to it
/// on any CPU. With AVX-512 and k ≤ 16 the k(k+1)/2 entries are packed into ⌈k(k+1)/16⌉ vector
/// accumulators held in registers across all samples ([`accumulate_hessian_packed`]); otherwise
/// whole rows, dispatched to an AVX2 build when the CPU has it.
pub(super) fn accumulate_hessian(hess: &mut [f64], phi: &[f64], p: &[f64], k: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if (1..=16).contains(&k) && std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has the feature the function is compiled for; k ≤ 16.
            return unsafe { packed::accumulate_hessian_packed(hess, phi, p, k) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: as above.
            return unsafe { accumulate_hessian_avx2(hess, phi, p, k) };
        }
    }
    accumulate_hessian_generic(hess, phi, p, k)
}

#[inline(always)]
fn accumulate_hessian_generic(hess: &mut [f64], phi: &[f64], p: &[f64], k: usize) {
    hess.fill(0.0);
    for (row, &pi) in phi.chunks_exact(k).zip(p) {
        if pi < 1e-300 {
            continue;
        }
        for (j, hrow) in hess.chunks_exact_mut(k).enumerate() {
            let pj = pi * row[j];
            for (hv, &x) in hrow.iter_mut().zip(row) {
                *hv += pj * x;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_hessian_avx2(hess: &mut [f64], phi: &[f64], p: &[f64], k: usize) {
    accumulate_hessian_generic(hess, phi, p, k)
}

/// The AVX-512 kernel: entry e of the packed lower triangle is (j_e, l_e) in row order; per
/// sample the row z_i (two registers, lanes 0–15) and p_i z_i are permuted into lanes
/// (`vpermt2pd`) so that one multiply and one add update eight entries at once.
#[cfg(target_arch = "x86_64")]
mod packed {
    use std::arch::x86_64::*;

    /// Most accumulators: k = 16 has 136 entries.
    const MAX_VECTORS: usize = 17;

    /// (j_e, l_e) lane indices of the packed lower triangle (padding lanes 0), `nv` vectors.
    fn lane_indices(k: usize) -> ([[i64; 8]; MAX_VECTORS], [[i64; 8]; MAX_VECTORS], usize) {
        let (mut js, mut ls) = ([[0i64; 8]; MAX_VECTORS], [[0i64; 8]; MAX_VECTORS]);
        let mut e = 0;
        for j in 0..k {
            for l in 0..=j {
                js[e / 8][e % 8] = j as i64;
                ls[e / 8][e % 8] = l as i64;
                e += 1;
            }
        }
        (js, ls, e.div_ceil(8))
    }

    /// # Safety
    /// The CPU must have AVX-512F; 1 ≤ k ≤ 16.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn accumulate_hessian_packed(hess: &mut [f64], phi: &[f64], p: &[f64], k: usize) {
        let (js, ls, nv) = lane_indices(k);
        let mut acc = [0.0f64; 8 * MAX_VECTORS];
        macro_rules! run {
            ($($n:literal)*) => {
                match nv {
                    $($n => kernel::<$n>(phi, p, k, &js, &ls, &mut acc),)*
                    _ => unreachable!("k ≤ 16 gives at most 17 vectors"),
                }
            };
        }
        run!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17);
        let mut e = 0;
        for j in 0..k {
            for l in 0..=j {
                hess[j * k + l] = acc[e];
                e += 1;
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    fn kernel<const NV: usize>(phi: &[f64], p: &[f64], k: usize, js: &[[i64; 8]; MAX_VECTORS], ls: &[[i64; 8]; MAX_VECTORS], out: &mut [f64; 8 * MAX_VECTORS]) {
        // Lanes 0–7 from the first register, 8–15 from the second.
        let (lo_mask, hi_mask): (__mmask8, __mmask8) = if k >= 8 { (0xff, ((1u32 << (k - 8)) - 1) as u8) } else { (((1u32 << k) - 1) as u8, 0) };
        let jv: [__m512i; NV] = std::array::from_fn(|v| {
            // SAFETY: 8 i64 read from an [i64; 8].
            unsafe { _mm512_loadu_si512(js[v].as_ptr().cast()) }
        });
        let lv: [__m512i; NV] = std::array::from_fn(|v| {
            // SAFETY: as above.
            unsafe { _mm512_loadu_si512(ls[v].as_ptr().cast()) }
        });
        let mut acc: [__m512d; NV] = [_mm512_setzero_pd(); NV];
        for (row, &pi) in phi.chunks_exact(k).zip(p) {
            if pi < 1e-300 {
                continue;
            }
            // SAFETY: the masks cover row[..k] only (lanes 0..min(k, 8) and 8..k).
            let (z_lo, z_hi) = unsafe { (_mm512_maskz_loadu_pd(lo_mask, row.as_ptr()), _mm512_maskz_loadu_pd(hi_mask, row.as_ptr().wrapping_add(8))) };
            let pv = _mm512_set1_pd(pi);
            let (pz_lo, pz_hi) = (_mm512_mul_pd(pv, z_lo), _mm512_mul_pd(pv, z_hi));
            for v in 0..NV {
                let a = _mm512_permutex2var_pd(pz_lo, jv[v], pz_hi);
                let b = _mm512_permutex2var_pd(z_lo, lv[v], z_hi);
                acc[v] = _mm512_add_pd(acc[v], _mm512_mul_pd(a, b));
            }
        }
        for (chunk, a) in out.chunks_exact_mut(8).zip(acc) {
            // SAFETY: 8 f64 written into a chunk of 8.
            unsafe { _mm512_storeu_pd(chunk.as_mut_ptr(), a) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorised accumulation equals the scalar triangular loop bit for bit (lower triangle).
    #[test]
    fn the_hessian_accumulation_is_the_triangular_sum_bit_for_bit() {
        for k in 1..=18 {
            hessian_bits_for(k);
        }
    }

    fn hessian_bits_for(k: usize) {
        let n = 257;
        let mut next = crate::update::xorshift_values(0x9e3779b97f4a7c15u64);
        let phi: Vec<f64> = (0..n * k).map(|_| next()).collect();
        let mut p: Vec<f64> = (0..n).map(|_| next().abs()).collect();
        p[3] = 0.0;
        p[7] = 1e-301;
        let mut fast = vec![0.0; k * k];
        accumulate_hessian(&mut fast, &phi, &p, k);
        let mut slow = vec![0.0; k * k];
        for (row, &pi) in phi.chunks_exact(k).zip(&p) {
            if pi < 1e-300 {
                continue;
            }
            for j in 0..k {
                let pj = pi * row[j];
                for l in 0..=j {
                    slow[j * k + l] += pj * row[l];
                }
            }
        }
        for j in 0..k {
            for l in 0..=j {
                assert_eq!(fast[j * k + l].to_bits(), slow[j * k + l].to_bits(), "k = {k}, entry ({j}, {l})");
            }
        }
    }
}
