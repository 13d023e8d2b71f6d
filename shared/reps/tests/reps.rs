//! Tests of the REPS update: dual gradient, KL bound, convergence on a contextual quadratic
//! bandit, robustness of the weights, and the policy's sampling moments.

use prefhrl_reps::{
    ContextFeatures, CovarianceCorrection, EntropyBoundShape, FeatureMap, LinearFeatures, LinearGaussianPolicy, RepsConfig,
    RepsError, Sample, TemperatureSearch, ValueFeatures, fit_weighted_ml, kl_to_uniform, reps_dual, reps_update,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Random SE features on contexts in [0, 1]^ds and samples with a smooth reward.
fn problem(seed: u64, n: usize, ds: usize, m: usize, dw: usize, scale: f64) -> (LinearGaussianPolicy, Vec<Sample>) {
    let mut r = rng(seed);
    let lower = vec![0.0; ds];
    let upper = vec![1.0; ds];
    let feats = ContextFeatures::from_box(&lower, &upper, m, vec![0.3; ds], &mut r).unwrap();
    let policy = LinearGaussianPolicy::context_independent(feats, &vec![0.1; dw], &vec![0.5; dw]).unwrap();
    let samples = (0..n)
        .map(|_| {
            let s: Vec<f64> = (0..ds).map(|_| r.random::<f64>()).collect();
            let omega = policy.sample(&s, &mut r).unwrap();
            let reward = -scale
                * omega.iter().enumerate().map(|(d, w)| (w - s[d % ds] + 0.2 * d as f64).powi(2)).sum::<f64>();
            Sample { context: s, omega, reward }
        })
        .collect();
    (policy, samples)
}

#[test]
fn dual_gradient_matches_central_differences() {
    let mut r = rng(1);
    for &(n, k, scale) in &[(40usize, 0usize, 1.0f64), (50, 4, 1.0), (80, 7, 30.0), (30, 3, 1e-2)] {
        let rewards: Vec<f64> = (0..n).map(|_| { let z: f64 = StandardNormal.sample(&mut r); scale * z }).collect();
        let phi: Vec<f64> = (0..n * k).map(|_| r.random::<f64>()).collect();
        for trial in 0..5 {
            let eta = scale * (0.2 + trial as f64 * 0.7);
            let nu: Vec<f64> = (0..k).map(|_| scale * (r.random::<f64>() - 0.5)).collect();
            let eps = 0.3;
            let mut grad = vec![0.0; 1 + k];
            reps_dual(eta, &nu, &rewards, &phi, eps, Some(&mut grad)).unwrap();
            // η
            let h = 1e-5 * eta;
            let gp = reps_dual(eta + h, &nu, &rewards, &phi, eps, None).unwrap();
            let gm = reps_dual(eta - h, &nu, &rewards, &phi, eps, None).unwrap();
            let fd = (gp - gm) / (2.0 * h);
            assert!((fd - grad[0]).abs() <= 1e-6 * (1.0 + grad[0].abs()), "∂η: fd {fd} vs {}", grad[0]);
            for j in 0..k {
                let h = 1e-5 * scale.max(1e-3);
                let mut np = nu.clone();
                np[j] += h;
                let mut nm = nu.clone();
                nm[j] -= h;
                let fd = (reps_dual(eta, &np, &rewards, &phi, eps, None).unwrap()
                    - reps_dual(eta, &nm, &rewards, &phi, eps, None).unwrap())
                    / (2.0 * h);
                assert!((fd - grad[1 + j]).abs() <= 1e-6 * (1.0 + grad[1 + j].abs()), "∂ν{j}: fd {fd} vs {}", grad[1 + j]);
            }
        }
    }
}

#[test]
fn dual_is_stable_for_tiny_eta() {
    // exp((R − νᵀφ)/η) overflows without log-sum-exp.
    let rewards = [1e3, 2e3, -5e2];
    let g = reps_dual(1e-3, &[], &rewards, &[], 0.1, None).unwrap();
    assert!(g.is_finite());
    // As η → 0 the dual tends to max R.
    assert!((g - 2e3).abs() < 1.0);
}

#[test]
fn kl_bound_holds_and_is_nearly_active_across_scales() {
    let scales = [1e-3, 1.0, 1e3, 1e6];
    for &eps in &[0.05, 0.2, 0.5, 1.0, 2.0] {
        let mut reference: Option<Vec<f64>> = None;
        for &scale in &scales {
            let (policy, samples) = problem(7, 300, 2, 10, 3, scale);
            let cfg = RepsConfig { epsilon: eps, ..RepsConfig::default() };
            let rep = reps_update(&policy, &samples, &cfg).unwrap();
            assert!(rep.kl <= eps * (1.0 + 1e-12), "ε {eps} scale {scale}: KL {} > ε", rep.kl);
            assert!(rep.kl >= eps * (1.0 - cfg.kl_tolerance), "ε {eps} scale {scale}: KL {} not active", rep.kl);
            assert!(rep.kl_bound_active);
            assert!((kl_to_uniform(&rep.weights) - rep.kl).abs() < 1e-12);
            let sum: f64 = rep.weights.iter().sum();
            assert!((sum - 1.0).abs() < 1e-12);
            // The dual's gradient in ν vanishes (context features matched).
            assert!(rep.feature_residual < 1e-7, "feature residual {}", rep.feature_residual);
            // η scales with the rewards; the weights do not depend on the scale.
            assert!((rep.eta / rep.eta_normalized - rep.reward_scale).abs() <= 1e-12 * rep.reward_scale);
            match &reference {
                None => reference = Some(rep.weights.clone()),
                Some(w) => {
                    let diff = w.iter().zip(&rep.weights).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                    assert!(diff < 1e-6 * w.iter().copied().fold(0.0, f64::max), "weights depend on scale: {diff}");
                }
            }
        }
    }
}

/// A temperature search started at (or near) the η of an update on the same samples meets the
/// same KL bound to its tolerance, with fewer dual evaluations than the default start; started
/// far away in either direction it still brackets and meets it.
#[test]
fn a_warm_started_temperature_meets_the_bound_in_fewer_evaluations() {
    for &eps in &[0.2, 1.0, 2.0] {
        let (policy, samples) = problem(11, 400, 2, 10, 3, 1.0);
        let cold_cfg = RepsConfig { epsilon: eps, ..RepsConfig::default() };
        let cold = reps_update(&policy, &samples, &cold_cfg).unwrap();
        for (start, factor) in [(cold.eta_normalized, 1.25), (cold.eta_normalized * 1.3, 1.25), (cold.eta_normalized / 1.3, 1.25), (cold.eta_normalized * 1e3, 1.25), (cold.eta_normalized * 1e-3, 2.0)] {
            let cfg = RepsConfig { initial_eta: Some(start), initial_eta_factor: factor, secant_in_band: true, ..cold_cfg.clone() };
            let warm = reps_update(&policy, &samples, &cfg).unwrap();
            assert!(warm.kl <= eps * (1.0 + 1e-12) && warm.kl >= eps * (1.0 - cfg.kl_tolerance), "ε {eps}, start {start}: KL {}", warm.kl);
            assert!(warm.feature_residual < 1e-7, "feature residual {}", warm.feature_residual);
            assert!((warm.eta_normalized / cold.eta_normalized - 1.0).abs() < 0.01, "η {} vs {}", warm.eta_normalized, cold.eta_normalized);
            if (start / cold.eta_normalized - 1.0).abs() < 0.5 {
                assert!(warm.outer_iterations < cold.outer_iterations, "ε {eps}, start {start}: {} evaluations, cold {}", warm.outer_iterations, cold.outer_iterations);
            }
        }
    }
    let bad = RepsConfig { initial_eta_factor: 1.0, ..RepsConfig::default() };
    let (policy, samples) = problem(11, 50, 2, 10, 3, 1.0);
    assert!(matches!(reps_update(&policy, &samples, &bad), Err(RepsError::InvalidParameter { what: "initial_eta_factor", .. })));
}

/// The Newton temperature search reaches the optimum the bracketing search reaches: over ε,
/// reward scales and problem sizes, both meet ε (1 − tol) ≤ KL ≤ ε and match the context
/// features, their η agree to 0.2 % (the KL band is 1e-3 wide and dKL/d ln η is O(KL)), and
/// the context features are matched (the same residual bound for both; the inner tolerance is
/// in the whitened features), the updated policies' means (at the samples' contexts) and covariances agree to 1 % of the
/// initial spread; the Newton search
/// needs at most as many dual evaluations, and fewer when started at a nearby solution's η and ν
/// (the model iterations' warm start), however far off the start.
#[test]
fn the_newton_temperature_search_reaches_the_bracketing_optimum() {
    let mut newton_total = 0usize;
    let mut bracket_total = 0usize;
    for (seed, n, ds, m, dw, scale) in [(11u64, 400usize, 1usize, 10usize, 6usize, 1.0f64), (12, 1040, 1, 10, 6, 30.0), (13, 300, 2, 10, 3, 1e-3), (14, 60, 1, 5, 2, 1.0)] {
        for &eps in &[0.2, 1.0, 2.0] {
            let (policy, samples) = problem(seed, n, ds, m, dw, scale);
            let bracket_cfg = RepsConfig { epsilon: eps, ..RepsConfig::default() };
            let newton_cfg = RepsConfig { temperature_search: TemperatureSearch::Newton, ..bracket_cfg.clone() };
            let b = reps_update(&policy, &samples, &bracket_cfg).unwrap();
            let nw = reps_update(&policy, &samples, &newton_cfg).unwrap();
            let what = format!("seed {seed}, ε {eps}");
            for (name, r) in [("bracket", &b), ("newton", &nw)] {
                assert!(r.kl <= eps * (1.0 + 1e-12) && r.kl >= eps * (1.0 - 1e-3), "{what}, {name}: KL {}", r.kl);
                assert!(r.feature_residual < 1e-6, "{what}, {name}: feature residual {} (outer {} inner {})", r.feature_residual, r.outer_iterations, r.inner_iterations);
            }
            assert!((nw.eta_normalized / b.eta_normalized - 1.0).abs() < 2e-3, "{what}: η {} vs {}", nw.eta_normalized, b.eta_normalized);
            let spread = policy.covariance().iter().step_by(dw + 1).fold(0.0f64, |a, v| a.max(v.sqrt()));
            // The means at the samples' contexts (W itself is ill-determined where features are
            // nearly collinear).
            for smp in samples.iter().take(50) {
                for (x, y) in nw.policy.mean(&smp.context).unwrap().iter().zip(b.policy.mean(&smp.context).unwrap()) {
                    assert!((x - y).abs() < 1e-2 * spread, "{what}: mean {x} vs {y}");
                }
            }
            for (x, y) in nw.policy.covariance().iter().zip(b.policy.covariance()) {
                assert!((x - y).abs() < 1e-2 * spread * spread, "{what}: Σ {x} vs {y}");
            }
            assert!(nw.outer_iterations <= b.outer_iterations, "{what}: {} Newton evaluations, {} bracketing", nw.outer_iterations, b.outer_iterations);
            // Warm: started at the solution of a perturbed problem (rewards × 1.1 + noise).
            let mut r = rng(seed + 100);
            let perturbed: Vec<Sample> = samples.iter().map(|s| Sample { reward: 1.1 * s.reward + 0.05 * scale * (r.random::<f64>() - 0.5), ..s.clone() }).collect();
            let near = reps_update(&policy, &perturbed, &newton_cfg).unwrap();
            for (start_eta, start_nu) in [(near.eta_normalized, near.nu_normalized.clone()), (near.eta_normalized * 1e3, vec![0.0; near.nu_normalized.len()]), (near.eta_normalized * 1e-4, near.nu_normalized.clone())] {
                let warm_cfg = RepsConfig { initial_eta: Some(start_eta), initial_nu: Some(start_nu), ..newton_cfg.clone() };
                let warm = reps_update(&policy, &samples, &warm_cfg).unwrap();
                assert!(warm.kl <= eps * (1.0 + 1e-12) && warm.kl >= eps * (1.0 - 1e-3), "{what}, start {start_eta}: KL {}", warm.kl);
                assert!(warm.feature_residual < 1e-6, "{what}: feature residual {}", warm.feature_residual);
                assert!((warm.eta_normalized / b.eta_normalized - 1.0).abs() < 2e-3, "{what}, start {start_eta}: η {} vs {}", warm.eta_normalized, b.eta_normalized);
            }
            let warm_cfg = RepsConfig { initial_eta: Some(near.eta_normalized), initial_nu: Some(near.nu_normalized.clone()), ..newton_cfg.clone() };
            let warm = reps_update(&policy, &samples, &warm_cfg).unwrap();
            newton_total += warm.outer_iterations;
            bracket_total += b.outer_iterations;
        }
    }
    assert!(2 * newton_total <= bracket_total, "warm Newton {newton_total} evaluations, bracketing {bracket_total}");
    let bad = RepsConfig { initial_nu: Some(vec![f64::NAN]), ..RepsConfig::default() };
    let (policy, samples) = problem(11, 50, 2, 10, 3, 1.0);
    assert!(matches!(reps_update(&policy, &samples, &bad), Err(RepsError::InvalidParameter { what: "initial_nu", .. })));
}

/// An unreachable bound (KL ≤ log N < ε) with the Newton search: as with bracketing, the search
/// stops at small η with the bound inactive and KL ≤ ε.
#[test]
fn the_newton_search_reports_an_unreachable_bound_inactive() {
    let (policy, samples) = problem(4, 5, 1, 3, 2, 1.0);
    let cfg = RepsConfig { epsilon: 3.0, temperature_search: TemperatureSearch::Newton, ..RepsConfig::default() };
    let rep = reps_update(&policy, &samples, &cfg).unwrap();
    assert!(!rep.kl_bound_active);
    assert!(rep.kl <= 3.0 && rep.kl <= (5.0f64).ln() + 1e-12);
}

#[test]
fn solution_is_a_stationary_point_of_the_dual() {
    let (policy, samples) = problem(3, 200, 1, 10, 6, 5.0);
    let cfg = RepsConfig { epsilon: 0.5, ..RepsConfig::default() };
    let rep = reps_update(&policy, &samples, &cfg).unwrap();
    let f = policy.features();
    let k = f.n_features() - 1;
    let mut phi = Vec::new();
    for s in &samples {
        phi.extend_from_slice(&f.eval(&s.context).unwrap()[1..]);
    }
    let rewards: Vec<f64> = samples.iter().map(|s| s.reward).collect();
    let mut grad = vec![0.0; 1 + k];
    let g = reps_dual(rep.eta, &rep.nu, &rewards, &phi, cfg.epsilon, Some(&mut grad)).unwrap();
    assert!((g - rep.dual).abs() < 1e-8 * rep.dual.abs().max(1.0), "dual {g} vs report {}", rep.dual);
    // ∂g/∂η = ε − KL (≈ 0 within the KL tolerance), ∂g/∂ν ≈ 0.
    assert!((grad[0] - (cfg.epsilon - rep.kl)).abs() < 1e-8);
    assert!(grad[0] >= 0.0 && grad[0] <= cfg.epsilon * cfg.kl_tolerance);
    for j in 0..k {
        assert!(grad[1 + j].abs() < 1e-7, "∂g/∂ν{j} = {}", grad[1 + j]);
    }
    // Perturbing (η, ν) does not decrease the dual (it is a minimum, up to the KL tolerance).
    let mut r = rng(5);
    for _ in 0..20 {
        let eta = rep.eta * (1.0 + 0.05 * (r.random::<f64>() - 0.5));
        let nu: Vec<f64> = rep.nu.iter().map(|v| v + 0.01 * rep.reward_scale * (r.random::<f64>() - 0.5)).collect();
        let gp = reps_dual(eta, &nu, &rewards, &phi, cfg.epsilon, None).unwrap();
        assert!(gp >= g - 1e-6 * g.abs().max(1.0));
    }
}

#[test]
fn unreachable_bound_is_reported_inactive() {
    // KL ≤ log N for any weights: ε = 3 > log 5 cannot be active.
    let (policy, samples) = problem(4, 5, 1, 3, 2, 1.0);
    let cfg = RepsConfig { epsilon: 3.0, ..RepsConfig::default() };
    let rep = reps_update(&policy, &samples, &cfg).unwrap();
    assert!(!rep.kl_bound_active);
    assert!(rep.kl <= 3.0 && rep.kl <= (5.0f64).ln() + 1e-12);
}

fn all_finite<F: FeatureMap>(p: &LinearGaussianPolicy<F>) -> bool {
    p.weights().iter().chain(p.covariance()).all(|v| v.is_finite())
}

#[test]
fn weights_are_finite_for_degenerate_data() {
    let (policy, samples) = problem(9, 60, 2, 10, 3, 1.0);
    let cfg = RepsConfig::default();

    // Duplicate samples: every sample three times.
    let dup: Vec<Sample> = samples.iter().flat_map(|s| [s.clone(), s.clone(), s.clone()]).collect();
    let rep = reps_update(&policy, &dup, &cfg).unwrap();
    assert!(rep.weights.iter().all(|w| w.is_finite() && *w >= 0.0) && all_finite(&rep.policy));
    assert!(rep.kl <= cfg.epsilon * (1.0 + 1e-12));
    // Identical copies get identical weights.
    for c in rep.weights.chunks(3) {
        assert!((c[0] - c[1]).abs() <= 1e-12 * c[0].max(1e-300) && (c[0] - c[2]).abs() <= 1e-12 * c[0].max(1e-300));
    }

    // One sample repeated N times (all contexts equal, all rewards equal).
    let same: Vec<Sample> = (0..20).map(|_| samples[0].clone()).collect();
    let rep = reps_update(&policy, &same, &cfg).unwrap();
    assert!(rep.weights.iter().all(|w| (w - 0.05).abs() < 1e-12) && all_finite(&rep.policy));
    assert_eq!(rep.kl, 0.0);

    // Equal rewards, varied samples: uniform weights.
    let equal: Vec<Sample> = samples.iter().map(|s| Sample { reward: 4.2, ..s.clone() }).collect();
    let rep = reps_update(&policy, &equal, &cfg).unwrap();
    assert!(rep.weights.iter().all(|w| (w - 1.0 / 60.0).abs() < 1e-12));
    assert!(!rep.kl_bound_active && rep.kl < 1e-12 && all_finite(&rep.policy));

    // Rewards of scale 1e6, and a 1e6 offset with O(1) variation.
    for (a, b) in [(1e6, 0.0), (1.0, 1e6), (1e6, -3e9)] {
        let big: Vec<Sample> = samples.iter().map(|s| Sample { reward: a * s.reward + b, ..s.clone() }).collect();
        let rep = reps_update(&policy, &big, &cfg).unwrap();
        assert!(rep.weights.iter().all(|w| w.is_finite()) && all_finite(&rep.policy));
        assert!(rep.kl <= cfg.epsilon * (1.0 + 1e-12) && rep.kl >= cfg.epsilon * (1.0 - cfg.kl_tolerance));
        assert!(rep.eta.is_finite() && rep.eta > 0.0);
    }

    // A single sample.
    let rep = reps_update(&policy, &samples[..1], &cfg).unwrap();
    assert_eq!(rep.weights, vec![1.0]);
    assert!(all_finite(&rep.policy));

    // Non-finite rewards are rejected.
    let mut bad = samples.clone();
    bad[3].reward = f64::NAN;
    assert!(matches!(reps_update(&policy, &bad, &cfg), Err(RepsError::NonFinite { index: 3, .. })));
    let mut bad = samples.clone();
    bad[1].omega.pop();
    assert!(matches!(reps_update(&policy, &bad, &cfg), Err(RepsError::DimensionMismatch { .. })));
    assert!(matches!(reps_update(&policy, &[], &cfg), Err(RepsError::NoSamples)));
}

/// Contextual quadratic bandit: s ~ U(−1,1)², R = −‖ω − A s − b‖². The optimal policy is
/// μ*(s) = A s + b with Σ → 0, i.e. W* = [bᵀ; Aᵀ] on ψ(s) = (1, s).
#[test]
fn converges_to_optimal_linear_policy_on_quadratic_bandit() {
    let a = [[1.0, -0.5], [0.3, 0.8]];
    let b = [0.5, -1.0];
    let mut w_star = vec![0.0; 6];
    for d in 0..2 {
        w_star[d] = b[d];
        for j in 0..2 {
            w_star[(1 + j) * 2 + d] = a[d][j];
        }
    }
    let reward = |s: &[f64], w: &[f64]| -> f64 {
        (0..2).map(|d| (w[d] - a[d][0] * s[0] - a[d][1] * s[1] - b[d]).powi(2)).sum::<f64>() * -1.0
    };
    let mut r = rng(11);
    let feats = LinearFeatures::new(2).unwrap();
    let mut policy = LinearGaussianPolicy::context_independent(feats, &[0.0, 0.0], &[1.0, 1.0]).unwrap();
    let cfg = RepsConfig { epsilon: 0.5, ..RepsConfig::default() };
    let mut history = Vec::new();
    for it in 0..60 {
        let samples: Vec<Sample> = (0..100)
            .map(|_| {
                let s = vec![r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)];
                let omega = policy.sample(&s, &mut r).unwrap();
                let reward = reward(&s, &omega);
                Sample { context: s, omega, reward }
            })
            .collect();
        let rep = reps_update(&policy, &samples, &cfg).unwrap();
        assert!(rep.kl <= cfg.epsilon * (1.0 + 1e-12));
        let mean_r = samples.iter().map(|s| s.reward).sum::<f64>() / 100.0;
        history.push((it, mean_r, rep.entropy));
        policy = rep.policy;
    }
    let err = policy.weights().iter().zip(&w_star).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    // Expected reward of the final policy: −E_s‖μ(s) − As − b‖² − tr Σ.
    let mut exp_r = 0.0;
    for _ in 0..2000 {
        let s = [r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)];
        exp_r += reward(&s, &policy.mean(&s).unwrap()) / 2000.0;
    }
    let cov = policy.covariance();
    exp_r -= cov[0] + cov[3];
    eprintln!("‖W − W*‖ = {err:.2e}, expected reward {exp_r:.2e}, history tail {:?}", &history[55..]);
    assert!(err < 0.02, "‖W − W*‖ = {err}");
    assert!(exp_r > -1e-3, "expected reward {exp_r}");
    // The spread shrinks gradually, not in one step.
    assert!(history[1].2 > history[0].2 - 1.5);
}

#[test]
fn sample_has_the_policy_mean_and_covariance() {
    let mut r = rng(21);
    let feats = ContextFeatures::from_box(&[0.0], &[1.0], 5, vec![0.25], &mut r).unwrap();
    let w: Vec<f64> = (0..6 * 3).map(|_| r.random::<f64>() - 0.5).collect();
    let cov = vec![0.5, 0.2, -0.1, 0.2, 0.3, 0.05, -0.1, 0.05, 0.2];
    let policy = LinearGaussianPolicy::from_parts(feats, w, cov.clone()).unwrap();
    let s = [0.37];
    let mu = policy.mean(&s).unwrap();
    let n = 200_000;
    let mut m = [0.0; 3];
    let mut c = [0.0; 9];
    let draws: Vec<Vec<f64>> = (0..n).map(|_| policy.sample(&s, &mut r).unwrap()).collect();
    for x in &draws {
        for i in 0..3 {
            m[i] += x[i] / n as f64;
        }
    }
    for x in &draws {
        for i in 0..3 {
            for j in 0..3 {
                c[i * 3 + j] += (x[i] - m[i]) * (x[j] - m[j]) / (n - 1) as f64;
            }
        }
    }
    for i in 0..3 {
        let se = (cov[i * 4] / n as f64).sqrt();
        assert!((m[i] - mu[i]).abs() < 5.0 * se, "mean {i}: {} vs {}", m[i], mu[i]);
        for j in 0..3 {
            let se = ((cov[i * 4] * cov[j * 4] + cov[i * 3 + j].powi(2)) / n as f64).sqrt();
            assert!((c[i * 3 + j] - cov[i * 3 + j]).abs() < 5.0 * se, "cov {i}{j}: {} vs {}", c[i * 3 + j], cov[i * 3 + j]);
        }
    }
    // log-density equals the closed form of a Gaussian: check against a diagonal special case.
    let feats = LinearFeatures::new(1).unwrap();
    let p = LinearGaussianPolicy::from_parts(feats, vec![1.0, -2.0, 0.5, 0.0], vec![4.0, 0.0, 0.0, 0.25]).unwrap();
    let lp = p.log_density(&[2.0], &[3.0, -1.0]).unwrap();
    // μ = (1 + 1, −2 + 0) = (2, −2); z = (0.5, 2)
    let expected = -0.5 * (0.25 + 4.0) - 0.5 * (4.0f64 * 0.25).ln() - (2.0 * std::f64::consts::PI).ln();
    assert!((lp - expected).abs() < 1e-12);
    assert!((p.entropy() - (1.0 + (2.0 * std::f64::consts::PI).ln())).abs() < 1e-12); // ½·2(1+ln2π) + ½ln 1
}

#[test]
fn features_and_policy_construction() {
    let f = ContextFeatures::new(2, vec![0.0, 0.0, 1.0, 2.0], vec![1.0, 2.0]).unwrap();
    let psi = f.eval(&[1.0, 0.0]).unwrap();
    assert_eq!(psi.len(), 3);
    assert_eq!(psi[0], 1.0);
    assert!((psi[1] - (-0.5f64).exp()).abs() < 1e-15);
    assert!((psi[2] - (-0.5f64 * 1.0).exp()).abs() < 1e-15); // (0/1)² + (−2/2)²
    assert!(ContextFeatures::new(2, vec![0.0; 3], vec![1.0, 1.0]).is_err());
    assert!(ContextFeatures::new(1, vec![0.0; 32], vec![1.0]).is_err()); // M > 31
    let too_many = prefhrl_reps::MAX_CONTEXT_DIM + 1; // more context dimensions than a message carries
    assert!(ContextFeatures::new(too_many, vec![], vec![1.0; too_many]).is_err());
    assert!(ContextFeatures::new(1, vec![0.0], vec![0.0]).is_err());
    let ctx: Vec<Vec<f64>> = (0..10).map(|i| vec![i as f64]).collect();
    let f = ContextFeatures::from_context_samples(&ctx, 10, vec![1.0], &mut rng(1)).unwrap();
    let mut c: Vec<f64> = f.centres().to_vec();
    c.sort_by(f64::total_cmp);
    assert_eq!(c, (0..10).map(|i| i as f64).collect::<Vec<_>>()); // distinct
    assert!(ContextFeatures::from_context_samples(&ctx, 11, vec![1.0], &mut rng(1)).is_err());

    let p = LinearGaussianPolicy::context_independent(f.clone(), &[1.0, 2.0], &[0.1, 0.2]).unwrap();
    assert_eq!(p.weights().len(), 11 * 2);
    assert_eq!(p.mean(&[3.3]).unwrap(), vec![1.0, 2.0]);
    assert!(LinearGaussianPolicy::from_parts(f.clone(), vec![0.0; 22], vec![1.0, 2.0, 2.0, 1.0]).is_err());
    assert!(LinearGaussianPolicy::from_parts(f.clone(), vec![0.0; 22], vec![1.0, 0.5, 0.4, 1.0]).is_err());
    assert!(LinearGaussianPolicy::from_parts(f.clone(), vec![0.0; 21], vec![1.0]).is_err());
    assert!(LinearGaussianPolicy::from_parts(f.clone(), vec![0.0; 11 * 11], vec![0.0; 121]).is_err()); // D_ω > 10 or not PD
    let (f2, w, c) = p.clone().into_parts();
    assert_eq!(LinearGaussianPolicy::from_parts(f2, w, c).unwrap(), p);
    assert!(p.mean(&[1.0, 2.0]).is_err());
}

#[test]
fn covariance_floors_hold() {
    let (policy, samples) = problem(13, 100, 1, 5, 3, 1.0);
    // A large ε collapses the weights onto few samples; the floors keep Σ from collapsing.
    let alpha = 0.6;
    let cfg = RepsConfig { epsilon: 2.5, min_covariance_fraction: Some(alpha), min_variance: vec![1e-3, 2e-3, 3e-3], ..RepsConfig::default() };
    let rep = reps_update(&policy, &samples, &cfg).unwrap();
    let new = rep.policy.covariance();
    let old = policy.covariance();
    // New − α Old and New − diag(v) are positive semi-definite: check via random directions.
    let mut r = rng(2);
    for _ in 0..500 {
        let x: Vec<f64> = (0..3).map(|_| StandardNormal.sample(&mut r)).collect();
        let q = |m: &[f64]| -> f64 { (0..3).map(|i| (0..3).map(|j| x[i] * m[i * 3 + j] * x[j]).sum::<f64>()).sum() };
        assert!(q(new) >= alpha * q(old) * (1.0 - 1e-9));
        let dv: f64 = (0..3).map(|i| cfg.min_variance[i] * x[i] * x[i]).sum();
        assert!(q(new) >= dv * (1.0 - 1e-9));
    }
    assert!(rep.covariance_floor_active);
    assert!(rep.entropy >= policy.entropy() + 1.5 * alpha.ln() - 1e-9); // ½ D_ω ln α
}

#[test]
fn entropy_bound_scales_the_fitted_covariance_to_the_bound() {
    let (policy, samples) = problem(13, 100, 1, 5, 3, 1.0);
    let cfg = RepsConfig { epsilon: 2.5, ..RepsConfig::default() };
    let free = reps_update(&policy, &samples, &cfg).unwrap();
    let drop = policy.entropy() - free.entropy;
    assert!(drop > 0.5, "the unbounded update must shrink the policy (drop {drop})");
    assert!(!free.entropy_bound_active);
    // Active bound: ΔH = −γ exactly, Σ = c Σ_free with c = exp(2 (drop − γ) / D_ω), W unchanged.
    let gamma = 0.25 * drop;
    let bounded = reps_update(&policy, &samples, &RepsConfig { max_entropy_decrease: Some(gamma), ..cfg.clone() }).unwrap();
    assert!(bounded.entropy_bound_active);
    assert!((bounded.entropy - (policy.entropy() - gamma)).abs() < 1e-9, "{} vs {}", bounded.entropy, policy.entropy() - gamma);
    let c = (2.0 * (drop - gamma) / 3.0).exp();
    for (x, y) in bounded.policy.covariance().iter().zip(free.policy.covariance()) {
        assert!((x - c * y).abs() <= 1e-9 * (1.0 + (c * y).abs()), "{x} vs {}", c * y);
    }
    assert_eq!(bounded.policy.weights(), free.policy.weights());
    assert_eq!(bounded.weights, free.weights);
    // Inactive bound (γ above the drop): the update is the unbounded one.
    let loose = reps_update(&policy, &samples, &RepsConfig { max_entropy_decrease: Some(drop + 0.1), ..cfg.clone() }).unwrap();
    assert!(!loose.entropy_bound_active);
    assert_eq!(loose.policy, free.policy);
    // γ = 0: the entropy cannot decrease.
    let zero = reps_update(&policy, &samples, &RepsConfig { max_entropy_decrease: Some(0.0), ..cfg.clone() }).unwrap();
    assert!(zero.entropy >= policy.entropy() - 1e-9);
    assert!(RepsConfig { max_entropy_decrease: Some(-1.0), ..cfg.clone() }.validate().is_err());
    assert!(RepsConfig { max_entropy_decrease: Some(f64::NAN), ..cfg }.validate().is_err());
}

/// The bound towards the previous Σ: ΔH = −γ (to the bisection's tolerance), Σ on the segment
/// between the fit and the previous Σ, and no direction wider than the wider of the two.
#[test]
fn entropy_bound_towards_the_previous_covariance_stays_between_fit_and_previous() {
    let (policy, samples) = problem(13, 100, 1, 5, 3, 1.0);
    let cfg = RepsConfig { epsilon: 2.5, ..RepsConfig::default() };
    let free = reps_update(&policy, &samples, &cfg).unwrap();
    let drop = policy.entropy() - free.entropy;
    let gamma = 0.25 * drop;
    let bounded = reps_update(&policy, &samples, &RepsConfig { max_entropy_decrease: Some(gamma), entropy_bound_shape: EntropyBoundShape::TowardsPrevious, ..cfg.clone() }).unwrap();
    assert!(bounded.entropy_bound_active);
    assert!((bounded.entropy - (policy.entropy() - gamma)).abs() < 1e-9, "{} vs {}", bounded.entropy, policy.entropy() - gamma);
    assert!(bounded.entropy >= policy.entropy() - gamma - 1e-12, "the bound holds from the feasible side");
    let (new, fit, old) = (bounded.policy.covariance(), free.policy.covariance(), policy.covariance());
    // On the segment: new = (1 − t) fit + t old with one t ∈ (0, 1) for every entry.
    let (i, _) = fit.iter().zip(old).enumerate().map(|(i, (f, o))| (i, (f - o).abs())).fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    let t = (new[i] - fit[i]) / (old[i] - fit[i]);
    assert!(t > 0.0 && t < 1.0, "t = {t}");
    for ((n, f), o) in new.iter().zip(fit).zip(old) {
        assert!((n - ((1.0 - t) * f + t * o)).abs() < 1e-9 * (1.0 + n.abs()));
    }
    let mut r = rng(3);
    for _ in 0..500 {
        let x: Vec<f64> = (0..3).map(|_| StandardNormal.sample(&mut r)).collect();
        let q = |m: &[f64]| -> f64 { (0..3).map(|i| (0..3).map(|j| x[i] * m[i * 3 + j] * x[j]).sum::<f64>()).sum() };
        assert!(q(new) <= q(fit).max(q(old)) * (1.0 + 1e-9));
    }
    assert_eq!(bounded.policy.weights(), free.policy.weights());
}

/// The variance ceiling: Σ ⪯ diag(u) after the update, and an update already under it is
/// unchanged; a ceiling below the floor is refused.
#[test]
fn covariance_ceiling_holds() {
    let (policy, samples) = problem(13, 100, 1, 5, 3, 1.0);
    let cfg = RepsConfig { epsilon: 0.5, ..RepsConfig::default() };
    let free = reps_update(&policy, &samples, &cfg).unwrap();
    let fv: Vec<f64> = (0..3).map(|j| free.policy.covariance()[j * 3 + j]).collect();
    let u: Vec<f64> = fv.iter().map(|v| 0.5 * v).collect();
    let capped = reps_update(&policy, &samples, &RepsConfig { max_variance: Some(u.clone()), ..cfg.clone() }).unwrap();
    assert!(capped.covariance_floor_active);
    let new = capped.policy.covariance();
    let mut r = rng(4);
    for _ in 0..500 {
        let x: Vec<f64> = (0..3).map(|_| StandardNormal.sample(&mut r)).collect();
        let q: f64 = (0..3).map(|i| (0..3).map(|j| x[i] * new[i * 3 + j] * x[j]).sum::<f64>()).sum();
        let du: f64 = (0..3).map(|i| u[i] * x[i] * x[i]).sum();
        assert!(q <= du * (1.0 + 1e-9), "{q} > {du}");
    }
    let high: Vec<f64> = fv.iter().map(|v| 1e3 * v).collect();
    let loose = reps_update(&policy, &samples, &RepsConfig { max_variance: Some(high), ..cfg.clone() }).unwrap();
    assert_eq!(loose.policy, free.policy);
    assert!(RepsConfig { max_variance: Some(vec![1e-12]), min_variance: vec![1e-10], ..cfg.clone() }.validate().is_err());
    assert!(RepsConfig { max_variance: Some(vec![]), ..cfg }.validate().is_err());
}

#[test]
fn covariance_from_the_first_samples_only() {
    // Real samples from a tight Gaussian, then "virtual" ones 10x wider: with covariance_samples
    // = n_real, Σ is the (uniformly) weighted covariance of the real ones alone, W uses all.
    let mut r = rng(29);
    let feats = LinearFeatures::new(1).unwrap();
    let tight = LinearGaussianPolicy::from_parts(feats, vec![1.0, -2.0, 0.5, 0.3], vec![0.04, 0.01, 0.01, 0.09]).unwrap();
    let wide = LinearGaussianPolicy::from_parts(feats, vec![1.0, -2.0, 0.5, 0.3], vec![4.0, 1.0, 1.0, 9.0]).unwrap();
    let mut samples = Vec::new();
    for (p, m) in [(&tight, 4000), (&wide, 4000)] {
        for _ in 0..m {
            let s = vec![r.random_range(-1.0..1.0)];
            samples.push(Sample { omega: p.sample(&s, &mut r).unwrap(), context: s, reward: 0.0 });
        }
    }
    let cfg = RepsConfig { covariance_correction: CovarianceCorrection::None, ..RepsConfig::default() };
    let all = fit_weighted_ml(&feats, &samples, &vec![1.0; 8000], &cfg, None).unwrap();
    let first = fit_weighted_ml(&feats, &samples, &vec![1.0; 8000], &RepsConfig { covariance_samples: Some(4000), ..cfg.clone() }, None).unwrap();
    assert_eq!(all.weights(), first.weights(), "W uses every sample");
    // The residuals of the first 4000 about the common W, weighted uniformly: the exact value.
    let mut s = [0.0; 4];
    for x in &samples[..4000] {
        let m = all.mean(&x.context).unwrap();
        let e = [x.omega[0] - m[0], x.omega[1] - m[1]];
        for a in 0..2 {
            for b in 0..2 {
                s[a * 2 + b] += e[a] * e[b] / 4000.0;
            }
        }
    }
    for (x, y) in first.covariance().iter().zip(&s) {
        assert!((x - y).abs() < 1e-12, "{x} vs {y}");
    }
    assert!((first.covariance()[0] - 0.04).abs() < 0.005 && (all.covariance()[0] - 2.02).abs() < 0.2);
}

#[test]
fn plain_ml_fit_recovers_a_linear_gaussian() {
    // ω = A s + b + noise with known Σ; uniform-weight ML with the leverage correction is unbiased.
    let mut r = rng(17);
    let feats = LinearFeatures::new(1).unwrap();
    let truth = LinearGaussianPolicy::from_parts(feats, vec![0.5, -1.0, 2.0, 0.3], vec![0.09, 0.03, 0.03, 0.04]).unwrap();
    let samples: Vec<Sample> = (0..20_000)
        .map(|_| {
            let s = vec![r.random_range(-1.0..1.0)];
            let omega = truth.sample(&s, &mut r).unwrap();
            Sample { context: s, omega, reward: 0.0 }
        })
        .collect();
    let cfg = RepsConfig::default();
    let fit = fit_weighted_ml(&feats, &samples, &vec![1.0; samples.len()], &cfg, None).unwrap();
    for (x, y) in fit.weights().iter().zip(truth.weights()) {
        assert!((x - y).abs() < 0.02, "{x} vs {y}");
    }
    for (x, y) in fit.covariance().iter().zip(truth.covariance()) {
        assert!((x - y).abs() < 0.01, "{x} vs {y}");
    }
    // Small N: the leverage correction inflates by N/(N − F) exactly for uniform weights.
    let few = &samples[..6];
    let cfg_none = RepsConfig { covariance_correction: CovarianceCorrection::None, ..RepsConfig::default() };
    let a = fit_weighted_ml(&feats, few, &[1.0; 6], &cfg, None).unwrap();
    let b = fit_weighted_ml(&feats, few, &[1.0; 6], &cfg_none, None).unwrap();
    let ratio = a.covariance()[0] / b.covariance()[0];
    assert!((ratio - 6.0 / 4.0).abs() < 1e-4, "ratio {ratio}");
}

#[test]
fn bias_only_value_features_is_episodic_reps() {
    let (policy, samples) = problem(5, 100, 2, 8, 2, 1.0);
    let cfg = RepsConfig { value_features: ValueFeatures::BiasOnly, ..RepsConfig::default() };
    let rep = reps_update(&policy, &samples, &cfg).unwrap();
    assert!(rep.nu.is_empty());
    assert!(rep.kl <= 0.5 && rep.kl >= 0.5 * (1.0 - 1e-3));
    // Weights are monotone in the reward.
    let mut idx: Vec<usize> = (0..100).collect();
    idx.sort_by(|&i, &j| samples[i].reward.total_cmp(&samples[j].reward));
    for w in idx.windows(2) {
        assert!(rep.weights[w[0]] <= rep.weights[w[1]] * (1.0 + 1e-12));
    }
}

mod prop {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn kl_never_exceeds_epsilon(seed in 0u64..10_000, n in 2usize..120, m in 0usize..12,
                                    eps in 0.01f64..3.0, log_scale in -3.0f64..6.0) {
            let (policy, mut samples) = problem(seed, n, 2, m, 2, 10f64.powf(log_scale));
            // Make some rewards heavy-tailed.
            let mut r = rng(seed + 1);
            for s in samples.iter_mut().step_by(7) {
                s.reward *= 1.0 + 50.0 * r.random::<f64>();
            }
            let cfg = RepsConfig { epsilon: eps, ..RepsConfig::default() };
            let rep = reps_update(&policy, &samples, &cfg).unwrap();
            prop_assert!(rep.kl <= eps * (1.0 + 1e-12));
            prop_assert_eq!(rep.kl_bound_active, rep.kl >= eps * (1.0 - cfg.kl_tolerance));
            // Without context features the only limit is log N (minus ties): small ε is reachable.
            if m == 0 && eps < 0.5 * (n as f64).ln() {
                prop_assert!(rep.kl_bound_active, "KL {} for ε {}", rep.kl, eps);
            }
            prop_assert!(rep.weights.iter().all(|w| w.is_finite() && *w >= 0.0));
            prop_assert!(all_finite(&rep.policy));
            prop_assert!(rep.effective_sample_size >= 1.0 - 1e-9 && rep.effective_sample_size <= n as f64 + 1e-9);
        }
    }
}

/// The cached-feature paths are the plain ones bit for bit: a draw with ψ(s) given equals the
/// draw at s from the same stream, and the update with the design Ψ given equals the update
/// that evaluates it; a design of the wrong length is refused.
#[test]
fn given_features_give_the_same_draws_and_update_bit_for_bit() {
    let (policy, samples) = problem(31, 120, 1, 10, 6, 3.0);
    let (mut a, mut b) = (rng(8), rng(8));
    let f = policy.n_features();
    let (mut psi, mut z, mut w1, mut w2) = (vec![0.0; f], vec![0.0; 6], vec![0.0; 6], vec![0.0; 6]);
    for s in [0.1, 0.5, 0.93] {
        policy.sample_into(&[s], &mut a, &mut psi, &mut z, &mut w1).unwrap();
        let cached = policy.features().eval(&[s]).unwrap();
        policy.sample_with_features(&cached, &mut b, &mut z, &mut w2).unwrap();
        assert_eq!(w1.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), w2.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    }
    let design: Vec<f64> = samples.iter().flat_map(|s| policy.features().eval(&s.context).unwrap()).collect();
    let cfg = RepsConfig { max_entropy_decrease: Some(0.2), ..RepsConfig::default() };
    let plain = reps_update(&policy, &samples, &cfg).unwrap();
    let given = prefhrl_reps::reps_update_with_features(&policy, &samples, &design, &cfg, &mut prefhrl_reps::RepsWorkspace::new()).unwrap();
    assert_eq!(plain.policy, given.policy);
    assert_eq!(plain.weights.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), given.weights.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    let short = &design[..design.len() - 1];
    assert!(matches!(
        prefhrl_reps::reps_update_with_features(&policy, &samples, short, &cfg, &mut prefhrl_reps::RepsWorkspace::new()),
        Err(RepsError::DimensionMismatch { .. })
    ));
}
