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

/// a_i = r_i − νᵀφ̃_i, weights p, f and KL (centred form).
pub(super) fn eval_weights(eta: f64, nu: &[f64], r: &[f64], phi: &[f64], a: &mut [f64], p: &mut [f64]) -> Eval {
    let n = r.len();
    let k = nu.len();
    for i in 0..n {
        let mut v = r[i];
        if k > 0 {
            for (x, y) in phi[i * k..(i + 1) * k].iter().zip(nu) {
                v -= x * y;
            }
        }
        a[i] = v;
    }
    let amax = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut z = 0.0;
    for (pi, ai) in p.iter_mut().zip(a.iter()) {
        let e = ((ai - amax) / eta).exp();
        *pi = e;
        z += e;
    }
    let inv = 1.0 / z;
    let ln_z = z.ln();
    let ln_n = (n as f64).ln();
    let mut kl = 0.0;
    for (pi, ai) in p.iter_mut().zip(a.iter()) {
        *pi *= inv;
        kl += *pi * ((ai - amax) / eta);
    }
    kl += ln_n - ln_z;
    Eval { f: amax + eta * (ln_z - ln_n), kl: kl.max(0.0) }
}

/// m = Σ p_i φ̃_i (= −∂g/∂ν).
pub(super) fn feature_mean(p: &[f64], phi: &[f64], k: usize, m: &mut [f64]) {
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
