//! `gating.model_mean_reach`: the upper level's model mean of an option at a context as what the
//! option could reach near its policy, not what its policy throws there now (not the paper).
//!
//! The option's policy π_l^k(ω|s) = N(µ_k(s), Σ_k), Σ_k = L_k L_kᵀ, has been trained on the
//! contexts the upper level gave it. At a context just past its edge (the other option's side
//! of the boundary) µ_k(s) is an extrapolation, and R̄ averaged over the policy's draws scores
//! the extrapolation, not the arm: the option that already throws there wins its neighbour's
//! contexts, and the choice reinforces itself. A few cross-entropy steps on the forward model
//! score the option by a mean it could move to instead:
//!
//! m₀ = µ_k(s);  ω_j = m_t + κ_r L_k z_j (j = 1…N, the common standard normals z_j);
//! m_{t+1} = mean of the ⌈ρN⌉ draws with the highest score R̄(ô(ω_j, s)).
//!
//! After T steps the value is R̄ averaged over m_T + κ L_k z_j (κ the spread the model mean
//! uses without this option), so T = 0 is exactly the common-random-number mean of
//! `gating.model_mean_draws`. A draw the forward model cannot score ranks below every scored
//! one and is left out of the average.

use prefhrl_reps::LinearGaussianPolicy;

/// The draws ω_j = m + κ L z_j for the standard-normal blocks z_j of `z` (each d = `m.len()`
/// long; L row-major lower triangular, d × d), written to `out` (as long as `z`).
pub fn draws_around(m: &[f64], l: &[f64], spread: f64, z: &[f64], out: &mut [f64]) {
    let d = m.len();
    for (zj, oj) in z.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        for i in 0..d {
            oj[i] = m[i] + spread * l[i * d..i * d + i + 1].iter().zip(&zj[..=i]).map(|(a, b)| a * b).sum::<f64>();
        }
    }
}

/// Scratch of [`reach_center`]: the draws and their ranking, reused across calls.
#[derive(Debug, Default)]
pub struct ReachScratch {
    draws: Vec<f64>,
    ranked: Vec<(f64, usize)>,
}

/// Moves `m` (in: µ_k(s); out: m_T) by `steps` cross-entropy steps of spread `spread` (κ_r)
/// and elite fraction `elite` (ρ ∈ (0, 1]) over the draws of `z` (module docs). A step in
/// which no draw can be scored leaves `m` where it is and ends the search. Returns the number
/// of steps taken.
pub fn reach_center(
    m: &mut [f64],
    l: &[f64],
    spread: f64,
    elite: f64,
    steps: usize,
    z: &[f64],
    scratch: &mut ReachScratch,
    mut score: impl FnMut(&[f64]) -> Option<f64>,
) -> usize {
    let d = m.len();
    let n = if d == 0 { 0 } else { z.len() / d };
    if n == 0 {
        return 0;
    }
    let keep = ((elite * n as f64).ceil() as usize).clamp(1, n);
    scratch.draws.resize(n * d, 0.0);
    for step in 0..steps {
        draws_around(m, l, spread, &z[..n * d], &mut scratch.draws);
        scratch.ranked.clear();
        for (j, om) in scratch.draws.chunks_exact(d).enumerate() {
            if let Some(r) = score(om) {
                scratch.ranked.push((r, j));
            }
        }
        if scratch.ranked.is_empty() {
            return step;
        }
        // Highest score first; ties by draw index, so the result is deterministic.
        scratch.ranked.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let top = keep.min(scratch.ranked.len());
        m.iter_mut().for_each(|mi| *mi = 0.0);
        for &(_, j) in &scratch.ranked[..top] {
            for (mi, wi) in m.iter_mut().zip(&scratch.draws[j * d..(j + 1) * d]) {
                *mi += wi / top as f64;
            }
        }
    }
    steps
}

/// The model mean's draws with `gating.model_mean_reach`: m_T from µ_k(s) by `steps`
/// cross-entropy steps ([`reach_center`]), then ω_j = m_T + κ L_k z_j written to `out`
/// (`eval_spread` = κ). `m` receives m_T (at most [`prefhrl_protocol::MAX_OMEGA_DIM`] long is
/// enough: the policy's ω dimension).
#[allow(clippy::too_many_arguments)]
pub fn reach_draws(
    policy: &LinearGaussianPolicy,
    s: &[f64],
    reach: (usize, f64, f64),
    eval_spread: f64,
    z: &[f64],
    psi: &mut [f64],
    m: &mut [f64],
    scratch: &mut ReachScratch,
    out: &mut [f64],
    score: impl FnMut(&[f64]) -> Option<f64>,
) -> Result<usize, prefhrl_reps::RepsError> {
    let d = policy.omega_dim();
    let (steps, spread, elite) = reach;
    policy.mean_into(s, &mut psi[..policy.n_features()], &mut m[..d])?;
    let l = policy.cholesky();
    let taken = reach_center(&mut m[..d], l, spread, elite, steps, z, scratch, score);
    draws_around(&m[..d], l, eval_spread, z, out);
    Ok(taken)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn normals(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.sample(rand_distr::StandardNormal)).collect()
    }

    #[test]
    fn draws_around_are_the_mean_plus_the_scaled_factor_times_z() {
        // L = [[2, 0], [1, 3]]: ω = m + κ (2 z₀, z₀ + 3 z₁).
        let (m, l, z) = ([1.0, -1.0], [2.0, 0.0, 1.0, 3.0], [0.5, -1.0, 2.0, 0.0]);
        let mut out = [0.0; 4];
        draws_around(&m, &l, 0.5, &z, &mut out);
        assert_eq!(out, [1.0 + 0.5 * 1.0, -1.0 + 0.5 * (0.5 - 3.0), 1.0 + 0.5 * 4.0, -1.0 + 0.5 * 2.0]);
    }

    #[test]
    fn zero_steps_leave_the_policy_mean() {
        let mut m = [0.3, 0.7];
        let z = normals(64 * 2, 1);
        let taken = reach_center(&mut m, &[1.0, 0.0, 0.0, 1.0], 1.0, 0.25, 0, &z, &mut ReachScratch::default(), |_| Some(0.0));
        assert_eq!((taken, m), (0, [0.3, 0.7]));
    }

    #[test]
    fn steps_climb_a_concave_quadratic_towards_its_optimum() {
        // R(ω) = −‖ω − ω*‖², the policy 3 std away along one axis: each step moves m towards
        // ω* (the elite of a Gaussian cloud on a quadratic has its mean on the optimum's side):
        // the value at m rises step by step while m is farther than one std from ω*, and m ends
        // at ω* to within the elite mean's jitter (the draws' spread does not shrink).
        let target = [3.0, 0.0, 0.0];
        let l = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let z = normals(200 * 3, 7);
        let r = |w: &[f64]| -> f64 { -w.iter().zip(&target).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() };
        let mut scratch = ReachScratch::default();
        let mut last = r(&[0.0, 0.0, 0.0]);
        let mut m = [0.0; 3];
        for _ in 0..6 {
            reach_center(&mut m, &l, 1.0, 0.2, 1, &z, &mut scratch, |w| Some(r(w)));
            if last < -1.0 {
                assert!(r(&m) > last, "the value at m must rise: {} then {}", last, r(&m));
            }
            last = r(&m);
        }
        assert!((m[0] - 3.0).abs() < 0.3 && m[1].abs() < 0.3 && m[2].abs() < 0.3, "m = {m:?}");
    }

    #[test]
    fn unscored_draws_rank_last_and_no_scored_draw_stops_the_search() {
        // Only draws with ω₀ > 0 can be scored, each by ω₀: the elite mean moves right.
        let z = normals(100, 3);
        let mut m = [0.0];
        let taken = reach_center(&mut m, &[1.0], 1.0, 0.1, 1, &z, &mut ReachScratch::default(), |w| (w[0] > 0.0).then_some(w[0]));
        assert_eq!(taken, 1);
        // The mean of the 10 largest of 100 standard normals is about 1.75.
        assert!(m[0] > 1.2, "m = {m:?}");
        let mut m = [0.0];
        let taken = reach_center(&mut m, &[1.0], 1.0, 0.1, 3, &z, &mut ReachScratch::default(), |_| None);
        assert_eq!((taken, m), (0, [0.0]));
    }
}
