//! `cargo run --release -p prefhrl-study --bin cem [right]`: per context s ∈ {2, …, 10}, a cross-entropy search over
//! ω for the best expected true reward under the execution noise (common random numbers: 50 noise
//! draws in the search, 200 for the reported figures), 4 restarts from the option's initial
//! policy mean; then the initial mean's own figures at s = 3 and 5.

use prefhrl_ball::{BallOption, BallParams, release_state, throw};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn expected(p: &BallParams, opt: BallOption, w: &[f64; 6], s: f64, noise: &[[f64; 3]]) -> (f64, f64, f64) {
    let (mut r, mut dp, mut v) = (0.0, 0.0, 0.0);
    for e in noise {
        let mut x = *w;
        for j in 0..3 {
            x[3 + j] += p.qdot_noise_std * e[j];
        }
        match throw(p, opt, &x, s) {
            Ok(t) => {
                r += t.true_reward;
                dp += t.outcome[0];
                v += t.outcome[1];
            }
            Err(_) => r -= 100.0,
        }
    }
    let n = noise.len() as f64;
    (r / n, dp / n, v / n)
}

fn main() {
    let p = BallParams::default();
    let right = std::env::args().nth(1).as_deref() == Some("right");
    let (opt, k) = if right { (BallOption::Right, 1) } else { (BallOption::Left, 0) };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let noise: Vec<[f64; 3]> = (0..200).map(|_| [0, 1, 2].map(|_| StandardNormal.sample(&mut rng))).collect();
    for s in [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0] {
        let mut best = (f64::NEG_INFINITY, [0.0; 6]);
        for _restart in 0..4 {
            let mut mu = p.initial_policy_means[k];
            let mut sd = [1.0, 1.0, 1.0, 4.0, 4.0, 4.0];
            for _ in 0..80 {
                let mut pop: Vec<(f64, [f64; 6])> = (0..100)
                    .map(|_| {
                        let w: [f64; 6] = std::array::from_fn(|j| {
                            let z: f64 = StandardNormal.sample(&mut rng);
                            mu[j] + sd[j] * z
                        });
                        (expected(&p, opt, &w, s, &noise[..50]).0, w)
                    })
                    .collect();
                pop.sort_by(|a, b| b.0.total_cmp(&a.0));
                let elite = &pop[..10];
                for j in 0..6 {
                    let m = elite.iter().map(|x| x.1[j]).sum::<f64>() / 10.0;
                    let v = elite.iter().map(|x| (x.1[j] - m).powi(2)).sum::<f64>() / 10.0;
                    mu[j] = m;
                    sd[j] = (0.5 * sd[j] + 0.5 * v.sqrt()).max(1e-3);
                }
            }
            let e = expected(&p, opt, &mu, s, &noise).0;
            if e > best.0 {
                best = (e, mu);
            }
        }
        let (r, dp, v) = expected(&p, opt, &best.1, s, &noise);
        let (rel, vel) = release_state(&p, opt, &best.1);
        println!(
            "s = {s:.1}: E[R] = {r:.3}, E[dp] = {dp:.3}, E[v0] = {v:.2}, release ({:.2}, {:.2}) at ({:.2}, {:.2}) m/s, omega {:?}",
            rel[0], rel[1], vel[0], vel[1], best.1.map(|x| (x * 100.0).round() / 100.0)
        );
    }
    for s in [3.0, 5.0] {
        let w = p.initial_policy_means[k];
        let (r, dp, v) = expected(&p, opt, &w, s, &noise);
        let (rel, _) = release_state(&p, opt, &w);
        println!("initial mean, s = {s}: E[R] = {r:.3}, E[dp] = {dp:.3}, E[v0] = {v:.2}, release ({:.2}, {:.2})", rel[0], rel[1]);
    }
}
