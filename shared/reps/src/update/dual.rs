//! The REPS dual (paper Eqs. 13–16) and its evaluation.
//!
//! Samples {(s_i, ω_i, R_i)}_{i=1..N}, q_i = 1/N. REPS maximises Σ p_i R_i (Eq. 13) subject to
//! KL(p‖q) ≤ ε (Eq. 14), Σ p_i φ(s_i) = φ̂ (Eq. 15, φ̂ = (1/N) Σ φ(s_i)) and Σ p_i = 1. Its
//! Lagrangian solution (Eq. 16) is p_i ∝ exp((R_i − νᵀφ(s_i)) / η), with (η, ν) minimising the
//! convex dual
//!
//! g(η, ν) = η ε + νᵀφ̂ + η log((1/N) Σ_i exp((R_i − νᵀφ(s_i)) / η)),  η > 0,
//!
//! ∂g/∂η = ε + log((1/N) Σ_i exp(A_i/η)) − Σ_i p_i A_i / η = ε − KL(p‖q),  A_i = R_i − νᵀφ(s_i),
//! ∂g/∂ν = φ̂ − Σ_i p_i φ(s_i),  ∂²g/∂ν² = (1/η) Cov_p[φ(s)].
//!
//! [`reps_dual`] is the textbook form (for tests and callers). The solver works on the centred
//! form ([`eval_weights`]): rewards normalised, r_i = (R_i − mean R)/std R ([`normalize_rewards`];
//! the weights are invariant to affine reward maps, so ε and the tolerances mean the same at
//! any reward scale; if all rewards are equal, std R ≤ 1e-14 · max|R|, the weights are uniform),
//! and φ centred, φ̃_i = φ(s_i) − φ̂, which removes the νᵀφ̂ term without changing g. Every sum
//! is stabilised by subtracting max_i a_i before exponentiating.

use crate::error::{RepsError, Result, check_len};

use super::Sample;

/// The dual g(η, ν) of Eqs. 13–15 in its textbook form, with log-sum-exp stabilisation,
/// optionally with its gradient.
///
/// `rewards` R_i (length N), `value_features` φ(s_i) row-major N × K, `nu` length K. If `grad` is
/// given (length 1 + K) it receives (∂g/∂η, ∂g/∂ν). No normalisation is applied here.
pub fn reps_dual(
    eta: f64,
    nu: &[f64],
    rewards: &[f64],
    value_features: &[f64],
    epsilon: f64,
    grad: Option<&mut [f64]>,
) -> Result<f64> {
    let n = rewards.len();
    let k = nu.len();
    if n == 0 {
        return Err(RepsError::NoSamples);
    }
    check_len("value features", n * k, value_features.len())?;
    if !(eta > 0.0 && eta.is_finite()) {
        return Err(RepsError::InvalidParameter { what: "eta", reason: format!("{eta} must be > 0") });
    }
    let mut phi_hat = vec![0.0; k];
    let mut a = vec![0.0; n];
    for i in 0..n {
        let row = if k == 0 { &[][..] } else { &value_features[i * k..(i + 1) * k] };
        let mut v = 0.0;
        for j in 0..k {
            v += nu[j] * row[j];
            phi_hat[j] += row[j] / n as f64;
        }
        a[i] = rewards[i] - v;
    }
    let amax = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut z = 0.0;
    for ai in &mut a {
        let e = ((*ai - amax) / eta).exp();
        z += e;
        *ai = e; // reuse as unnormalised weights
    }
    let lse = amax / eta + (z / n as f64).ln(); // log((1/N) Σ exp(A_i/η))
    let g = eta * epsilon + nu.iter().zip(&phi_hat).map(|(a, b)| a * b).sum::<f64>() + eta * lse;
    if let Some(grad) = grad {
        check_len("gradient", 1 + k, grad.len())?;
        // Σ p_i A_i / η and Σ p_i φ_i
        let mut pa = 0.0;
        let mut pphi = vec![0.0; k];
        for i in 0..n {
            let p = a[i] / z;
            let row = if k == 0 { &[][..] } else { &value_features[i * k..(i + 1) * k] };
            let ai = rewards[i] - nu.iter().zip(row).map(|(a, b)| a * b).sum::<f64>();
            pa += p * ai / eta;
            for j in 0..k {
                pphi[j] += p * row[j];
            }
        }
        grad[0] = epsilon + lse - pa;
        for j in 0..k {
            grad[1 + j] = phi_hat[j] - pphi[j];
        }
    }
    Ok(g)
}

/// State of one dual evaluation at fixed η.
#[derive(Debug, Clone, Copy)]
pub(super) struct Eval {
    /// η log((1/N) Σ exp(a_i/η)) with a_i = r_i − νᵀφ̃_i (the dual minus η ε).
    pub(super) f: f64,
    pub(super) kl: f64,
}

/// a_i = r_i − νᵀφ̃_i, weights p, f and KL (centred form). `phi_t` holds the features
/// column-major (K × N: feature j of sample i at j N + i), so the sums run across samples in
/// vector lanes, each a_i still r_i − φ̃_i1 ν_1 − φ̃_i2 ν_2 − … in that order (bit-identical
/// to the row loop). `a` is scratch: it ends holding (a_i − max a)/η.
pub(super) fn eval_weights(eta: f64, nu: &[f64], r: &[f64], phi_t: &[f64], a: &mut [f64], p: &mut [f64]) -> Eval {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for.
        return unsafe { eval_weights_avx512(eta, nu, r, phi_t, a, p) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: as above.
        return unsafe { eval_weights_avx2(eta, nu, r, phi_t, a, p) };
    }
    eval_weights_generic::<false>(eta, nu, r, phi_t, a, p)
}

/// The AVX2 build (CPUs without AVX-512, e.g. this project's AMD EPYC machine), with the same
/// exponentials as the AVX-512 build: glibc picks its FMA `exp` on any CPU with FMA and AVX2,
/// which [`super::exp::exp_block_fma`] reproduces. No multiply-add is fused that the generic
/// build does not fuse (Rust never contracts `a * b + c`), so the values are the generic
/// build's bit for bit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn eval_weights_avx2(eta: f64, nu: &[f64], r: &[f64], phi_t: &[f64], a: &mut [f64], p: &mut [f64]) -> Eval {
    eval_weights_generic::<true>(eta, nu, r, phi_t, a, p)
}

/// The AVX-512 build, with the exponentials of [`super::exp::exp_block_fma`] (libm's own
/// values, on whole vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn eval_weights_avx512(eta: f64, nu: &[f64], r: &[f64], phi_t: &[f64], a: &mut [f64], p: &mut [f64]) -> Eval {
    eval_weights_generic::<true>(eta, nu, r, phi_t, a, p)
}

/// `VECTOR_EXP`: the exponentials by [`super::exp::exp_block_fma`] (only where the CPU has
/// FMA: it equals libm there), else one libm call each; the same values either way, and z
/// summed in sample order.
#[inline(always)]
fn eval_weights_generic<const VECTOR_EXP: bool>(eta: f64, nu: &[f64], r: &[f64], phi_t: &[f64], a: &mut [f64], p: &mut [f64]) -> Eval {
    let n = r.len();
    let (a, p) = (&mut a[..n], &mut p[..n]);
    a.copy_from_slice(r);
    for (col, y) in phi_t.chunks_exact(n.max(1)).zip(nu) {
        for (ai, x) in a.iter_mut().zip(col) {
            *ai -= x * y;
        }
    }
    let amax = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut z = 0.0;
    if VECTOR_EXP {
        for ai in a.iter_mut() {
            *ai = (*ai - amax) / eta;
        }
        super::exp::exp_block_fma(a, p);
        for pi in p.iter() {
            z += *pi;
        }
    } else {
        for (pi, ai) in p.iter_mut().zip(a.iter_mut()) {
            let x = (*ai - amax) / eta;
            *ai = x;
            let e = x.exp();
            *pi = e;
            z += e;
        }
    }
    let inv = 1.0 / z;
    let ln_z = z.ln();
    let ln_n = (n as f64).ln();
    let mut kl = 0.0;
    for (pi, x) in p.iter_mut().zip(a.iter()) {
        *pi *= inv;
        kl += *pi * x;
    }
    kl += ln_n - ln_z;
    Eval { f: amax + eta * (ln_z - ln_n), kl: kl.max(0.0) }
}

/// m = Σ p_i φ̃_i (= −∂g/∂ν), rows of `phi` k wide. With AVX-512 and 1 ≤ k ≤ 16 the k sums are
/// held in two registers across the samples; each is the same sum in the same order as the
/// scalar loop's (bit-identical).
pub(super) fn feature_mean(p: &[f64], phi: &[f64], k: usize, m: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if (1..=16).contains(&k) && std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has the feature the function is compiled for; 1 ≤ k ≤ 16.
        return unsafe { feature_mean_avx512(p, phi, k, m) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has the feature the function is compiled for.
        return unsafe { feature_mean_avx2(p, phi, k, m) };
    }
    feature_mean_generic(p, phi, k, m)
}

/// The scalar loop built for AVX2 (the same sums in the same order).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn feature_mean_avx2(p: &[f64], phi: &[f64], k: usize, m: &mut [f64]) {
    feature_mean_generic(p, phi, k, m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn feature_mean_avx512(p: &[f64], phi: &[f64], k: usize, m: &mut [f64]) {
    use std::arch::x86_64::*;
    let (lo_mask, hi_mask): (__mmask8, __mmask8) = if k >= 8 { (0xff, ((1u32 << (k - 8)) - 1) as u8) } else { (((1u32 << k) - 1) as u8, 0) };
    let (mut lo, mut hi) = (_mm512_setzero_pd(), _mm512_setzero_pd());
    for (row, &pi) in phi.chunks_exact(k).zip(p) {
        // SAFETY: the masks cover row[..k] only.
        let (z_lo, z_hi) = unsafe { (_mm512_maskz_loadu_pd(lo_mask, row.as_ptr()), _mm512_maskz_loadu_pd(hi_mask, row.as_ptr().wrapping_add(8))) };
        let pv = _mm512_set1_pd(pi);
        lo = _mm512_add_pd(lo, _mm512_mul_pd(pv, z_lo));
        hi = _mm512_add_pd(hi, _mm512_mul_pd(pv, z_hi));
    }
    let mut out = [0.0f64; 16];
    // SAFETY: 16 f64 written into a [f64; 16].
    unsafe {
        _mm512_storeu_pd(out.as_mut_ptr(), lo);
        _mm512_storeu_pd(out.as_mut_ptr().add(8), hi);
    }
    m.fill(0.0);
    m[..k].copy_from_slice(&out[..k]);
}

#[inline(always)]
fn feature_mean_generic(p: &[f64], phi: &[f64], k: usize, m: &mut [f64]) {
    m.fill(0.0);
    for (i, &pi) in p.iter().enumerate() {
        for (mj, x) in m.iter_mut().zip(&phi[i * k..(i + 1) * k]) {
            *mj += pi * x;
        }
    }
}

/// KL(p‖uniform) = Σ p_i log(N p_i).
pub fn kl_to_uniform(p: &[f64]) -> f64 {
    kl_of(p)
}

pub(super) fn kl_of(p: &[f64]) -> f64 {
    let n = p.len() as f64;
    p.iter().filter(|&&x| x > 0.0).map(|&x| x * (n * x).ln()).sum::<f64>().max(0.0)
}

/// Reward normalisation: (mean, scale, all_equal).
pub(super) fn normalize_rewards(samples: &[Sample], r: &mut [f64]) -> (f64, f64, bool) {
    let n = samples.len() as f64;
    let amax = samples.iter().fold(0.0f64, |m, s| m.max(s.reward.abs()));
    if amax == 0.0 {
        r.fill(0.0);
        return (0.0, 1.0, true);
    }
    // Work on R / max|R| so that squares cannot overflow.
    let mean_s = samples.iter().map(|s| s.reward / amax).sum::<f64>() / n;
    let var_s = samples.iter().map(|s| (s.reward / amax - mean_s).powi(2)).sum::<f64>() / n;
    let std_s = var_s.sqrt();
    let mean = mean_s * amax;
    if !(std_s > 1e-14) {
        r.fill(0.0);
        return (mean, 1.0, true);
    }
    for (ri, s) in r.iter_mut().zip(samples) {
        *ri = (s.reward / amax - mean_s) / std_s;
    }
    (mean, std_s * amax, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The column-major evaluation equals the row loop it replaced bit for bit (a_i summed
    /// feature by feature in order, then the weights, f and KL).
    #[test]
    fn the_column_evaluation_is_the_row_loop_bit_for_bit() {
        let mut next = crate::update::xorshift_values(0x2545f4914f6cdd1du64);
        for (n, k) in [(1usize, 0usize), (7, 3), (1037, 9), (64, 16)] {
            let r: Vec<f64> = (0..n).map(|_| 3.0 * next()).collect();
            let phi: Vec<f64> = (0..n * k).map(|_| next()).collect();
            let nu: Vec<f64> = (0..k).map(|_| next()).collect();
            let mut phi_t = vec![0.0; n * k];
            for i in 0..n {
                for j in 0..k {
                    phi_t[j * n + i] = phi[i * k + j];
                }
            }
            let eta = 0.37;
            let (mut a, mut p) = (vec![0.0; n], vec![0.0; n]);
            let ev = eval_weights(eta, &nu, &r, &phi_t, &mut a, &mut p);
            // The row loop.
            let mut ra = vec![0.0; n];
            for i in 0..n {
                let mut v = r[i];
                for (x, y) in phi[i * k..(i + 1) * k].iter().zip(&nu) {
                    v -= x * y;
                }
                ra[i] = v;
            }
            let amax = ra.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = ra.iter().map(|ai| ((ai - amax) / eta).exp()).collect();
            let z: f64 = e.iter().fold(0.0, |s, x| s + x);
            let (inv, ln_z, ln_n) = (1.0 / z, z.ln(), (n as f64).ln());
            let mut kl = 0.0;
            for i in 0..n {
                let pi = e[i] * inv;
                assert_eq!(pi.to_bits(), p[i].to_bits(), "n {n} k {k}: p_{i}");
                kl += pi * ((ra[i] - amax) / eta);
            }
            kl += ln_n - ln_z;
            assert_eq!(ev.kl.to_bits(), kl.max(0.0).to_bits());
            assert_eq!(ev.f.to_bits(), (amax + eta * (ln_z - ln_n)).to_bits());
            // The feature mean against its scalar loop.
            let mut fast = vec![0.0; k];
            feature_mean(&p, &phi, k, &mut fast);
            let mut slow = vec![0.0; k];
            feature_mean_generic(&p, &phi, k, &mut slow);
            for (a, b) in fast.iter().zip(&slow) {
                assert_eq!(a.to_bits(), b.to_bits(), "n {n} k {k}: feature mean");
            }
        }
    }
}
