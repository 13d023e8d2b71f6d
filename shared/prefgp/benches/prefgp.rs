//! Benchmarks at the docs/TARGETS.md size: 300 outcomes, 300 preferences (3-D outcomes, the paper's
//! noisy oracle).  Target: fit with hyper-parameters ≤ 73 ms (≥ 30× BoTorch PairwiseGP's 2.2 s)
//! at equal ranking quality; Kendall τ against the true utility is printed once.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use prefhrl_prefgp::{HyperOptions, PreferenceGp, PreferenceHyper};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

fn utility(x: &[f64]) -> f64 {
    3.0 * (2.0 * x[0]).sin() + 4.0 * x[1] * x[1] - 5.0 * (x[2] - 0.4).powi(2) + 2.0 * x[0] * x[1]
}

fn problem(n: usize, m: usize, seed: u64) -> (PreferenceGp, Vec<f64>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut gp = PreferenceGp::new(3, PreferenceHyper::isotropic(3, 1.0, 1.0, 0.3)).expect("valid hyper");
    let mut truth = Vec::with_capacity(n);
    for _ in 0..n {
        let o: Vec<f64> = (0..3).map(|_| rng.random::<f64>()).collect();
        truth.push(utility(&o));
        gp.add_outcome(&o).expect("finite outcome");
    }
    for _ in 0..m {
        let a = rng.random_range(0..n);
        let mut b = rng.random_range(0..n - 1);
        if b >= a {
            b += 1;
        }
        let (ea, eb): (f64, f64) = (StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng));
        let (w, l) = if truth[a] + ea > truth[b] + eb { (a, b) } else { (b, a) };
        gp.add_preference(w, l).expect("valid pair");
    }
    (gp, truth)
}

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

fn benches(c: &mut Criterion) {
    let (gp0, truth) = problem(300, 300, 1);
    let opts = HyperOptions::default();
    {
        let mut gp = gp0.clone();
        let rep = gp.fit_hyperparameters(&opts).expect("fit");
        let mut fixed = gp0.clone();
        fixed.fit().expect("fit");
        eprintln!(
            "N = 300, M = 300: Kendall τ with hyper-parameters {:.3} (θ = {:?}, {} evaluations, {} starts); \
             with the initial θ {:.3}",
            kendall_tau(gp.mean_at_outcomes(), &truth),
            rep.hyper,
            rep.evaluations,
            rep.starts,
            kendall_tau(fixed.mean_at_outcomes(), &truth),
        );
    }
    let mut g = c.benchmark_group("prefgp_n300_m300");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(6));
    g.bench_function("fit_with_hyperparameters", |b| {
        b.iter(|| {
            let mut gp = gp0.clone();
            black_box(gp.fit_hyperparameters(&opts).expect("fit"))
        })
    });
    g.bench_function("fit_with_hyperparameters_no_restart", |b| {
        let o = HyperOptions { restarts: 0, ..HyperOptions::default() };
        b.iter(|| {
            let mut gp = gp0.clone();
            black_box(gp.fit_hyperparameters(&o).expect("fit"))
        })
    });
    g.bench_function("fit_map_fixed_hyperparameters", |b| {
        b.iter(|| {
            let mut gp = gp0.clone();
            black_box(gp.fit().expect("fit"))
        })
    });
    let mut fitted = gp0.clone();
    fitted.fit_hyperparameters(&opts).expect("fit");
    g.bench_function("expected_information_gain_one_pair", |b| {
        b.iter(|| black_box(fitted.expected_information_gain(black_box(5), black_box(123)).expect("eig")))
    });
    g.finish();
}

criterion_group!(prefgp, benches);
criterion_main!(prefgp);
