//! Per-target noise (the heteroscedastic GP of the module docs): equal extra variances are a
//! homoscedastic model with σ_n² + v, a target of huge variance leaves the posterior as without
//! it, and the closed form for one observation.

use prefhrl_gp::{GpConfig, GpRegression, Hyper};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

fn data(n: usize, d: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let x: Vec<f64> = (0..n * d).map(|_| rng.random_range(-2.0..2.0)).collect();
    let y: Vec<f64> = (0..n).map(|i| (x[i * d]).sin() + 0.3 * x[i * d + 1]).collect();
    (x, y)
}

#[test]
fn equal_extra_variances_equal_the_homoscedastic_model_with_their_sum() {
    let (n, d, v) = (30, 2, 0.09);
    let (x, y) = data(n, d, 1);
    let hyper = Hyper::new(1.3, 0.2, vec![0.8, 1.5]).unwrap();
    let mut hetero = GpRegression::with_config(d, hyper.clone(), GpConfig::default()).unwrap();
    for i in 0..n {
        hetero.push_with_noise(&x[i * d..(i + 1) * d], y[i], v).unwrap();
    }
    let homo_hyper = Hyper::new(1.3, (0.2f64 * 0.2 + v).sqrt(), vec![0.8, 1.5]).unwrap();
    let homo = GpRegression::from_data(d, homo_hyper, GpConfig::default(), &x, &y).unwrap();
    for q in [[0.1, -0.4], [1.7, 1.9], [-3.0, 0.0]] {
        let (a, b) = (hetero.predict(&q), homo.predict(&q));
        assert!((a.mean - b.mean).abs() < 1e-10 && (a.variance - b.variance).abs() < 1e-10, "{a:?} vs {b:?}");
    }
    assert!((hetero.log_marginal_likelihood() - homo.log_marginal_likelihood()).abs() < 1e-9);
    // The same through set_targets_and_noise on a plain model (a refactor).
    let mut plain = GpRegression::from_data(d, hyper, GpConfig::default(), &x, &y).unwrap();
    plain.set_targets_and_noise(&y, &vec![v; n]).unwrap();
    let (a, b) = (plain.predict(&[0.1, -0.4]), homo.predict(&[0.1, -0.4]));
    assert!((a.mean - b.mean).abs() < 1e-10 && (a.variance - b.variance).abs() < 1e-10);
}

#[test]
fn a_target_of_huge_variance_leaves_the_posterior_unchanged() {
    let (n, d) = (25, 2);
    let (x, y) = data(n, d, 2);
    let hyper = Hyper::new(1.0, 0.1, vec![1.0, 1.0]).unwrap();
    let without = GpRegression::from_data(d, hyper.clone(), GpConfig::default(), &x, &y).unwrap();
    let mut with = without.clone();
    // A wild target right where the data is: with v = 1e12 it must not move the posterior.
    with.push_with_noise(&x[0..d], y[0] + 50.0, 1e12).unwrap();
    for q in [[0.0, 0.0], [x[0], x[1]], [1.0, -1.0]] {
        let (a, b) = (with.predict(&q), without.predict(&q));
        assert!((a.mean - b.mean).abs() < 1e-9, "mean moved: {} vs {}", a.mean, b.mean);
        assert!((a.variance - b.variance).abs() < 1e-9);
    }
    // The same target as a plain one does move it.
    let mut plain = without.clone();
    plain.push(&x[0..d], y[0] + 50.0).unwrap();
    assert!((plain.predict(&[x[0], x[1]]).mean - without.predict(&[x[0], x[1]]).mean).abs() > 1.0);
}

#[test]
fn one_observation_closed_form() {
    // µ(x) = k σ_f² y / (σ_f² + σ_n² + v) at the observed input (k = 1 there).
    let (sf, sn, v, y) = (1.5, 0.3, 0.7, 2.0);
    let mut gp = GpRegression::new(1, Hyper::new(sf, sn, vec![1.0]).unwrap()).unwrap();
    gp.push_with_noise(&[0.5], y, v).unwrap();
    let p = gp.predict(&[0.5]);
    let s2 = sf * sf;
    assert!((p.mean - s2 * y / (s2 + sn * sn + v)).abs() < 1e-12);
    assert!((p.variance - (s2 - s2 * s2 / (s2 + sn * sn + v))).abs() < 1e-12);
    assert!(gp.push_with_noise(&[0.0], 1.0, -1.0).is_err(), "a negative variance is refused");
    assert_eq!(gp.target_noise(), &[v]);
}
