//! Integration tests of the GP crate: closed forms, finite differences, incremental updates,
//! robustness and hyper-parameter recovery.

use faer::Mat;
use prefhrl_gp::{
    CholeskyFactor, GpConfig, GpError, GpRegression, Hyper, HyperFitOptions, JitterPolicy, MeanFunction,
    PredictScratch, SeArd,
};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;

fn random_data(rng: &mut StdRng, n: usize, d: usize) -> (Vec<f64>, Vec<f64>) {
    let x: Vec<f64> = (0..n * d).map(|_| rng.random_range(-2.0..2.0)).collect();
    let y: Vec<f64> = x
        .chunks(d)
        .map(|r| r.iter().enumerate().map(|(i, v)| ((i + 1) as f64 * v).sin()).sum::<f64>() + 0.5)
        .collect();
    (x, y)
}

#[test]
fn two_point_closed_form() {
    // D = 1, σ_f = 1, ℓ = 1, σ_n = 0.1, X = [0, 1], x_* = 0.25.
    // K_y = [[a, b], [b, a]], a = 1 + σ_n² = 1.01, b = exp(−½).
    // K_y⁻¹ = [[a, −b], [−b, a]] / (a² − b²);  k_* = [k1, k2] = [exp(−1/32), exp(−9/32)].
    // Zero mean, y = [1, −1]:  α = (a + b)/(a² − b²) [1, −1],  µ = (k1 − k2)/(a − b),
    // σ² = 1 − (a k1² − 2 b k1 k2 + a k2²)/(a² − b²),
    // log p = −½ · 2/(a − b) − ½ log(a² − b²) − log 2π.
    let a = 1.01f64;
    let b = (-0.5f64).exp();
    let k1 = (-1.0f64 / 32.0).exp();
    let k2 = (-9.0f64 / 32.0).exp();
    let mu = (k1 - k2) / (a - b);
    let var = 1.0 - (a * k1 * k1 - 2.0 * b * k1 * k2 + a * k2 * k2) / (a * a - b * b);
    let lml = -1.0 / (a - b) - 0.5 * (a * a - b * b).ln() - (2.0 * std::f64::consts::PI).ln();

    let h = Hyper::new(1.0, 0.1, vec![1.0]).unwrap();
    let mut gp = GpRegression::new(1, h.clone()).unwrap();
    gp.push(&[0.0], 1.0).unwrap();
    gp.push(&[1.0], -1.0).unwrap();
    let p = gp.predict(&[0.25]);
    assert!((p.mean - mu).abs() < 1e-12, "{} vs {mu}", p.mean);
    assert!((p.variance - var).abs() < 1e-12, "{} vs {var}", p.variance);
    assert!((gp.log_marginal_likelihood() - lml).abs() < 1e-12);

    // Constant mean m = ȳ = 2 with y = [3, 1]: same residuals, mean shifted by 2.
    let cfg = GpConfig { mean: MeanFunction::SampleMean, ..Default::default() };
    let gp2 = GpRegression::from_data(1, h, cfg, &[0.0, 1.0], &[3.0, 1.0]).unwrap();
    let p2 = gp2.predict(&[0.25]);
    assert!((p2.mean - (2.0 + mu)).abs() < 1e-12);
    assert!((p2.variance - var).abs() < 1e-12);
    assert!((gp2.log_marginal_likelihood() - lml).abs() < 1e-12);
    // Far away the posterior reverts to the prior (mean m, variance σ_f²).
    let far = gp2.predict(&[100.0]);
    assert!((far.mean - 2.0).abs() < 1e-12 && (far.variance - 1.0).abs() < 1e-12);
}

#[test]
fn three_point_closed_form_via_explicit_inverse() {
    // Three points; K_y⁻¹ via the adjugate formula of a 3 × 3 matrix, written out.
    let h = Hyper::new(1.5, 0.2, vec![0.8, 2.0]).unwrap();
    let x = [0.0, 0.0, 1.0, 0.5, -0.5, 2.0];
    let y = [0.3, -1.2, 0.7];
    let k = SeArd::new(1.5, vec![0.8, 2.0]).unwrap();
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = k.eval(&x[2 * i..2 * i + 2], &x[2 * j..2 * j + 2]) + if i == j { 0.04 } else { 0.0 };
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let mut inv = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let (r0, r1) = ((j + 1) % 3, (j + 2) % 3);
            let (c0, c1) = ((i + 1) % 3, (i + 2) % 3);
            inv[i][j] = (m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]) / det;
        }
    }
    let xs = [0.4, 1.1];
    let ks: Vec<f64> = (0..3).map(|i| k.eval(&x[2 * i..2 * i + 2], &xs)).collect();
    let mut mu = 0.0;
    let mut quad = 0.0;
    let mut yky = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            mu += ks[i] * inv[i][j] * y[j];
            quad += ks[i] * inv[i][j] * ks[j];
            yky += y[i] * inv[i][j] * y[j];
        }
    }
    let var = 2.25 - quad;
    let lml = -0.5 * yky - 0.5 * det.ln() - 1.5 * (2.0 * std::f64::consts::PI).ln();
    let gp = GpRegression::from_data(2, h, GpConfig::default(), &x, &y).unwrap();
    let p = gp.predict(&xs);
    assert!((p.mean - mu).abs() < 1e-12 && (p.variance - var).abs() < 1e-12, "{p:?} {mu} {var}");
    assert!((gp.log_marginal_likelihood() - lml).abs() < 1e-12);
}

#[test]
fn kernel_gradient_matches_finite_differences() {
    let ls = vec![0.7, 1.9, 0.4];
    let k = SeArd::new(1.3, ls.clone()).unwrap();
    let a = [0.1, -0.4, 0.3];
    let b = [0.5, 0.6, 0.1];
    let mut g = vec![0.0; 4];
    let v = k.eval_with_grad(&a, &b, &mut g);
    assert!((v - k.eval(&a, &b)).abs() < 1e-15);
    let h = 1e-6;
    let mut theta = vec![1.3f64.ln()];
    theta.extend(ls.iter().map(|l| l.ln()));
    for p in 0..4 {
        let eval = |t: &[f64]| SeArd::new(t[0].exp(), t[1..].iter().map(|v| v.exp()).collect()).unwrap().eval(&a, &b);
        let mut tp = theta.clone();
        tp[p] += h;
        let mut tm = theta.clone();
        tm[p] -= h;
        let fd = (eval(&tp) - eval(&tm)) / (2.0 * h);
        assert!((fd - g[p]).abs() < 1e-8 * (1.0 + g[p].abs()), "param {p}: fd {fd} analytic {}", g[p]);
    }
}

#[test]
fn lml_gradient_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(7);
    for mean in [MeanFunction::Zero, MeanFunction::SampleMean] {
        let (x, y) = random_data(&mut rng, 40, 3);
        let h = Hyper::new(1.2, 0.3, vec![0.8, 1.5, 2.5]).unwrap();
        let cfg = GpConfig { mean, ..Default::default() };
        let gp = GpRegression::from_data(3, h.clone(), cfg, &x, &y).unwrap();
        let g = gp.log_marginal_likelihood_gradient().unwrap();
        assert!((gp.lml_at(&h, None).unwrap() - gp.log_marginal_likelihood()).abs() < 1e-9);
        let theta = h.to_log();
        let step = 1e-5;
        for p in 0..theta.len() {
            let mut tp = theta.clone();
            tp[p] += step;
            let mut tm = theta.clone();
            tm[p] -= step;
            let fp = gp.lml_at(&Hyper::from_log(&tp).unwrap(), None).unwrap();
            let fm = gp.lml_at(&Hyper::from_log(&tm).unwrap(), None).unwrap();
            let fd = (fp - fm) / (2.0 * step);
            assert!((fd - g[p]).abs() < 1e-5 * (1.0 + g[p].abs()), "{mean:?} param {p}: fd {fd} analytic {}", g[p]);
        }
    }
}

#[test]
fn rank_extension_equals_full_refactor() {
    let mut rng = StdRng::seed_from_u64(11);
    let d = 4;
    let (x, y) = random_data(&mut rng, 80, d);
    let h = Hyper::new(1.1, 0.05, vec![0.9, 1.3, 0.7, 2.0]).unwrap();
    for mean in [MeanFunction::Zero, MeanFunction::SampleMean] {
        let cfg = GpConfig { mean, ..Default::default() };
        let mut inc = GpRegression::with_config(d, h.clone(), cfg).unwrap();
        for (xi, &yi) in x.chunks(d).zip(&y) {
            inc.push(xi, yi).unwrap();
        }
        let full = GpRegression::from_data(d, h.clone(), cfg, &x, &y).unwrap();
        assert_eq!(inc.factor().jitter(), 0.0);
        assert_eq!(full.factor().jitter(), 0.0);
        let (li, lf) = (inc.factor().l(), full.factor().l());
        let mut max_diff: f64 = 0.0;
        for j in 0..80 {
            for i in 0..80 {
                max_diff = max_diff.max((li[(i, j)] - lf[(i, j)]).abs());
            }
        }
        assert!(max_diff < 1e-9, "factor differs by {max_diff}");
        for q in 0..20 {
            let xq: Vec<f64> = (0..d).map(|k| ((q * d + k) as f64 * 0.37).sin() * 2.0).collect();
            let (a, b) = (inc.predict(&xq), full.predict(&xq));
            assert!((a.mean - b.mean).abs() < 1e-9 && (a.variance - b.variance).abs() < 1e-9);
        }
        assert!((inc.log_marginal_likelihood() - full.log_marginal_likelihood()).abs() < 1e-8);
    }
}

#[test]
fn cholesky_extend_matches_factor_on_random_spd() {
    let mut rng = StdRng::seed_from_u64(3);
    let n = 30;
    let b = Mat::<f64>::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
    let a = &b * b.transpose() + Mat::<f64>::identity(n, n) * 0.1;
    let full = CholeskyFactor::factor(a.as_ref(), JitterPolicy::default()).unwrap();
    let mut inc = CholeskyFactor::factor(a.as_ref().submatrix(0, 0, 1, 1), JitterPolicy::default()).unwrap();
    for k in 1..n {
        let col: Vec<f64> = (0..k).map(|i| a[(i, k)]).collect();
        inc.extend(&col, a[(k, k)]).unwrap();
    }
    for j in 0..n {
        for i in 0..n {
            assert!((inc.l()[(i, j)] - full.l()[(i, j)]).abs() < 1e-10);
        }
    }
    // Solves: A x = rhs.
    let rhs: Vec<f64> = (0..n).map(|i| i as f64 - 3.0).collect();
    let mut x = rhs.clone();
    full.solve_in_place(&mut x);
    for i in 0..n {
        let r: f64 = (0..n).map(|j| a[(i, j)] * x[j]).sum();
        assert!((r - rhs[i]).abs() < 1e-8);
    }
}

#[test]
fn cholesky_jitter_escalation_and_error() {
    // Rank-one matrix of ones: needs jitter.
    let n = 6;
    let ones = Mat::<f64>::from_fn(n, n, |_, _| 1.0);
    let f = CholeskyFactor::factor(ones.as_ref(), JitterPolicy::default()).unwrap();
    assert!(f.jitter() > 0.0 && f.jitter() <= 1e-2);
    // Indefinite: fails with a typed error carrying the largest jitter.
    let mut ind = Mat::<f64>::identity(3, 3);
    ind[(2, 2)] = -1.0;
    match CholeskyFactor::factor(ind.as_ref(), JitterPolicy::default()) {
        Err(GpError::NotPositiveDefinite { jitter }) => assert!(jitter > 0.0),
        other => panic!("expected NotPositiveDefinite, got {other:?}"),
    }
    let nan = Mat::<f64>::from_fn(2, 2, |_, _| f64::NAN);
    assert!(CholeskyFactor::factor(nan.as_ref(), JitterPolicy::default()).is_err());
}

#[test]
fn set_targets_equals_refit_from_scratch() {
    let mut rng = StdRng::seed_from_u64(5);
    let d = 3;
    let (x, y) = random_data(&mut rng, 60, d);
    let y2: Vec<f64> = y.iter().map(|v| 3.0 * v - 1.0 + rng.random_range(-0.1..0.1)).collect();
    let h = Hyper::new(1.0, 0.1, vec![1.0, 0.5, 2.0]).unwrap();
    for mean in [MeanFunction::Zero, MeanFunction::SampleMean] {
        let cfg = GpConfig { mean, ..Default::default() };
        let mut gp = GpRegression::from_data(d, h.clone(), cfg, &x, &y).unwrap();
        gp.set_targets(&y2).unwrap();
        let fresh = GpRegression::from_data(d, h.clone(), cfg, &x, &y2).unwrap();
        for (a, b) in gp.alpha().iter().zip(fresh.alpha()) {
            assert!((a - b).abs() < 1e-10);
        }
        let q = [0.3, -0.2, 1.0];
        let (a, b) = (gp.predict(&q), fresh.predict(&q));
        assert!((a.mean - b.mean).abs() < 1e-10 && (a.variance - b.variance).abs() < 1e-12);
        assert!((gp.log_marginal_likelihood() - fresh.log_marginal_likelihood()).abs() < 1e-9);
        assert_eq!(gp.targets(), &y2[..]);
    }
    let mut gp = GpRegression::from_data(d, h, GpConfig::default(), &x, &y).unwrap();
    assert!(matches!(gp.set_targets(&y2[..5]), Err(GpError::DimensionMismatch { .. })));
    let mut bad = y2.clone();
    bad[3] = f64::NAN;
    assert!(matches!(gp.set_targets(&bad), Err(GpError::NonFinite { index: 3, .. })));
}

#[test]
fn predict_batch_equals_predict() {
    let mut rng = StdRng::seed_from_u64(9);
    let d = 5;
    let (x, y) = random_data(&mut rng, 70, d);
    let h = Hyper::new(0.9, 0.05, vec![1.0, 0.6, 2.0, 1.5, 0.8]).unwrap();
    let gp = GpRegression::from_data(d, h, GpConfig::default(), &x, &y).unwrap();
    let m = 37;
    let mut q: Vec<f64> = (0..m * d).map(|_| rng.random_range(-2.5..2.5)).collect();
    q[..d].copy_from_slice(&x[..d]); // a training point
    for chunk in [1, 8, 512] {
        let mut scratch = PredictScratch::with_chunk(chunk);
        let (mut mu, mut var) = (vec![0.0; m], vec![0.0; m]);
        gp.predict_batch(&q, &mut mu, &mut var, &mut scratch).unwrap();
        for j in 0..m {
            let p = gp.predict(&q[j * d..(j + 1) * d]);
            assert!((p.mean - mu[j]).abs() < 1e-9, "chunk {chunk} j {j}");
            assert!((p.variance - var[j]).abs() < 1e-9, "chunk {chunk} j {j}");
        }
    }
    let mut scratch = PredictScratch::new();
    let (mut mu, mut var) = (vec![0.0; m - 1], vec![0.0; m]);
    assert!(gp.predict_batch(&q, &mut mu, &mut var, &mut scratch).is_err());
}

/// Draws `f ~ GP(0, k)` at `x` plus noise, using the crate's own factorisation.
fn sample_gp(rng: &mut StdRng, x: &[f64], d: usize, k: &SeArd, sigma_n: f64) -> Vec<f64> {
    let n = x.len() / d;
    let mut gram = Mat::<f64>::zeros(n, n);
    k.gram_into(x, gram.as_mut());
    let f = CholeskyFactor::factor(gram.as_ref(), JitterPolicy::default()).unwrap();
    let z: Vec<f64> = (0..n).map(|_| rng.sample(StandardNormal)).collect();
    let l = f.l();
    (0..n)
        .map(|i| (0..=i).map(|j| l[(i, j)] * z[j]).sum::<f64>() + sigma_n * rng.sample::<f64, _>(StandardNormal))
        .collect()
}

#[test]
fn fit_recovers_lengthscales() {
    let mut rng = StdRng::seed_from_u64(2024);
    let d = 2;
    let n = 200;
    let x: Vec<f64> = (0..n * d).map(|_| rng.random_range(-3.0..3.0)).collect();
    let truth = SeArd::new(1.0, vec![0.5, 3.0]).unwrap();
    let y = sample_gp(&mut rng, &x, d, &truth, 0.1);
    let true_h = Hyper::new(1.0, 0.1, vec![0.5, 3.0]).unwrap();
    let mut gp = GpRegression::from_data(d, Hyper::isotropic(d, 1.0, 0.5, 1.0).unwrap(), GpConfig::default(), &x, &y)
        .unwrap();
    let lml_true = gp.lml_at(&true_h, None).unwrap();
    let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rng).unwrap();
    let l = &rep.hyper.lengthscales;
    assert!(l[0] > 0.5 / 2.0 && l[0] < 0.5 * 2.0, "{rep:#?}");
    assert!(l[1] > 3.0 / 2.0 && l[1] < 3.0 * 2.0, "{rep:#?}");
    assert!(rep.hyper.sigma_n > 0.05 && rep.hyper.sigma_n < 0.2, "{rep:#?}");
    assert!(rep.log_marginal_likelihood >= lml_true - 1e-6, "{} < {lml_true}", rep.log_marginal_likelihood);
    assert_eq!(gp.hyper(), &rep.hyper);
    assert!((gp.log_marginal_likelihood() - rep.log_marginal_likelihood).abs() < 1e-9);
    // The optimum is stationary (or on a bound).
    let g = gp.log_marginal_likelihood_gradient().unwrap();
    assert!(g.iter().all(|v| v.abs() < 1e-2 * n as f64), "{g:?}");
}

#[test]
fn duplicate_inputs_are_finite() {
    let mut rng = StdRng::seed_from_u64(1);
    // 30 copies of one point and a few others, tiny noise: needs jitter.
    let h = Hyper::new(1.0, 1e-9, vec![1.0, 1.0]).unwrap();
    let mut gp = GpRegression::new(2, h).unwrap();
    for i in 0..30 {
        gp.push(&[0.5, -0.5], 1.0 + 0.01 * (i as f64).sin()).unwrap();
    }
    gp.push(&[1.5, 0.5], -1.0).unwrap();
    gp.push(&[1.5, 0.5], -1.1).unwrap();
    assert!(gp.factor().jitter() > 0.0);
    let p = gp.predict(&[0.5, -0.5]);
    assert!(p.mean.is_finite() && p.variance.is_finite(), "{p:?}");
    assert!((p.mean - 1.0).abs() < 0.1);
    assert!(gp.log_marginal_likelihood().is_finite());
    let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rng).unwrap();
    assert!(rep.log_marginal_likelihood.is_finite());
    let p = gp.predict(&[1.0, 0.0]);
    assert!(p.mean.is_finite() && p.variance.is_finite());
    assert!(gp.log_marginal_likelihood_gradient().unwrap().iter().all(|v| v.is_finite()));
}

#[test]
fn large_scale_targets_are_finite_and_fit() {
    let mut rng = StdRng::seed_from_u64(4);
    let d = 2;
    let n = 50;
    let x: Vec<f64> = (0..n * d).map(|_| rng.random_range(0.0..5.0)).collect();
    let y: Vec<f64> = x.chunks(d).map(|r| 1e6 * (r[0].sin() + 0.5 * r[1].cos())).collect();
    for mean in [MeanFunction::Zero, MeanFunction::SampleMean] {
        let cfg = GpConfig { mean, ..Default::default() };
        let mut gp = GpRegression::from_data(d, Hyper::isotropic(d, 1.0, 0.1, 1.0).unwrap(), cfg, &x, &y).unwrap();
        assert!(gp.log_marginal_likelihood().is_finite());
        let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rng).unwrap();
        assert!(rep.log_marginal_likelihood.is_finite());
        assert!(rep.hyper.sigma_f > 1e4, "{rep:?}");
        // Interpolates the (noise-free) training data to 1e-3 relative.
        for (xi, yi) in x.chunks(d).zip(&y).take(10) {
            let p = gp.predict(xi);
            assert!(p.mean.is_finite() && p.variance.is_finite());
            assert!((p.mean - yi).abs() < 1e-3 * 1e6, "{} vs {yi}", p.mean);
        }
    }
}

#[test]
fn single_point_and_empty_model() {
    let mut rng = StdRng::seed_from_u64(8);
    let mut gp = GpRegression::new(3, Hyper::isotropic(3, 1.0, 0.1, 1.0).unwrap()).unwrap();
    let p0 = gp.predict(&[0.0, 0.0, 0.0]);
    assert_eq!((p0.mean, p0.variance), (0.0, 1.0));
    assert_eq!(gp.log_marginal_likelihood(), 0.0);
    assert!(matches!(gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rng), Err(GpError::EmptyData)));
    gp.push(&[0.1, 0.2, 0.3], 4.0).unwrap();
    let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rng).unwrap();
    assert!(rep.log_marginal_likelihood.is_finite());
    let p = gp.predict(&[0.1, 0.2, 0.3]);
    assert!(p.mean.is_finite() && p.variance.is_finite() && p.variance >= 0.0);
    // Bad input gives typed errors, not panics.
    assert!(matches!(gp.push(&[0.0, 0.0], 1.0), Err(GpError::DimensionMismatch { .. })));
    assert!(matches!(gp.push(&[0.0, f64::NAN, 0.0], 1.0), Err(GpError::NonFinite { .. })));
    assert!(matches!(gp.push(&[0.0, 0.0, 0.0], f64::INFINITY), Err(GpError::NonFinite { .. })));
    assert!(gp.try_predict(&[1.0]).is_err());
    assert!(Hyper::new(-1.0, 0.1, vec![1.0]).is_err());
    assert!(gp.set_hyper(Hyper::isotropic(2, 1.0, 0.1, 1.0).unwrap()).is_err());
    assert_eq!(gp.len(), 1);
}

mod prop {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Incremental pushes equal a batch fit for random data and hyper-parameters.
        #[test]
        fn push_equals_batch(seed in 0u64..1000, n in 1usize..25, ls in 0.2f64..3.0, sn in 0.01f64..1.0) {
            let mut rng = StdRng::seed_from_u64(seed);
            let (x, y) = random_data(&mut rng, n, 2);
            let h = Hyper::new(1.0, sn, vec![ls, 1.0 / ls]).unwrap();
            let mut inc = GpRegression::new(2, h.clone()).unwrap();
            for (xi, &yi) in x.chunks(2).zip(&y) { inc.push(xi, yi).unwrap(); }
            let full = GpRegression::from_data(2, h, GpConfig::default(), &x, &y).unwrap();
            let q = [0.3, -0.7];
            let (a, b) = (inc.predict(&q), full.predict(&q));
            prop_assert!((a.mean - b.mean).abs() < 1e-8);
            prop_assert!((a.variance - b.variance).abs() < 1e-8);
        }
    }
}
