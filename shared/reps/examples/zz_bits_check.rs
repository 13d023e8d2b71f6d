// Temporary (not committed): prints full reports of several REPS configurations for a
// before/after bit comparison of the update.rs split.
use prefhrl_reps::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let feats = ContextFeatures::new(1, (0..6).map(|i| i as f64).collect(), vec![1.5]).unwrap();
    let pol = LinearGaussianPolicy::context_independent(feats.clone(), &[0.0, 1.0, 2.0], &[0.5, 0.4, 0.3]).unwrap();
    let samples: Vec<Sample> = (0..50).map(|_| {
        let s: f64 = 5.0 * rng.random::<f64>();
        let w = pol.sample(&[s], &mut rng).unwrap();
        let z: f64 = StandardNormal.sample(&mut rng);
        let r = -(w[0] - 0.3 * s).powi(2) - (w[1] - 1.0).powi(2) + 0.1 * z;
        Sample { context: vec![s], omega: w, reward: r }
    }).collect();
    let cfgs = vec![
        RepsConfig::default(),
        RepsConfig { epsilon: 1.0, ridge: 1e-2, covariance_correction: CovarianceCorrection::None, ..Default::default() },
        RepsConfig { max_entropy_decrease: Some(0.05), covariance_correction: CovarianceCorrection::Weights, ..Default::default() },
        RepsConfig { min_covariance_fraction: Some(0.9), covariance_samples: Some(20), ..Default::default() },
        RepsConfig { value_features: ValueFeatures::BiasOnly, min_variance: vec![0.1, 0.01, 0.2], ..Default::default() },
        RepsConfig { epsilon: 50.0, ..Default::default() },
    ];
    for c in &cfgs {
        let r = reps_update(&pol, &samples, c).unwrap();
        println!("{r:?}");
        let r2 = fit_weighted_ml(&feats, &samples, &r.weights, c, Some(&pol)).unwrap();
        println!("{r2:?}");
    }
    let mut ws = RepsWorkspace::new();
    let mut p = pol.clone();
    for _ in 0..3 { p = reps_update_with(&p, &samples, &cfgs[1], &mut ws).unwrap().policy; }
    println!("{p:?}");
    let mut g = vec![0.0; 3];
    let phi: Vec<f64> = samples.iter().flat_map(|s| vec![s.context[0], s.context[0].powi(2)]).collect();
    let rw: Vec<f64> = samples.iter().map(|s| s.reward).collect();
    println!("{:?} {:?}", reps_dual(0.7, &[0.1, -0.2], &rw, &phi, 0.5, Some(&mut g)), g);
}
