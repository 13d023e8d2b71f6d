//! Criterion benchmark of one contextual REPS update with N = 500 samples.
//!
//! Sizes: (D_s = 1, M = 10, D_ω = 6) — the ball task — and (D_s = 12, M = 31, D_ω = 10) — the
//! largest policy the pipeline's messages carry. Includes feature evaluation, reward
//! normalisation, the dual solve and the weighted ML update, with a reused workspace.
//!
//! `model_iteration`: one update the size of one of the ball default's model iterations
//! (`learner.model_iterations`): 40 real samples and 1000 draws at C of the option's real
//! contexts (C = 25, 150, 275: the start, middle and end of a run), ε = 2, the Newton
//! temperature search, the design ψ given; per sample (`reps_update_with_features`) against
//! grouped by context (`reps_update_grouped`, `learner.model_dual = "newton_by_context"`).

use criterion::{Criterion, criterion_group, criterion_main};
use prefhrl_reps::{ContextFeatures, FeatureMap, LinearGaussianPolicy, RepsConfig, RepsWorkspace, Sample, TemperatureSearch, reps_update_grouped, reps_update_with, reps_update_with_features};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

fn setup(ds: usize, m: usize, dw: usize, n: usize) -> (LinearGaussianPolicy, Vec<Sample>) {
    let mut r = ChaCha8Rng::seed_from_u64(1);
    let bw = vec![0.3 * (ds as f64).sqrt(); ds];
    let feats = ContextFeatures::from_box(&vec![0.0; ds], &vec![1.0; ds], m, bw, &mut r).expect("features");
    let policy = LinearGaussianPolicy::context_independent(feats, &vec![0.1; dw], &vec![0.5; dw]).expect("policy");
    let samples = (0..n)
        .map(|_| {
            let s: Vec<f64> = (0..ds).map(|_| r.random::<f64>()).collect();
            let omega = policy.sample(&s, &mut r).expect("sample");
            let reward = -omega.iter().enumerate().map(|(d, w)| (w - s[d % ds]).powi(2)).sum::<f64>();
            Sample { context: s, omega, reward }
        })
        .collect();
    (policy, samples)
}

fn bench(c: &mut Criterion) {
    let cfg = RepsConfig::default();
    for (ds, m, dw) in [(1, 10, 6), (12, 31, 10)] {
        let (policy, samples) = setup(ds, m, dw, 500);
        let mut ws = RepsWorkspace::new();
        c.bench_function(&format!("reps_update N=500 ds={ds} M={m} dw={dw}"), |b| {
            b.iter(|| reps_update_with(black_box(&policy), black_box(&samples), &cfg, &mut ws).expect("update"))
        });
    }
}

/// 40 real samples (own groups) and 1000 draws at `n_contexts` contexts of [2, 10], with the
/// ball default's features (10 SE centres, bandwidth 1 over [2, 10]) and a 6-D ω.
fn model_setup(n_contexts: usize) -> (LinearGaussianPolicy, Vec<Sample>, Vec<f64>, Vec<u32>) {
    let mut r = ChaCha8Rng::seed_from_u64(2);
    let feats = ContextFeatures::from_box(&[2.0], &[10.0], 9, vec![1.0], &mut r).expect("features");
    let policy = LinearGaussianPolicy::context_independent(feats.clone(), &[0.1; 6], &[0.2, 0.2, 0.2, 0.5, 0.5, 0.5]).expect("policy");
    let contexts: Vec<f64> = (0..n_contexts).map(|_| 2.0 + 8.0 * r.random::<f64>()).collect();
    let f = feats.n_features();
    let (mut samples, mut psi, mut groups) = (Vec::new(), Vec::new(), Vec::new());
    let mut row = vec![0.0; f];
    for j in 0..1040 {
        let (s, g) = if j < 40 { (2.0 + 8.0 * r.random::<f64>(), n_contexts + j) } else {
            let i = r.random_range(0..n_contexts);
            (contexts[i], i)
        };
        let omega = policy.sample(&[s], &mut r).expect("sample");
        let reward = -omega.iter().enumerate().map(|(d, w)| (w - 0.1 * s * d as f64).powi(2)).sum::<f64>();
        feats.eval_into(&[s], &mut row);
        psi.extend_from_slice(&row);
        samples.push(Sample { context: vec![s], omega, reward });
        groups.push(g as u32);
    }
    (policy, samples, psi, groups)
}

fn bench_model_iteration(c: &mut Criterion) {
    let cfg = RepsConfig { epsilon: 2.0, ridge: 1e-2, min_variance: vec![1e-4], max_entropy_decrease: Some(0.2), temperature_search: TemperatureSearch::Newton, ..RepsConfig::default() };
    for n_contexts in [25, 150, 275] {
        let (policy, samples, psi, groups) = model_setup(n_contexts);
        let mut ws = RepsWorkspace::new();
        c.bench_function(&format!("model_iteration N=1040 C={n_contexts} per sample"), |b| {
            b.iter(|| reps_update_with_features(black_box(&policy), black_box(&samples), &psi, &cfg, &mut ws).expect("update"))
        });
        c.bench_function(&format!("model_iteration N=1040 C={n_contexts} grouped by context"), |b| {
            b.iter(|| reps_update_grouped(black_box(&policy), black_box(&samples), &psi, &groups, &cfg, &mut ws).expect("update"))
        });
    }
}

criterion_group!(benches, bench, bench_model_iteration);
criterion_main!(benches);
