//! Behavioural tests of the preference GP: MAP optimality, evidence gradient, ranking quality,
//! calibration, the KL criterion and robustness.

use prefhrl_prefgp::normal::probit_terms;
use prefhrl_prefgp::{GammaPrior, HyperOptions, NewtonOptions, PrefGpError, PreferenceGp, PreferenceHyper, ScaleMode};
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

fn kendall_tau(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len();
    let mut s = 0.0;
    for i in 0..n {
        for j in (i + 1)..n {
            s += ((a[i] - a[j]) * (b[i] - b[j])).signum();
        }
    }
    s / (n * (n - 1) / 2) as f64
}

/// `n` uniform outcomes in `[0,1]^dim`, `m` random pairs answered by the paper's oracle
/// (`u ≻ v` iff `R(u) + ε_u > R(v) + ε_v`, `ε ~ N(0, 1)`).
fn synthetic(
    dim: usize,
    n: usize,
    m: usize,
    utility: &dyn Fn(&[f64]) -> f64,
    seed: u64,
) -> (PreferenceGp, Vec<f64>, StdRng) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut gp = PreferenceGp::new(dim, PreferenceHyper::isotropic(dim, 1.0, 1.0, 0.3)).unwrap();
    let mut truth = Vec::new();
    for _ in 0..n {
        let o: Vec<f64> = (0..dim).map(|_| rng.random::<f64>()).collect();
        truth.push(utility(&o));
        gp.add_outcome(&o).unwrap();
    }
    for _ in 0..m {
        let (a, b) = random_pair(&mut rng, n);
        let (w, l) = oracle(&mut rng, &truth, a, b);
        gp.add_preference(w, l).unwrap();
    }
    (gp, truth, rng)
}

fn random_pair(rng: &mut StdRng, n: usize) -> (usize, usize) {
    let a = rng.random_range(0..n);
    let mut b = rng.random_range(0..n - 1);
    if b >= a {
        b += 1;
    }
    (a, b)
}

fn oracle(rng: &mut StdRng, truth: &[f64], a: usize, b: usize) -> (usize, usize) {
    let ea: f64 = StandardNormal.sample(rng);
    let eb: f64 = StandardNormal.sample(rng);
    if truth[a] + ea > truth[b] + eb { (a, b) } else { (b, a) }
}

fn utility_1d(x: &[f64]) -> f64 {
    4.0 * (2.0 * std::f64::consts::PI * x[0]).sin() + 3.0 * x[0]
}

fn utility_3d(x: &[f64]) -> f64 {
    3.0 * (2.0 * x[0]).sin() + 4.0 * x[1] * x[1] - 5.0 * (x[2] - 0.4).powi(2) + 2.0 * x[0] * x[1]
}

#[test]
fn map_has_zero_gradient() {
    // Independent check in r-space with an explicit K⁻¹ on a well-conditioned problem:
    // ∇ ln p(r|D) = Aᵀ ∇_g ln Φ(A r /(√2σ_h)) − K⁻¹ r.
    let (mut gp, _, _) = synthetic(2, 15, 40, &utility_3d_2, 1);
    gp.set_hyper(PreferenceHyper::isotropic(2, 2.0, 1.0, 0.15)).unwrap();
    let rep = gp.fit().unwrap();
    assert!(rep.converged);
    let r = gp.mean_at_outcomes().to_vec();
    let n = r.len();
    let h = gp.hyper().clone();
    let k = faer::Mat::<f64>::from_fn(n, n, |i, j| {
        let (a, b) = (gp.outcome(i).unwrap(), gp.outcome(j).unwrap());
        let q: f64 = a.iter().zip(b).zip(&h.lengthscales).map(|((x, y), l)| ((x - y) / l).powi(2)).sum();
        h.sigma_f * h.sigma_f * (-0.5 * q).exp()
    });
    let rhs = faer::Mat::<f64>::from_fn(n, 1, |i, _| r[i]);
    let llt = k.llt(faer::Side::Lower).unwrap();
    let kinv_r = faer::linalg::solvers::Solve::solve(&llt, &rhs);
    let s = std::f64::consts::SQRT_2 * h.sigma_h;
    let mut grad: Vec<f64> = (0..n).map(|i| -kinv_r[(i, 0)]).collect();
    for &(v, u) in gp.preferences() {
        let d1 = probit_terms((r[v] - r[u]) / s).d1 / s;
        grad[v] += d1;
        grad[u] -= d1;
    }
    let norm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
    assert!(norm < 1e-6, "independent ‖∇ log posterior‖ = {norm:e}");

    // The model's own r-space gradient on a larger 3-D problem.
    let (mut gp, _, _) = synthetic(3, 120, 200, &utility_3d, 2);
    let rep = gp.fit().unwrap();
    let g = gp.map_gradient();
    let norm = g.iter().map(|g| g * g).sum::<f64>().sqrt();
    assert!(rep.converged && norm < 1e-6, "{rep:?}, ‖∇‖ = {norm:e}");
}

fn utility_3d_2(x: &[f64]) -> f64 {
    3.0 * (3.0 * x[0]).sin() - 2.0 * x[1]
}

#[test]
fn warm_start_needs_few_newton_steps() {
    let (mut gp, truth, mut rng) = synthetic(2, 80, 120, &utility_3d_2, 3);
    let first = gp.fit().unwrap();
    let (a, b) = random_pair(&mut rng, 80);
    let (w, l) = oracle(&mut rng, &truth, a, b);
    gp.add_preference(w, l).unwrap();
    let second = gp.fit().unwrap();
    assert!(second.newton_iterations < first.newton_iterations, "{first:?} {second:?}");
    assert!(second.gradient_norm < 1e-6);
}

#[test]
fn evidence_gradient_matches_finite_differences() {
    // M > N (singular C) in 2-D; M < N in 3-D with a large σ_f/σ_h (very confident comparisons).
    check_evidence_gradient(2, 30, 45, PreferenceHyper { sigma_f: 1.7, sigma_h: 0.8, lengthscales: vec![0.35, 0.6], linear: Vec::new() });
    check_evidence_gradient(3, 60, 40, PreferenceHyper { sigma_f: 9.0, sigma_h: 0.5, lengthscales: vec![0.2, 0.5, 1.3], linear: Vec::new() });
}

#[test]
fn evidence_gradient_with_a_linear_term_matches_finite_differences() {
    check_evidence_gradient(2, 30, 45, PreferenceHyper { sigma_f: 1.7, sigma_h: 0.8, lengthscales: vec![0.35, 0.6], linear: vec![0.7, 2.1] });
    check_evidence_gradient(3, 60, 40, PreferenceHyper { sigma_f: 2.0, sigma_h: 0.5, lengthscales: vec![0.2, 0.5, 1.3], linear: vec![3.0, 0.4, 1.1] });
}

/// With slopes w → 0 the linear term vanishes: every prediction is the SE kernel's.
#[test]
fn a_vanishing_linear_term_is_the_se_kernel() {
    let (mut se, _, _) = synthetic(2, 40, 60, &utility_3d_2, 5);
    let mut lin = se.clone();
    let h = se.hyper().clone();
    se.fit().unwrap();
    lin.set_hyper(PreferenceHyper { linear: vec![1e-9, 1e-9], ..h }).unwrap();
    for (a, b) in se.mean_at_outcomes().iter().zip(lin.mean_at_outcomes()) {
        assert!((a - b).abs() < 1e-9 * (1.0 + a.abs()), "{a} vs {b}");
    }
    let (mu_se, var_se) = se.predict(&[0.3, 0.8]).unwrap();
    let (mu_lin, var_lin) = lin.predict(&[0.3, 0.8]).unwrap();
    assert!((mu_se - mu_lin).abs() < 1e-9 && (var_se - var_lin).abs() < 1e-9);
}

/// R̄ from the published weights and slopes, `Σ_i β_i k_SE(o, o_i) + Σ_d c_d o_d`, equals the
/// model's own prediction at any outcome.
#[test]
fn the_linear_coefficients_reproduce_the_posterior_mean() {
    let (mut gp, _, _) = synthetic(2, 50, 80, &utility_3d_2, 6);
    let h = gp.hyper().clone();
    gp.set_hyper(PreferenceHyper { linear: vec![0.8, 1.5], ..h.clone() }).unwrap();
    let beta = gp.outcome_weights();
    let c = gp.linear_coefficients();
    assert_eq!(c.len(), 2);
    let se = prefhrl_gp::SeArd::new(h.sigma_f, h.lengthscales.clone()).unwrap();
    for o in [[0.1, 0.9], [0.5, 0.5], [1.7, -0.4]] {
        let (mu, _) = gp.predict(&o).unwrap();
        let mut r: f64 = (0..gp.num_outcomes()).map(|i| beta[i] * se.eval(&o, gp.outcome(i).unwrap())).sum();
        r += c[0] * o[0] + c[1] * o[1];
        assert!((mu - r).abs() < 1e-9 * (1.0 + mu.abs()), "{mu} vs {r}");
    }
    assert!(gp.clone().set_hyper(PreferenceHyper { linear: vec![1.0], ..h }).is_err(), "one slope per dimension");
}

/// A utility that is linear in the outcome, far outside the compared outcomes: the SE kernel
/// reverts to its prior there, the linear term extrapolates the trend the answers showed
/// (same σ_f, ℓ, σ_h; the evidence prefers the kernel with the trend).
#[test]
fn a_linear_term_extrapolates_a_linear_utility() {
    let lin_utility = |x: &[f64]| 3.0 * x[0] - 2.0 * x[1];
    let (mut se, _, _) = synthetic(2, 60, 150, &lin_utility, 7);
    let h = PreferenceHyper::isotropic(2, 1.0, 1.0, 0.2);
    let mut lin = se.clone();
    se.set_hyper(h.clone()).unwrap();
    lin.set_hyper(PreferenceHyper { linear: vec![2.0, 2.0], ..h }).unwrap();
    assert!(lin.log_evidence() > se.log_evidence() + 1.0, "{} vs {}", lin.log_evidence(), se.log_evidence());
    // Two outcomes 3 spans away from the data, 1 apart in the first coordinate.
    let (far_hi, far_lo) = ([4.0, 3.0], [3.0, 3.0]);
    let p_lin = lin.preference_probability(&far_hi, &far_lo).unwrap();
    let p_se = se.preference_probability(&far_hi, &far_lo).unwrap();
    assert!(p_lin > 0.8 && (p_se - 0.5).abs() < 0.01, "linear {p_lin}, SE {p_se}");
}

/// `h` with its j-th log hyper-parameter (ln σ_f, ln σ_h, ln ℓ_d…, ln w_d…) moved by `e`.
fn perturbed(h: &PreferenceHyper, j: usize, e: f64) -> PreferenceHyper {
    let (mut p, dim) = (h.clone(), h.lengthscales.len());
    match j {
        0 => p.sigma_f *= e.exp(),
        1 => p.sigma_h *= e.exp(),
        d if d < 2 + dim => p.lengthscales[d - 2] *= e.exp(),
        d => p.linear[d - 2 - dim] *= e.exp(),
    }
    p
}

fn check_evidence_gradient(dim: usize, n: usize, m: usize, h: PreferenceHyper) {
    let (gp, _, _) = synthetic(dim, n, m, &utility_3d_2, 4);
    let (v, g) = gp.log_evidence_with_gradient(&h).unwrap();
    assert!(v.is_finite());
    let eps = 1e-5;
    let perturb = |j: usize, e: f64| gp.log_evidence_with_gradient(&perturbed(&h, j, e)).unwrap().0;
    for j in 0..g.len() {
        let fd = (perturb(j, eps) - perturb(j, -eps)) / (2.0 * eps);
        assert!((fd - g[j]).abs() < 1e-5 * (1.0 + fd.abs()), "θ_{j}: analytic {} vs FD {}", g[j], fd);
    }
    // Only the ratios of σ_f and the slopes w_d to σ_h are identifiable.
    let sum: f64 = g[0] + g[1] + g[2 + dim..].iter().sum::<f64>();
    assert!(sum.abs() < 1e-9 * (1.0 + g[0].abs()));
}

#[test]
fn ranking_1d_and_3d_kendall_tau() {
    for (dim, utility, seed) in [(1usize, &utility_1d as &dyn Fn(&[f64]) -> f64, 10u64), (3, &utility_3d, 11)] {
        let (mut gp, truth, _) = synthetic(dim, 100, 200, utility, seed);
        let rep = gp.fit_hyperparameters(&HyperOptions::default()).unwrap();
        let tau = kendall_tau(gp.mean_at_outcomes(), &truth);
        eprintln!("D = {dim}: Kendall τ = {tau:.3}, θ = {:?}, ln q = {:.2}", rep.hyper, rep.log_evidence);
        assert!(tau >= 0.8, "D = {dim}: τ = {tau}");
    }
}

#[test]
fn predictive_preferences_are_calibrated() {
    let (mut gp, truth, mut rng) = synthetic(2, 100, 200, &utility_3d_2, 20);
    gp.fit_hyperparameters(&HyperOptions::default()).unwrap();
    let bins = 5;
    let mut sum_p = vec![0.0; bins];
    let mut wins = vec![0.0; bins];
    let mut count = vec![0usize; bins];
    for _ in 0..6000 {
        let (a, b) = random_pair(&mut rng, 100);
        let p = gp.preference_probability_indices(a, b).unwrap();
        let (w, _) = oracle(&mut rng, &truth, a, b);
        let bin = ((p * bins as f64) as usize).min(bins - 1);
        sum_p[bin] += p;
        wins[bin] += f64::from(u8::from(w == a));
        count[bin] += 1;
    }
    for bin in 0..bins {
        if count[bin] < 100 {
            continue;
        }
        let (mean_p, freq) = (sum_p[bin] / count[bin] as f64, wins[bin] / count[bin] as f64);
        eprintln!("bin {bin}: n = {}, predicted {mean_p:.3}, observed {freq:.3}", count[bin]);
        assert!((mean_p - freq).abs() < 0.05, "bin {bin}: predicted {mean_p}, observed {freq}");
    }
}

#[test]
fn kl_criterion_is_nonnegative_and_falls_when_pair_is_asked_again() {
    let (mut gp, truth, mut rng) = synthetic(2, 40, 30, &utility_3d_2, 30);
    gp.fit().unwrap();
    let (r, s) = (3, 17);
    let mut last = gp.expected_information_gain(r, s).unwrap();
    assert!(last > 0.0);
    for round in 0..5 {
        let (w, l) = oracle(&mut rng, &truth, r, s);
        gp.add_preference(w, l).unwrap();
        assert!(matches!(gp.expected_information_gain(r, s), Err(PrefGpError::Stale { pending: 1 })));
        gp.fit().unwrap();
        let now = gp.expected_information_gain(r, s).unwrap();
        assert!(now >= 0.0 && now < last, "round {round}: {now} !< {last}");
        last = now;
    }
    // Non-negative over many random pairs.
    for _ in 0..30 {
        let (a, b) = random_pair(&mut rng, 40);
        let e = gp.expected_information_gain(a, b).unwrap();
        assert!(e >= 0.0 && e.is_finite());
    }
}

#[test]
fn single_outcome_and_no_preferences() {
    let mut gp = PreferenceGp::new(3, PreferenceHyper::isotropic(3, 1.0, 1.0, 1.0)).unwrap();
    let i = gp.add_outcome(&[0.1, 0.2, 0.3]).unwrap();
    let rep = gp.fit().unwrap();
    assert_eq!(rep.preferences, 0);
    assert_eq!(gp.mean_at_outcomes(), &[0.0]);
    let (m, v) = gp.predict(&[0.0, 0.0, 0.0]).unwrap();
    assert_eq!((m, v), (0.0, 1.0));
    assert_eq!(gp.add_preference(i, i), Err(PrefGpError::SelfPair { index: 0 }));
    assert_eq!(gp.add_preference(0, 1), Err(PrefGpError::UnknownOutcome { index: 1, count: 1 }));
    assert_eq!(gp.expected_information_gain(0, 0), Err(PrefGpError::SelfPair { index: 0 }));
    // Hyper-parameter fit with no data keeps a valid model.
    let h = gp.fit_hyperparameters(&HyperOptions::default()).unwrap();
    assert!(h.log_evidence.is_finite());
    // A second outcome: the prior criterion is positive.
    gp.add_outcome(&[0.9, 0.2, 0.3]).unwrap();
    let e = gp.expected_information_gain(0, 1).unwrap();
    assert!(e > 0.0 && e.is_finite());
    assert!((gp.preference_probability_indices(0, 1).unwrap() - 0.5).abs() < 1e-12);
}

#[test]
fn invalid_inputs_are_typed_errors() {
    assert_eq!(PreferenceGp::new(0, PreferenceHyper::isotropic(0, 1.0, 1.0, 1.0)).err(), Some(PrefGpError::ZeroDimension));
    let bad = PreferenceHyper { sigma_f: -1.0, sigma_h: 1.0, lengthscales: vec![1.0], linear: Vec::new() };
    assert!(matches!(PreferenceGp::new(1, bad), Err(PrefGpError::InvalidHyper { name: "sigma_f", .. })));
    let mut gp = PreferenceGp::new(2, PreferenceHyper::isotropic(2, 1.0, 1.0, 1.0)).unwrap();
    assert_eq!(gp.add_outcome(&[1.0]), Err(PrefGpError::DimensionMismatch { expected: 2, got: 1 }));
    assert!(matches!(gp.add_outcome(&[1.0, f64::NAN]), Err(PrefGpError::NonFiniteOutcome { component: 1, .. })));
    assert!(gp.predict(&[0.0, f64::INFINITY]).is_err());
    assert!(matches!(
        gp.set_hyper(PreferenceHyper::isotropic(3, 1.0, 1.0, 1.0)),
        Err(PrefGpError::LengthscaleCount { expected: 2, got: 3 })
    ));
}

fn assert_all_finite(gp: &PreferenceGp) {
    assert!(gp.mean_at_outcomes().iter().all(|v| v.is_finite()));
    for i in 0..gp.num_outcomes() {
        let (m, v) = gp.predict(gp.outcome(i).unwrap()).unwrap();
        assert!(m.is_finite() && v.is_finite() && v >= 0.0);
    }
}

#[test]
fn duplicate_outcomes_and_conflicting_preferences() {
    let mut gp = PreferenceGp::new(2, PreferenceHyper::isotropic(2, 1.0, 1.0, 0.5)).unwrap();
    for _ in 0..5 {
        gp.add_outcome(&[0.5, 0.5]).unwrap();
    }
    gp.add_outcome(&[0.0, 0.0]).unwrap();
    // Preferences among identical outcomes (K and C singular), repeated and contradicting.
    for _ in 0..10 {
        gp.add_preference(0, 1).unwrap();
        gp.add_preference(1, 0).unwrap();
        gp.add_preference(2, 5).unwrap();
        gp.add_preference(5, 3).unwrap();
    }
    gp.add_preference(4, 5).unwrap();
    let rep = gp.fit().unwrap();
    assert!(rep.converged && rep.log_evidence.is_finite(), "{rep:?}");
    assert_all_finite(&gp);
    let m = gp.mean_at_outcomes();
    for i in 1..5 {
        assert!((m[i] - m[0]).abs() < 1e-9, "duplicates get the same reward: {m:?}");
    }
    let e = gp.expected_information_gain(0, 1).unwrap();
    assert!(e.is_finite() && e >= 0.0);
    let e = gp.expected_information_gain(0, 5).unwrap();
    assert!(e.is_finite() && e >= 0.0);
    let h = gp.fit_hyperparameters(&HyperOptions::default()).unwrap();
    assert!(h.log_evidence.is_finite());
    assert_all_finite(&gp);

    // Perfectly one-sided, many times: z grows but ln Φ and the ratio stay finite.
    let mut gp = PreferenceGp::new(1, PreferenceHyper::isotropic(1, 50.0, 0.01, 1.0)).unwrap();
    gp.add_outcome(&[0.0]).unwrap();
    gp.add_outcome(&[1.0]).unwrap();
    for _ in 0..50 {
        gp.add_preference(1, 0).unwrap();
    }
    gp.add_preference(0, 1).unwrap();
    gp.fit().unwrap();
    assert_all_finite(&gp);
    assert!(gp.expected_information_gain(0, 1).unwrap().is_finite());
}

#[test]
fn outcomes_of_scale_1e6() {
    let (gp_unit, truth, _) = synthetic(2, 60, 100, &utility_3d_2, 40);
    let mut gp = PreferenceGp::new(2, PreferenceHyper::isotropic(2, 1.0, 1.0, 1.0)).unwrap();
    for i in 0..gp_unit.num_outcomes() {
        let o: Vec<f64> = gp_unit.outcome(i).unwrap().iter().map(|x| x * 1e6 + 3e6).collect();
        gp.add_outcome(&o).unwrap();
    }
    for &(w, l) in gp_unit.preferences() {
        gp.add_preference(w, l).unwrap();
    }
    // With ℓ = 1 every outcome is independent: still finite.
    gp.fit().unwrap();
    assert_all_finite(&gp);
    assert!(gp.expected_information_gain(0, 1).unwrap().is_finite());
    // The length-scale bounds follow the data span, so the fit recovers the structure.
    gp.fit_hyperparameters(&HyperOptions::default()).unwrap();
    assert_all_finite(&gp);
    let tau = kendall_tau(gp.mean_at_outcomes(), &truth);
    assert!(tau > 0.6, "τ = {tau}, θ = {:?}", gp.hyper());
    // Huge σ_f / σ_h as well.
    gp.set_hyper(PreferenceHyper { sigma_f: 1e6, sigma_h: 1e-3, lengthscales: vec![1e5, 1e5], linear: Vec::new() }).unwrap();
    assert_all_finite(&gp);
}

#[test]
fn scale_modes_agree_on_the_ratio() {
    let (gp0, _, _) = synthetic(1, 40, 60, &utility_1d, 50);
    let mut a = gp0.clone();
    let mut b = gp0.clone();
    let ra = a.fit_hyperparameters(&HyperOptions::default()).unwrap();
    let rb = b.fit_hyperparameters(&HyperOptions { scale: ScaleMode::FitSigmaH, ..Default::default() }).unwrap();
    let (qa, qb) = (ra.hyper.sigma_f / ra.hyper.sigma_h, rb.hyper.sigma_f / rb.hyper.sigma_h);
    assert!((ra.log_evidence - rb.log_evidence).abs() < 1e-3, "{ra:?} {rb:?}");
    assert!((qa / qb - 1.0).abs() < 0.05, "{qa} vs {qb}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn criterion_nonnegative_and_probabilities_valid(seed in 0u64..10_000, n in 2usize..12, m in 0usize..20) {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut gp = PreferenceGp::new(2, PreferenceHyper::isotropic(2, 1.5, 0.7, 0.4)).unwrap();
        for _ in 0..n {
            // Coarse grid → frequent duplicates.
            let o = [f64::from(rng.random_range(0..4u8)) / 3.0, f64::from(rng.random_range(0..4u8)) / 3.0];
            gp.add_outcome(&o).unwrap();
        }
        for _ in 0..m {
            let (a, b) = random_pair(&mut rng, n);
            gp.add_preference(a, b).unwrap();
        }
        gp.fit().unwrap();
        let (a, b) = random_pair(&mut rng, n);
        let e = gp.expected_information_gain(a, b).unwrap();
        prop_assert!(e.is_finite() && e >= 0.0);
        let p = gp.preference_probability_indices(a, b).unwrap();
        let q = gp.preference_probability_indices(b, a).unwrap();
        prop_assert!((p + q - 1.0).abs() < 1e-12 && (0.0..=1.0).contains(&p));
        // Stationarity on the prior's support: exact duplicate outcomes share one latent value
        // (their difference has zero prior variance), so only the gradient summed over each
        // group of identical outcomes must vanish (a preference between two duplicates carries
        // no information and leaves equal and opposite, unidentified components).
        let g = gp.map_gradient();
        let mut groups: Vec<(Vec<f64>, f64)> = Vec::new();
        for (i, gi) in g.iter().enumerate() {
            let o = gp.outcome(i).unwrap().to_vec();
            match groups.iter_mut().find(|(x, _)| *x == o) {
                Some((_, s)) => *s += gi,
                None => groups.push((o, *gi)),
            }
        }
        prop_assert!(groups.iter().map(|(_, s)| s * s).sum::<f64>().sqrt() < 1e-6);
    }
}

/// `R̄(o) = Σ_i β_i k(o, o_i)` with [`PreferenceGp::outcome_weights`] and the kernel written out
/// here equals [`PreferenceGp::predict`] at new outcomes and `mean_at_outcomes` at the stored
/// ones (what another process evaluates from the published weights).
#[test]
fn outcome_weights_reproduce_the_posterior_mean() {
    let (mut gp, _, mut rng) = synthetic(2, 40, 80, &utility_3d_2, 7);
    gp.set_hyper(PreferenceHyper { sigma_f: 1.7, sigma_h: 0.8, lengthscales: vec![0.2, 0.45], linear: Vec::new() }).unwrap();
    gp.fit().unwrap();
    let beta = gp.outcome_weights();
    let h = gp.hyper().clone();
    let mean_at = |o: &[f64]| -> f64 {
        (0..gp.num_outcomes())
            .map(|i| {
                let x = gp.outcome(i).unwrap();
                let q: f64 = o.iter().zip(x).zip(&h.lengthscales).map(|((a, b), l)| ((a - b) / l).powi(2)).sum();
                beta[i] * h.sigma_f * h.sigma_f * (-0.5 * q).exp()
            })
            .sum()
    };
    for _ in 0..50 {
        let o = [rng.random::<f64>() * 1.4 - 0.2, rng.random::<f64>() * 1.4 - 0.2];
        let (mu, _) = gp.predict(&o).unwrap();
        assert!((mean_at(&o) - mu).abs() < 1e-9 * (1.0 + mu.abs()), "{} vs {mu}", mean_at(&o));
    }
    for i in 0..gp.num_outcomes() {
        let o = gp.outcome(i).unwrap().to_vec();
        let r = gp.mean_at_outcomes()[i];
        assert!((mean_at(&o) - r).abs() < 1e-6 * (1.0 + r.abs()), "outcome {i}: {} vs {r}", mean_at(&o));
    }
}

/// The 300 outcomes / 300 preferences of `tests/data` (its README says how they were made).
fn shared_data() -> PreferenceGp {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let rows = |name: &str| -> Vec<Vec<f64>> {
        let text = std::fs::read_to_string(dir.join(name)).unwrap();
        text.lines().skip(1).map(|l| l.split(',').map(|v| v.trim().parse::<f64>().unwrap()).collect()).collect()
    };
    let mut gp = PreferenceGp::new(3, PreferenceHyper::isotropic(3, 1.0, 1.0, 1.0)).unwrap();
    for o in rows("outcomes_300.csv") {
        gp.add_outcome(&o).unwrap();
    }
    for p in rows("preferences_300.csv") {
        gp.add_preference(p[0] as usize, p[1] as usize).unwrap();
    }
    gp
}

/// The MAP-II objective `ln q + Σ_d ln p(ℓ_d)` with a Gamma length-scale prior: its gradient
/// matches central differences of its value (in `ln θ`), and its prior part is exactly
/// `(a − 1) ln ℓ − b ℓ` summed (the evidence's gradient is checked above).
#[test]
fn evidence_with_a_lengthscale_prior_matches_finite_differences() {
    let (gp, _, _) = synthetic(3, 60, 40, &utility_3d_2, 4);
    let prior = GammaPrior { concentration: 2.4, rate: 2.7 };
    for h in [
        PreferenceHyper { sigma_f: 9.0, sigma_h: 0.5, lengthscales: vec![0.2, 0.5, 1.3], linear: Vec::new() },
        PreferenceHyper { sigma_f: 2.0, sigma_h: 1.0, lengthscales: vec![0.9, 3.0, 0.4], linear: vec![0.3, 0.4, 1.1] },
    ] {
        let (v, g) = gp.log_evidence_with_prior_and_gradient(&h, Some(&prior)).unwrap();
        let (v0, g0) = gp.log_evidence_with_gradient(&h).unwrap();
        let lp: f64 = h.lengthscales.iter().map(|l| 1.4 * l.ln() - 2.7 * l).sum();
        assert!((v - v0 - lp).abs() <= 1e-12 * (1.0 + v.abs()), "{v} vs {v0} + {lp}");
        for (d, l) in h.lengthscales.iter().enumerate() {
            assert!((g[2 + d] - g0[2 + d] - (1.4 - 2.7 * l)).abs() <= 1e-12 * (1.0 + g[2 + d].abs()));
        }
        let eps = 1e-5;
        let value = |j: usize, e: f64| gp.log_evidence_with_prior_and_gradient(&perturbed(&h, j, e), Some(&prior)).unwrap().0;
        for j in 0..g.len() {
            let fd = (value(j, eps) - value(j, -eps)) / (2.0 * eps);
            assert!((fd - g[j]).abs() < 1e-5 * (1.0 + fd.abs()), "θ_{j}: analytic {} vs FD {}", g[j], fd);
        }
    }
}

/// With BoTorch's length-scale prior the fit (fast, one start) ends at a stationary point of
/// the MAP-II objective (projected gradient ≈ 0 in the fitted `ln σ_f`, `ln ℓ_d`), whose
/// objective is above the ML-II optimum's, with shorter length-scales than ML-II's on the
/// shared data; the default search reaches the same point.
#[test]
fn lengthscale_prior_fit_is_a_stationary_point_of_the_map_ii_objective() {
    let prior = GammaPrior::BOTORCH_LENGTHSCALE;
    let mut ml = shared_data();
    let rml = ml.fit_hyperparameters(&HyperOptions { restarts: 0, ..HyperOptions::fast() }).unwrap();
    let mut map = shared_data();
    let rmap = map.fit_hyperparameters(&HyperOptions { restarts: 0, ..HyperOptions::fast_botorch_prior() }).unwrap();
    let mut map_default = shared_data();
    let rdef = map_default
        .fit_hyperparameters(&HyperOptions { restarts: 0, lengthscale_prior: Some(prior), ..HyperOptions::default() })
        .unwrap();
    let (v, g) = map.log_evidence_with_prior_and_gradient(&rmap.hyper, Some(&prior)).unwrap();
    assert!((v - rmap.log_evidence - rmap.log_prior).abs() < 1e-6, "{v} vs {} + {}", rmap.log_evidence, rmap.log_prior);
    for (j, gj) in g.iter().enumerate().filter(|&(j, _)| j != 1) {
        assert!(gj.abs() < 1e-2, "∂_{j} = {gj} at {:?}", rmap.hyper);
    }
    let ml_objective = map.log_evidence_with_prior_and_gradient(&rml.hyper, Some(&prior)).unwrap().0;
    assert!(v > ml_objective, "MAP-II {v} vs ML-II θ {ml_objective}");
    for d in 0..3 {
        assert!(rmap.hyper.lengthscales[d] < rml.hyper.lengthscales[d], "{:?} vs {:?}", rmap.hyper, rml.hyper);
    }
    let vdef = rdef.log_evidence + rdef.log_prior;
    assert!((vdef - v).abs() < 1e-3, "default search {vdef} vs fast {v}");
    eprintln!("ML-II {:?} (ln q {:.4}); MAP-II {:?} (ln q {:.4}, ln p {:.4})", rml.hyper, rml.log_evidence, rmap.hyper, rmap.log_evidence, rmap.log_prior);
}

/// Near the MAP the Armijo test compares gains below `Ψ`'s rounding; with
/// `full_steps_at_rounding` Newton takes the full step there. From warm starts close to the MAP
/// (the MAP at nearby hyper-parameters) it converges to the default's MAP, never in more steps
/// and in fewer over the set (the default halves its steps at `‖∇‖ ≈ 1e-8` on this data).
#[test]
fn full_newton_steps_at_rounding_reach_the_same_map() {
    let fitted = PreferenceHyper { sigma_f: 11.99, sigma_h: 1.0, lengthscales: vec![3.02, 2.64, 1.57], linear: Vec::new() };
    let (mut total_default, mut total_full) = (0, 0);
    for eps in [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2] {
        let near = PreferenceHyper {
            sigma_f: fitted.sigma_f * (1.0 - eps),
            lengthscales: fitted.lengthscales.iter().map(|l| l * (1.0 + eps)).collect(),
            ..fitted.clone()
        };
        let mut runs = Vec::new();
        for full in [false, true] {
            let mut gp = shared_data();
            gp.set_newton_options(NewtonOptions { full_steps_at_rounding: full, ..NewtonOptions::default() }).unwrap();
            gp.set_hyper(fitted.clone()).unwrap();
            let rep = gp.set_hyper(near.clone()).unwrap();
            runs.push((rep, gp.mean_at_outcomes().to_vec()));
        }
        let ((def, mean_def), (full, mean_full)) = (&runs[0], &runs[1]);
        assert!(full.converged && full.gradient_norm <= 1e-10, "ε {eps}: {full:?}");
        assert!(full.newton_iterations <= def.newton_iterations, "ε {eps}: {} vs {}", full.newton_iterations, def.newton_iterations);
        let scale = mean_def.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        for (a, b) in mean_def.iter().zip(mean_full) {
            assert!((a - b).abs() <= 1e-8 * scale, "ε {eps}: {a} vs {b}");
        }
        total_default += def.newton_iterations;
        total_full += full.newton_iterations;
    }
    assert!(total_full < total_default, "full steps {total_full} vs default {total_default}");
}

/// The answer's mutual information from the pair's predictive distribution and the paper's
/// expected KL (two Laplace refits) estimate the same quantity: over random pairs of a fitted
/// model they agree to a few hundredths of a nat and rank the pairs alike.
#[test]
fn answer_information_agrees_with_the_expected_kl() {
    let (mut gp, _, mut rng) = synthetic(2, 60, 40, &utility_3d_2, 8);
    gp.fit().unwrap();
    let (mut fast, mut exact) = (Vec::new(), Vec::new());
    for _ in 0..40 {
        let (a, b) = random_pair(&mut rng, 60);
        fast.push(gp.answer_information(a, b).unwrap());
        exact.push(gp.expected_information_gain(a, b).unwrap());
    }
    let worst = fast.iter().zip(&exact).map(|(f, e)| (f - e).abs()).fold(0.0, f64::max);
    let tau = kendall_tau(&fast, &exact);
    eprintln!("largest difference {worst:.4} nats, Kendall τ {tau:.3}");
    assert!(worst < 0.05 && tau > 0.8, "largest difference {worst}, τ {tau}");
}

/// The range in each of two dimensions of the outcomes that appear in preferences (what the
/// hyper-parameter bounds are relative to).
fn compared_spans(gp: &PreferenceGp) -> [f64; 2] {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for &(v, u) in gp.preferences() {
        for i in [v, u] {
            let x = gp.outcome(i).unwrap();
            for d in 0..2 {
                lo[d] = lo[d].min(x[d]);
                hi[d] = hi[d].max(x[d]);
            }
        }
    }
    [hi[0] - lo[0], hi[1] - lo[1]]
}

/// 150 preferences over 60 outcomes in [0, 1]² from `utility` (seed `seed`), the linear kernel
/// switched on with unit slope stds (the set-up of the linear-slope tests below).
fn with_unit_slopes(utility: &dyn Fn(&[f64]) -> f64, seed: u64) -> PreferenceGp {
    let (mut gp, _, _) = synthetic(2, 60, 150, utility, seed);
    let h = gp.hyper().clone();
    gp.set_hyper(PreferenceHyper { linear: vec![1.0, 1.0], ..h }).unwrap();
    gp
}

/// `HyperOptions::tie_linear`: one fitted scale w for every slope, w_d = w / span_d; the fit
/// raises the evidence from its start, and a dimension with a weak effect keeps the shared
/// scale instead of being pruned.
#[test]
fn tied_linear_slopes_share_one_scale() {
    let weak = |x: &[f64]| 3.0 * x[0] - 0.3 * x[1];
    let mut gp = with_unit_slopes(&weak, 9);
    let start = gp.log_evidence();
    let rep = gp.fit_hyperparameters(&HyperOptions { tie_linear: true, ..HyperOptions::default() }).unwrap();
    assert!(rep.log_evidence >= start, "{} < {start}", rep.log_evidence);
    // The spans of the compared outcomes (uniform in [0, 1]²: both close to 1).
    let span = compared_spans(&gp);
    let w = &rep.hyper.linear;
    let (a, b) = (w[0] * span[0], w[1] * span[1]);
    assert!((a - b).abs() < 1e-12 * a, "w_d · span_d differ: {a} vs {b}");
}

/// `HyperOptions::linear_floor`: no fitted slope scale falls below floor · σ_h / span_d (the
/// weak dimension of a nearly one-dimensional utility is pruned with the default floor), and a
/// floor outside (0, 100) is a typed error.
#[test]
fn the_linear_floor_bounds_every_slope_scale() {
    let weak = |x: &[f64]| 3.0 * x[0] - 0.05 * x[1];
    let mut gp = with_unit_slopes(&weak, 10);
    let floor = 0.3;
    let rep = gp.clone().fit_hyperparameters(&HyperOptions { linear_floor: floor, ..HyperOptions::default() }).unwrap();
    let span = compared_spans(&gp);
    for d in 0..2 {
        let bound = floor * rep.hyper.sigma_h / span[d];
        assert!(rep.hyper.linear[d] >= bound * (1.0 - 1e-9), "w_{d} = {} below {bound}", rep.hyper.linear[d]);
    }
    assert!(matches!(
        gp.fit_hyperparameters(&HyperOptions { linear_floor: 0.0, ..HyperOptions::default() }),
        Err(prefhrl_prefgp::PrefGpError::InvalidOption(_))
    ));
}

/// `HyperOptions::linear_ceiling`: answers that a steep trend all but decides (utility
/// 200·x0 against unit preference noise, so the better outcome nearly always wins) push the
/// default fit's slope scale far above the truth's order; with a ceiling no fitted scale
/// exceeds ceiling · σ_h / span_d, and a ceiling at or below the floor is a typed error.
#[test]
fn the_linear_ceiling_bounds_every_slope_scale() {
    let steep = |x: &[f64]| 200.0 * x[0] + 1.0 * x[1];
    let mut gp = with_unit_slopes(&steep, 11);
    let span = compared_spans(&gp);
    let ceiling = 5.0;
    let free = gp.clone().fit_hyperparameters(&HyperOptions::default()).unwrap();
    let free_0 = free.hyper.linear[0] * span[0] / free.hyper.sigma_h;
    assert!(free_0 > 2.0 * ceiling, "the default fit's w_0 = {free_0} σ_h/span: the ceiling would not bind");
    let rep = gp.clone().fit_hyperparameters(&HyperOptions { linear_ceiling: ceiling, ..HyperOptions::default() }).unwrap();
    for d in 0..2 {
        let bound = ceiling * rep.hyper.sigma_h / span[d];
        assert!(rep.hyper.linear[d] <= bound * (1.0 + 1e-9), "w_{d} = {} above {bound}", rep.hyper.linear[d]);
    }
    assert!(matches!(
        gp.fit_hyperparameters(&HyperOptions { linear_ceiling: 1e-3, ..HyperOptions::default() }),
        Err(prefhrl_prefgp::PrefGpError::InvalidOption(_))
    ));
}

/// `linear_slope_covariance`: with the SE part switched off (σ_f → 0) the kernel is the
/// linear one alone, and the posterior variance of R̄(o) − R̄(o′) from `predict_pair` equals
/// (o − o′)ᵀ Σ_c (o − o′); Σ_c is symmetric, positive definite and below its prior diag(w²),
/// and more answers shrink it.
#[test]
fn the_slope_covariance_is_the_trend_part_of_the_pair_variance() {
    let utility = |x: &[f64]| 2.0 * x[0] - 0.5 * x[1];
    let mut few = Vec::new();
    for (m, seed) in [(20, 12), (200, 13)] {
        let (mut gp, _, mut rng) = synthetic(2, 40, m, &utility, seed);
        let h = gp.hyper().clone();
        gp.set_hyper(PreferenceHyper { sigma_f: 1e-7, linear: vec![1.5, 0.8], ..h }).unwrap();
        gp.fit().unwrap();
        let cov = gp.linear_slope_covariance();
        assert_eq!(cov.len(), 4);
        assert!((cov[1] - cov[2]).abs() <= 1e-12 * cov[0].abs(), "{cov:?}");
        assert!(cov[0] > 0.0 && cov[3] > 0.0 && cov[0] * cov[3] > cov[1] * cov[2], "{cov:?}");
        assert!(cov[0] < 1.5 * 1.5 && cov[3] < 0.8 * 0.8, "{cov:?}");
        for _ in 0..10 {
            let (a, b): ([f64; 2], [f64; 2]) = (rng.random(), rng.random());
            let (_, c) = gp.predict_pair(&a, &b).unwrap();
            let pair = c[0][0] + c[1][1] - 2.0 * c[0][1];
            let d = [a[0] - b[0], a[1] - b[1]];
            let trend = d[0] * d[0] * cov[0] + 2.0 * d[0] * d[1] * cov[1] + d[1] * d[1] * cov[3];
            assert!((pair - trend).abs() <= 1e-8 * trend.max(1e-12) + 1e-12, "m = {m}: {pair} vs {trend}");
        }
        if m == 20 {
            few = cov;
        } else {
            assert!(cov[0] < 0.5 * few[0] && cov[3] < 0.5 * few[3], "200 answers: {cov:?}, 20: {few:?}");
        }
    }
    // Without a linear term: empty.
    let (gp, _, _) = synthetic(2, 10, 10, &utility, 14);
    assert!(gp.linear_slope_covariance().is_empty());
}

/// `answer_information_with_trend`: with no trend it is bit-identical to
/// `answer_information_against`; with one it is the closed form at the widened variance; and
/// after a fit that prunes a weak dimension's slope, the trend makes a pair that contrasts only
/// that dimension more informative than it was, while the untouched dimension's pair keeps
/// (almost) its information.
#[test]
fn a_question_trend_widens_the_pruned_dimension() {
    let weak = |x: &[f64]| 3.0 * x[0] - 0.05 * x[1];
    let mut gp = with_unit_slopes(&weak, 10);
    gp.fit_hyperparameters(&HyperOptions::default()).unwrap();
    let pruned = gp.hyper().linear.clone();
    let span = compared_spans(&gp);
    assert!(pruned[1] * span[1] < 0.1 * pruned[0] * span[0], "weak slope not pruned: {pruned:?}");
    // Outcome r and two partners: one differs from r only in x1 (the pruned dimension), one
    // only in x0 by an amount of the same estimated utility change's order.
    let r = gp.add_outcome(&[0.5, 0.2]).unwrap();
    let along_weak = gp.add_outcome(&[0.5, 0.9]).unwrap();
    let along_strong = gp.add_outcome(&[0.7, 0.2]).unwrap();
    gp.fit().unwrap();
    let partners = [along_weak, along_strong];
    let plain: Vec<f64> = gp.answer_information_against(r, &partners).into_iter().map(Result::unwrap).collect();
    let none: Vec<f64> = gp.answer_information_with_trend(r, &partners, &[]).into_iter().map(Result::unwrap).collect();
    assert_eq!(plain, none);
    let sigma_h = gp.hyper().sigma_h;
    let trend: Vec<f64> = span.iter().map(|s| (sigma_h / s).powi(2)).collect();
    let widened: Vec<f64> = gp.answer_information_with_trend(r, &partners, &trend).into_iter().map(Result::unwrap).collect();
    // The closed form at var + Σ_d trend_d Δ_d², from the pair's own predictive distribution.
    let t = 2f64.sqrt() * sigma_h;
    for (k, &s) in partners.iter().enumerate() {
        let (a, b) = (gp.outcome(r).unwrap().to_vec(), gp.outcome(s).unwrap().to_vec());
        let (mu, cov) = gp.predict_pair(&a, &b).unwrap();
        let extra: f64 = (0..2).map(|d| trend[d] * (a[d] - b[d]).powi(2)).sum();
        let expect = prefhrl_prefgp::answer_information_of(mu[0] - mu[1], cov[0][0] + cov[1][1] - 2.0 * cov[0][1] + extra, t);
        assert!((widened[k] - expect).abs() < 1e-12, "partner {k}: {} vs {expect}", widened[k]);
    }
    assert!(widened[0] > 2.0 * plain[0], "pruned dimension's pair: {} → {}", plain[0], widened[0]);
    assert!(widened[0] > widened[1], "the pruned dimension's contrast should be the question: {widened:?}");
}
