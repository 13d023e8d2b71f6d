//! Benchmarks of the GP crate at the sizes of docs/TARGETS.md (D = 22).
//!
//! `cargo bench -p prefhrl-gp`

use std::hint::black_box;
use std::time::Duration;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use faer::Mat;
use prefhrl_gp::{CholeskyFactor, GpConfig, GpRegression, Hyper, HyperFitOptions, JitterPolicy, PredictScratch};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

const D: usize = 22;

/// Inputs uniform in [0, 1]^22; target depends smoothly on a few dimensions plus noise.
fn data(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let x: Vec<f64> = (0..n * D).map(|_| rng.random_range(0.0..1.0)).collect();
    let y = x
        .chunks(D)
        .map(|r| (3.0 * r[0]).sin() + r[1] * r[2] - 0.5 * (r[3] - 0.5).powi(2) + 0.05 * rng.random_range(-1.0..1.0))
        .collect();
    (x, y)
}

fn hyper() -> Hyper {
    Hyper::isotropic(D, 1.0, 0.1, 1.0).expect("valid hyper")
}

fn bench_fit(c: &mut Criterion) {
    let mut g = c.benchmark_group("fit_2_restarts_d22");
    g.sample_size(10);
    for n in [100usize, 500, 1000] {
        let (x, y) = data(n, n as u64);
        let base = GpRegression::from_data(D, hyper(), GpConfig::default(), &x, &y).expect("gp");
        let opts = HyperFitOptions { restarts: 2, ..Default::default() };
        {
            let mut gp = base.clone();
            let t = std::time::Instant::now();
            let rep = gp.fit_hyperparameters(&opts, &mut StdRng::seed_from_u64(1)).expect("fit");
            let evals: usize = rep.restarts.iter().map(|r| r.evaluations).sum();
            eprintln!(
                "fit N={n}: LML {:.4} (restart LMLs {:?}), {evals} evaluations, {:.3} s",
                rep.log_marginal_likelihood,
                rep.restarts.iter().map(|r| r.log_marginal_likelihood).collect::<Vec<_>>(),
                t.elapsed().as_secs_f64()
            );
        }
        g.measurement_time(Duration::from_secs(if n >= 500 { 1 } else { 3 }));
        g.warm_up_time(Duration::from_millis(if n >= 1000 { 1 } else { 500 }));
        g.bench_function(format!("N={n}"), |b| {
            b.iter_batched(
                || base.clone(),
                |mut gp| black_box(gp.fit_hyperparameters(&opts, &mut StdRng::seed_from_u64(1)).expect("fit")),
                BatchSize::PerIteration,
            )
        });
    }
    g.finish();
}

fn bench_predict(c: &mut Criterion) {
    let mut g = c.benchmark_group("predict_batch_1000_d22");
    g.sample_size(20);
    g.measurement_time(Duration::from_secs(2));
    let (q, _) = data(1000, 99);
    for n in [100usize, 500, 1000] {
        let (x, y) = data(n, n as u64);
        let gp = GpRegression::from_data(D, hyper(), GpConfig::default(), &x, &y).expect("gp");
        // The default path and the opt-in fast one (`PredictScratch::fast`), scratch reused.
        for (name, mut scratch) in [("", PredictScratch::new()), ("/fast", PredictScratch::fast())] {
            let (mut mu, mut var) = (vec![0.0; 1000], vec![0.0; 1000]);
            g.bench_function(format!("N={n}{name}"), |b| {
                b.iter(|| {
                    gp.predict_batch(black_box(&q), &mut mu, &mut var, &mut scratch).expect("predict");
                    black_box((&mu, &var));
                })
            });
        }
    }
    g.finish();
}

fn bench_cholesky(c: &mut Criterion) {
    let mut g = c.benchmark_group("cholesky_solve");
    g.sample_size(20);
    g.measurement_time(Duration::from_secs(3));
    let n = 1000;
    let (x, _) = data(n, 5);
    let k = prefhrl_gp::SeArd::new(1.0, vec![1.0; D]).expect("kernel");
    let mut a = Mat::<f64>::zeros(n, n);
    k.gram_into(&x, a.as_mut());
    for i in 0..n {
        a[(i, i)] += 0.01;
    }
    let rhs: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
    g.bench_function("N=1000", |b| {
        b.iter(|| {
            let f = CholeskyFactor::factor(black_box(a.as_ref()), JitterPolicy::default()).expect("spd");
            let mut v = rhs.clone();
            f.solve_in_place(&mut v);
            black_box(v)
        })
    });
    g.finish();
}

fn bench_push(c: &mut Criterion) {
    let mut g = c.benchmark_group("push_d22");
    g.sample_size(50);
    g.measurement_time(Duration::from_secs(2));
    for n in [100usize, 1000] {
        let (x, y) = data(n + 1, 7);
        let gp = GpRegression::from_data(D, hyper(), GpConfig::default(), &x[..n * D], &y[..n]).expect("gp");
        let (xn, yn) = (&x[n * D..], y[n]);
        g.bench_function(format!("N={n}"), |b| {
            b.iter_batched(|| gp.clone(), |mut gp| {
                gp.push(xn, yn).expect("push");
                gp
            }, BatchSize::LargeInput)
        });
    }
    g.finish();
}

criterion_group!(benches, bench_cholesky, bench_push, bench_predict, bench_fit);
criterion_main!(benches);
