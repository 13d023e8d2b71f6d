//! `cargo run --release -p prefhrl-study --bin replay -- RUN_DIR/episodes.csv [N]`: the last N (default 100)
//! learning rollouts of a ball run replayed with `prefhrl-ball`: Δp of the commanded ω without
//! execution noise, and the expected Δp and true reward of the commanded ω under the noise
//! (100 draws), next to the logged true reward.

use prefhrl_ball::{BallOption, BallParams, throw};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn main() {
    let p = BallParams::default();
    let path = std::env::args().nth(1).expect("usage: replay EPISODES_CSV [N]");
    let last: usize = std::env::args().nth(2).map_or(100, |v| v.parse().expect("N"));
    let text = std::fs::read_to_string(&path).expect("episodes.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap_or_else(|| panic!("no column {n}"));
    let (c_phase, c_option, c_context, c_reward) = (col("phase"), col("option"), col("context"), col("true_reward"));
    let c_omega: Vec<usize> = (0..6).map(|j| col(&format!("omega_{j}"))).collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect::<Vec<_>>()).filter(|r| r[c_phase] != "initial").collect();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let noise: Vec<[f64; 3]> = (0..100).map(|_| [0, 1, 2].map(|_| StandardNormal.sample(&mut rng))).collect();
    let (mut dp_clean, mut dp_noisy, mut r_noisy, mut r_logged) = (0.0, 0.0, 0.0, 0.0);
    let tail = &rows[rows.len().saturating_sub(last)..];
    for r in tail {
        let opt = if r[c_option] == "0" { BallOption::Left } else { BallOption::Right };
        let s: f64 = r[c_context].parse().unwrap();
        let w: [f64; 6] = std::array::from_fn(|j| r[c_omega[j]].parse().unwrap());
        dp_clean += throw(&p, opt, &w, s).unwrap().outcome[0];
        for e in &noise {
            let mut x = w;
            for j in 0..3 {
                x[3 + j] += p.qdot_noise_std * e[j];
            }
            let t = throw(&p, opt, &x, s).unwrap();
            dp_noisy += t.outcome[0] / noise.len() as f64;
            r_noisy += t.true_reward / noise.len() as f64;
        }
        r_logged += r[c_reward].parse::<f64>().unwrap();
    }
    let n = tail.len() as f64;
    println!(
        "last {} learning rollouts: dp of the commanded omega {:.3} (noise-free), {:.3} (expected under the noise); true reward logged {:.3}, expected {:.3}",
        tail.len(), dp_clean / n, dp_noisy / n, r_logged / n, r_noisy / n
    );
}
