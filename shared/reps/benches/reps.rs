//! Criterion benchmark of one contextual REPS update with N = 500 samples.
//!
//! Sizes: (D_s = 1, M = 10, D_ω = 6) — the ball task — and (D_s = 12, M = 31, D_ω = 10) — the
//! largest policy the pipeline's messages carry. Includes feature evaluation, reward
//! normalisation, the dual solve and the weighted ML update, with a reused workspace.

use criterion::{Criterion, criterion_group, criterion_main};
use prefhrl_reps::{ContextFeatures, LinearGaussianPolicy, RepsConfig, RepsWorkspace, Sample, reps_update_with};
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

criterion_group!(benches, bench);
criterion_main!(benches);
