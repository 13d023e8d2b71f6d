//! What the execution noise leaves of the reward ceiling, at the postures a learner uses.
//!
//! The ceiling (`ceiling` binary) is the best *noise-free* reward at a context; its ω sits at
//! the stretched (singular) posture with huge joint velocities, where the execution noise
//! `q̇ + N(0, 0.05²)` per joint hardly moves the ball — not a posture a learner reaches. This
//! takes the commanded ω of a run's learning rollouts (an `episodes.csv`), and for each prints
//! the Monte-Carlo mean true reward of that ω executed with noise, and of the best ω a local
//! coordinate search of that noisy mean finds from it (common random numbers): the gap between
//! the two is what the lower level leaves at that posture, the gap between the second and the
//! ceiling what the noise (and the posture) costs.
//!
//! `cargo run --release -p prefhrl-ball --example noisy_ceiling -- EPISODES_CSV [from] [to] [draws]`

use prefhrl_ball::{throw, BallOption, BallParams};
use rand::{rngs::StdRng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

fn noisy_mean(params: &BallParams, option: BallOption, omega: &[f64; 6], s: f64, noise: &[[f64; 3]]) -> f64 {
    let sigma = params.qdot_noise_std;
    let mut sum = 0.0;
    for e in noise {
        let mut w = *omega;
        for j in 0..3 {
            w[3 + j] += sigma * e[j];
        }
        sum += throw(params, option, &w, s).map(|t| t.true_reward).unwrap_or(-1e9);
    }
    sum / noise.len() as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).ok_or("usage: noisy_ceiling EPISODES_CSV [from] [to] [draws]")?;
    let from: usize = args.get(2).map(|a| a.parse()).transpose()?.unwrap_or(400);
    let to: usize = args.get(3).map(|a| a.parse()).transpose()?.unwrap_or(500);
    let draws: usize = args.get(4).map(|a| a.parse()).transpose()?.unwrap_or(200);
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty file")?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or(format!("no column {name}"));
    let (c_phase, c_opt, c_s, c_w0, c_r, c_ceil) =
        (col("phase")?, col("option")?, col("context")?, col("omega_0")?, col("true_reward")?, col("ceiling")?);
    let params = BallParams::default();
    let mut rng = StdRng::seed_from_u64(7);
    let noise: Vec<[f64; 3]> = (0..draws)
        .map(|_| std::array::from_fn(|_| StandardNormal.sample(&mut rng)))
        .collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect::<Vec<_>>()).filter(|r| r[c_phase] != "initial").collect();
    let (mut n, mut sums) = (0.0, [0.0; 5]);
    for r in rows.iter().take(to).skip(from) {
        let option = if r[c_opt] == "0" { BallOption::Left } else { BallOption::Right };
        let s: f64 = r[c_s].parse()?;
        let omega: [f64; 6] = std::array::from_fn(|i| r[c_w0 + i].parse().unwrap_or(f64::NAN));
        let at = noisy_mean(&params, option, &omega, s, &noise);
        let (mut best, mut best_v) = (omega, at);
        let mut step = [0.05, 0.05, 0.05, 0.1, 0.1, 0.1];
        for _ in 0..40 {
            let mut improved = false;
            for d in 0..6 {
                for sign in [-1.0, 1.0] {
                    let mut w = best;
                    w[d] += sign * step[d];
                    let v = noisy_mean(&params, option, &w, s, &noise);
                    if v > best_v {
                        (best, best_v, improved) = (w, v, true);
                    }
                }
            }
            if !improved {
                step.iter_mut().for_each(|x| *x *= 0.5);
            }
        }
        let free = throw(&params, option, &best, s).map(|t| t.true_reward).unwrap_or(f64::NAN);
        let vals = [r[c_r].parse::<f64>()?, at, best_v, free, r[c_ceil].parse::<f64>()?];
        n += 1.0;
        for (a, v) in sums.iter_mut().zip(vals) {
            *a += v;
        }
    }
    println!(
        "rollouts {from}-{to}: realised {:.4}, commanded omega's noisy mean {:.4}, local optimum's noisy mean {:.4} (noise-free {:.4}), ceiling {:.4}",
        sums[0] / n, sums[1] / n, sums[2] / n, sums[3] / n, sums[4] / n
    );
    Ok(())
}
