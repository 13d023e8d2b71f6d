//! Contextual CMA-ES: reference properties of the update (module docs of `prefhrl_reps::ccmaes`).

use prefhrl_reps::{CcmaesConfig, CcmaesState, LinearFeatures, LinearGaussianPolicy, Sample, ccmaes_update};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn draw(policy: &LinearGaussianPolicy<LinearFeatures>, n: usize, rng: &mut ChaCha8Rng, reward: impl Fn(f64, &[f64]) -> f64) -> Vec<Sample> {
    (0..n)
        .map(|_| {
            let s = -1.0 + 2.0 * rng.random::<f64>();
            let w = policy.sample(&[s], rng).expect("valid policy");
            let r = reward(s, &w);
            Sample { context: vec![s], omega: w, reward: r }
        })
        .collect()
}

fn is_spd(c: &[f64], d: usize) -> bool {
    let mut sym = true;
    for a in 0..d {
        for b in 0..d {
            sym &= c[a * d + b] == c[b * d + a];
        }
    }
    let m = faer::Mat::<f64>::from_fn(d, d, |a, b| c[a * d + b]);
    let ev = m.self_adjoint_eigen(faer::Side::Lower).expect("eigen");
    sym && (0..d).all(|k| ev.S().column_vector()[k] > 0.0)
}

/// R = −‖ω − (A s + b)‖²: the mean W = (b; A) of a policy on ψ(s) = (1, s) must reach the
/// context-dependent optimum, and the spread must shrink towards it.
#[test]
fn reaches_the_contextual_optimum_of_a_quadratic() {
    let a = [0.8, -1.5, 0.3];
    let b = [1.0, 2.0, -0.5];
    let opt = |s: f64| [a[0] * s + b[0], a[1] * s + b[1], a[2] * s + b[2]];
    for seed in 0..3 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let feats = LinearFeatures::new(1).expect("1-d");
        let mut policy = LinearGaussianPolicy::context_independent(feats, &[0.0; 3], &[1.0; 3]).expect("valid");
        let mut state = CcmaesState::from_policy(&policy);
        let cfg = CcmaesConfig::default();
        for _ in 0..300 {
            let samples = draw(&policy, 20, &mut rng, |s, w| {
                let o = opt(s);
                -w.iter().zip(&o).map(|(x, y)| (x - y).powi(2)).sum::<f64>()
            });
            policy = ccmaes_update(&policy, &mut state, &samples, &cfg).expect("update").policy;
        }
        let w = policy.weights();
        for j in 0..3 {
            assert!((w[j] - b[j]).abs() < 1e-3, "seed {seed}: bias {j}: {} vs {}", w[j], b[j]);
            assert!((w[3 + j] - a[j]).abs() < 1e-3, "seed {seed}: slope {j}: {} vs {}", w[3 + j], a[j]);
        }
        assert!(policy.std_devs().iter().all(|&s| s < 1e-3), "seed {seed}: std {:?}", policy.std_devs());
    }
}

/// On a linear slope R = gᵀω the cumulative step-size control must grow σ (the selected steps
/// are correlated across generations), and the mean must move along g.
#[test]
fn step_size_grows_on_a_linear_slope() {
    let g = [1.0, -2.0, 0.5, 0.0];
    for seed in 0..3 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let feats = LinearFeatures::new(1).expect("1-d");
        let mut policy = LinearGaussianPolicy::context_independent(feats, &[0.0; 4], &[0.1; 4]).expect("valid");
        let mut state = CcmaesState::from_policy(&policy);
        let cfg = CcmaesConfig::default();
        let mut sigmas = vec![state.sigma];
        for _ in 0..15 {
            let samples = draw(&policy, 16, &mut rng, |_, w| w.iter().zip(&g).map(|(x, y)| x * y).sum());
            policy = ccmaes_update(&policy, &mut state, &samples, &cfg).expect("update").policy;
            sigmas.push(state.sigma);
        }
        assert!(sigmas[15] > 3.0 * sigmas[0], "seed {seed}: σ {sigmas:?}");
        let progress: f64 = policy.weights()[..4].iter().zip(&g).map(|(x, y)| x * y).sum();
        assert!(progress > 1.0, "seed {seed}: gᵀµ = {progress}");
    }
}

/// Random rewards (no signal): C stays symmetric positive definite and σ²C is the policy's
/// covariance; the update does not drift σ far on pure noise.
#[test]
fn covariance_stays_spd_and_equals_sigma_squared_c() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let feats = LinearFeatures::new(1).expect("1-d");
    let mut policy = LinearGaussianPolicy::context_independent(feats, &[0.0; 5], &[0.5, 1.0, 2.0, 0.1, 0.3]).expect("valid");
    let mut state = CcmaesState::from_policy(&policy);
    let cfg = CcmaesConfig::default();
    for _ in 0..100 {
        let noise: Vec<f64> = (0..12).map(|_| rng.random::<f64>()).collect();
        let mut samples = draw(&policy, 12, &mut rng, |_, _| 0.0);
        for (s, r) in samples.iter_mut().zip(&noise) {
            s.reward = *r;
        }
        policy = ccmaes_update(&policy, &mut state, &samples, &cfg).expect("update").policy;
        assert!(is_spd(&state.c, 5), "C not SPD: {:?}", state.c);
        let s2 = state.sigma * state.sigma;
        for (p, c) in policy.covariance().iter().zip(&state.c) {
            assert!((p - s2 * c).abs() <= 1e-12 * (1.0 + p.abs()));
        }
    }
    assert!(state.sigma > 0.1 && state.sigma < 10.0, "σ = {}", state.sigma);
}

/// Rank-based with a baseline: R′ = 3 R + 5 + 2 s (a positive affine map of R plus a function
/// in the span of ψ(s) = (1, s)) leaves the advantages' ranking unchanged (the baseline absorbs
/// the context term exactly), hence the same weights and the same update.
#[test]
fn invariant_to_affine_rewards_plus_a_context_baseline() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let feats = LinearFeatures::new(1).expect("1-d");
    let policy = LinearGaussianPolicy::context_independent(feats, &[0.3, -0.2], &[1.0, 0.5]).expect("valid");
    let samples = draw(&policy, 30, &mut rng, |s, w| -(w[0] - s).powi(2) - w[1] * w[1]);
    let shifted: Vec<Sample> = samples
        .iter()
        .map(|x| Sample { reward: 3.0 * x.reward + 5.0 + 2.0 * x.context[0], ..x.clone() })
        .collect();
    let cfg = CcmaesConfig { baseline_ridge: 0.0, ..CcmaesConfig::default() };
    let mut s1 = CcmaesState::from_policy(&policy);
    let mut s2 = s1.clone();
    let r1 = ccmaes_update(&policy, &mut s1, &samples, &cfg).expect("update");
    let r2 = ccmaes_update(&policy, &mut s2, &shifted, &cfg).expect("update");
    assert_eq!(r1.weights, r2.weights);
    assert_eq!(s1, s2);
}
