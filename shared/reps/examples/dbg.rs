use prefhrl_reps::*;
use rand::{RngExt, SeedableRng};
fn main() {
    for (ds, m, dw) in [(1usize, 10usize, 6usize), (12, 31, 10)] {
        let n = 500;
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let feats = ContextFeatures::from_box(&vec![0.0; ds], &vec![1.0; ds], m, vec![0.3 * (ds as f64).sqrt(); ds], &mut r).unwrap();
        let policy = LinearGaussianPolicy::context_independent(feats, &vec![0.1; dw], &vec![0.5; dw]).unwrap();
        let samples: Vec<Sample> = (0..n).map(|_| {
            let s: Vec<f64> = (0..ds).map(|_| r.random::<f64>()).collect();
            let omega = policy.sample(&s, &mut r).unwrap();
            let reward = -omega.iter().enumerate().map(|(d, w)| (w - s[d % ds]).powi(2)).sum::<f64>();
            Sample { context: s, omega, reward }
        }).collect();
        let cfg = RepsConfig::default();
        let mut ws = RepsWorkspace::new();
        let t = std::time::Instant::now();
        let mut rep = None;
        for _ in 0..20 { rep = Some(reps_update_with(&policy, &samples, &cfg, &mut ws).unwrap()); }
        let rep = rep.unwrap();
        println!("ds {ds} m {m} dw {dw}: {:?}/update kl {} outer {} inner {} ess {:.1} c {:.3}", t.elapsed() / 20, rep.kl, rep.outer_iterations, rep.inner_iterations, rep.effective_sample_size, rep.covariance_correction);
    }
}
