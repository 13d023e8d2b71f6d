//! `cargo run --release -p prefhrl-study --bin reps_option -- [FLAGS]`
//!
//! Offline study of the ball task's lower-level learning, one option (left base, s ~ U(2, 6)):
//! contextual REPS (the workspace's `prefhrl-reps`) on throws simulated with `prefhrl-ball`,
//! learning from the true reward of the noisy throws (no preferences, no gating). It separates
//! what REPS can do from what the reward models give it:
//!
//! * real samples only (the latest `--window` rollouts);
//! * plus `--virtual N` virtual samples per update, ω from the policy (optionally broadened,
//!   `--vspread κ`, `--vmin σ`: σ/4 on the angles, σ on the velocities) at the window's contexts,
//!   scored either by the exact noise-free reward ("perfect model", optionally with
//!   `--snoise` independent noise) or, with `--gp 1`, by the mean of a context-parameter GP on all
//!   real rollouts so far (ARD SE, prior mean = the minimum target, hyper-parameters refitted
//!   every `--gpevery` rollouts: the pipeline's `gating` model);
//! * `--ent γ`: REPS with at most γ nats entropy decrease per update; `--vcov 0`: the covariance
//!   from the real samples only.
//!
//! Printed: per seed the mean true reward of learning rollouts N/2 ± 25 and of the last 50, and
//! the expected reward of the final policy's mean; then the mean of the last-50 figure over seeds.
//! `--diag 1` (seed 1) prints, every 50 rollouts, the correlation of the GP's scores of the virtual
//! samples with their exact rewards, overall and within contexts (scores minus their context's
//! mean).
//!
//! Other flags: --seeds 4 --rollouts 250 --every 5 --window 40 --eps 1.0 --ridge 1e-2
//! --minstd 0.01 --features 10 --bw 1.0 (the values of configs/ball_throw_paper.toml, each option
//! getting about half of the 500 rollouts); --cleanreal 1 (REPS sees the noise-free reward of the
//! real rollouts); --kin 1 (GP input: context, release point and velocity instead of (s, ω));
//! --gpreal 1 (the real samples' rewards replaced by the GP mean); --mom β (momentum on W);
//! --lcb κ (GP scores µ − κ σ instead of µ).

use prefhrl_ball::{BallOption, BallParams, release_state, throw, throw_noisy};
use prefhrl_gp::{GpRegression, Hyper, HyperFitOptions};
use prefhrl_reps::{ContextFeatures, CovarianceCorrection, LinearGaussianPolicy, RepsConfig, Sample, reps_update};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn arg(name: &str, default: f64) -> f64 {
    let a: Vec<String> = std::env::args().collect();
    match a.iter().position(|x| x == name) {
        Some(i) => a.get(i + 1).and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("{name} needs a number")),
        None => default,
    }
}

fn reward(p: &BallParams, w: &[f64], s: f64) -> f64 {
    let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
    throw(p, BallOption::Left, &w6, s).map(|t| t.true_reward).unwrap_or(-10.0)
}

fn gp_input(p: &BallParams, kin: bool, s: f64, w: &[f64]) -> Vec<f64> {
    let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
    if kin {
        let (r, v) = release_state(p, BallOption::Left, &w6);
        vec![s, r[0], r[1], v[0], v[1]]
    } else {
        let mut x = vec![s];
        x.extend_from_slice(&w6);
        x
    }
}

fn corr(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let sab: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let saa: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let sbb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    sab / (saa * sbb).sqrt()
}

fn main() {
    let p = BallParams::default();
    let (eps, window, n_virtual) = (arg("--eps", 1.0), arg("--window", 40.0) as usize, arg("--virtual", 0.0) as usize);
    let (vspread, vmin, vcov) = (arg("--vspread", 1.0), arg("--vmin", 0.0), arg("--vcov", 1.0) > 0.5);
    let (ent, min_std, ridge) = (arg("--ent", f64::INFINITY), arg("--minstd", 0.01), arg("--ridge", 1e-2));
    let (every, rollouts, m, bw) = (arg("--every", 5.0) as usize, arg("--rollouts", 250.0) as usize, arg("--features", 10.0) as usize, arg("--bw", 1.0));
    let (use_gp, gp_every, kin, gp_real) = (arg("--gp", 0.0) > 0.5, arg("--gpevery", 50.0) as usize, arg("--kin", 0.0) > 0.5, arg("--gpreal", 0.0) > 0.5);
    let (snoise, clean_real, momentum, diag) = (arg("--snoise", 0.0), arg("--cleanreal", 0.0) > 0.5, arg("--mom", 0.0), arg("--diag", 0.0) > 0.5);
    let seeds = arg("--seeds", 4.0) as u64;
    let lcb = arg("--lcb", 0.0);
    let (lo, hi, initial) = (2.0, 6.0, 25usize);
    let gdim = if kin { 5 } else { 7 };
    let mut finals = Vec::new();
    for seed in 1..=seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centres: Vec<f64> = (0..m).map(|i| 2.0 + 8.0 * i as f64 / (m.max(2) - 1) as f64).collect();
        let feats = ContextFeatures::new(1, centres, vec![bw]).unwrap();
        let mut pol = LinearGaussianPolicy::context_independent(feats, &p.initial_policy_means[0], &p.initial_policy_stds[0]).unwrap();
        let cfg = RepsConfig {
            epsilon: eps,
            ridge,
            min_variance: vec![min_std * min_std],
            covariance_correction: CovarianceCorrection::None,
            max_entropy_decrease: ent.is_finite().then_some(ent),
            ..RepsConfig::default()
        };
        let mut data: Vec<Sample> = Vec::new();
        let mut rewards = Vec::new();
        let mut gp = GpRegression::new(gdim, Hyper::new(1.0, 0.3, vec![1.0; gdim]).unwrap()).unwrap();
        let (mut gx, mut gy): (Vec<Vec<f64>>, Vec<f64>) = (Vec::new(), Vec::new());
        let mut offset = 0.0;
        let mut velocity: Vec<f64> = Vec::new();
        for t in 0..initial + rollouts {
            let s = lo + (hi - lo) * rng.random::<f64>();
            let w = pol.sample(&[s], &mut rng).unwrap();
            let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
            let r = throw_noisy(&p, BallOption::Left, &w6, s, &mut rng).map(|t| t.throw.true_reward).unwrap_or(-10.0);
            if t >= initial {
                rewards.push(r);
            }
            let seen = if clean_real { reward(&p, &w, s) } else { r };
            data.push(Sample { context: vec![s], omega: w.clone(), reward: seen });
            if use_gp {
                let x = gp_input(&p, kin, s, &w);
                gx.push(x.clone());
                gy.push(seen);
                gp.push(&x, seen - offset).unwrap();
                let min = gy.iter().copied().fold(f64::INFINITY, f64::min);
                if min != offset {
                    offset = min;
                    let y: Vec<f64> = gy.iter().map(|v| v - offset).collect();
                    gp.set_targets(&y).unwrap();
                }
                if t + 1 == initial || (t + 1 > initial && (t + 1 - initial) % gp_every == 0) {
                    let opts = HyperFitOptions { restarts: 2, ..HyperFitOptions::default() };
                    let _ = gp.fit_hyperparameters(&opts, &mut rng);
                }
            }
            if t + 1 < initial || (t + 1 - initial) % every != 0 {
                continue;
            }
            let skip = data.len().saturating_sub(window);
            let mut samples: Vec<Sample> = data[skip..].to_vec();
            if use_gp && gp_real {
                for x in samples.iter_mut() {
                    x.reward = gp.predict(&gp_input(&p, kin, x.context[0], &x.omega)).mean + offset;
                }
            }
            let n_real = samples.len();
            for _ in 0..n_virtual {
                let s = data[skip + rng.random_range(0..n_real)].context[0];
                let mut w = pol.mean(&[s]).unwrap();
                let l = pol.cholesky();
                let z: Vec<f64> = (0..6).map(|_| StandardNormal.sample(&mut rng)).collect();
                for i in 0..6 {
                    for j in 0..=i {
                        w[i] += vspread * l[i * 6 + j] * z[j];
                    }
                }
                if vmin > 0.0 {
                    for (i, wi) in w.iter_mut().enumerate() {
                        let z: f64 = StandardNormal.sample(&mut rng);
                        *wi += vmin * if i < 3 { 0.25 } else { 1.0 } * z;
                    }
                }
                let score = if use_gp {
                    let pr = gp.predict(&gp_input(&p, kin, s, &w));
                    pr.mean + offset - lcb * pr.variance.sqrt()
                } else if snoise > 0.0 {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    reward(&p, &w, s) + snoise * z
                } else {
                    reward(&p, &w, s)
                };
                samples.push(Sample { context: vec![s], omega: w, reward: score });
            }
            if diag && use_gp && seed == 1 && n_virtual > 0 && (t + 1 - initial) % 50 == 0 {
                let scores: Vec<f64> = samples[n_real..].iter().map(|x| x.reward).collect();
                let exact: Vec<f64> = samples[n_real..].iter().map(|x| reward(&p, &x.omega, x.context[0])).collect();
                // Within contexts: subtract each context's mean score and mean exact reward.
                let mut groups: std::collections::BTreeMap<u64, Vec<usize>> = Default::default();
                for (i, x) in samples[n_real..].iter().enumerate() {
                    groups.entry(x.context[0].to_bits()).or_default().push(i);
                }
                let (mut a, mut b) = (Vec::new(), Vec::new());
                for idx in groups.values().filter(|g| g.len() > 1) {
                    let ma = idx.iter().map(|&i| scores[i]).sum::<f64>() / idx.len() as f64;
                    let mb = idx.iter().map(|&i| exact[i]).sum::<f64>() / idx.len() as f64;
                    for &i in idx {
                        a.push(scores[i] - ma);
                        b.push(exact[i] - mb);
                    }
                }
                eprintln!("rollout {}: corr(GP score, exact) = {:.2}, within contexts {:.2}", t + 1 - initial, corr(&scores, &exact), corr(&a, &b));
            }
            let c = RepsConfig { covariance_samples: if vcov { None } else { Some(n_real) }, ..cfg.clone() };
            if let Ok(rep) = reps_update(&pol, &samples, &c) {
                if momentum > 0.0 {
                    let (f, w, cov) = rep.policy.into_parts();
                    if velocity.is_empty() {
                        velocity = vec![0.0; w.len()];
                    }
                    for ((v, new), old) in velocity.iter_mut().zip(&w).zip(pol.weights()) {
                        *v = momentum * *v + (new - old);
                    }
                    let w: Vec<f64> = pol.weights().iter().zip(&velocity).map(|(a, v)| a + v).collect();
                    pol = LinearGaussianPolicy::from_parts(f, w, cov).unwrap();
                } else {
                    pol = rep.policy;
                }
            }
        }
        let mut mean_policy = 0.0;
        for i in 0..40 {
            let s = lo + (hi - lo) * (i as f64 + 0.5) / 40.0;
            let mu = pol.mean(&[s]).unwrap();
            let w6: [f64; 6] = std::array::from_fn(|j| mu[j]);
            for _ in 0..10 {
                mean_policy += throw_noisy(&p, BallOption::Left, &w6, s, &mut rng).map(|t| t.throw.true_reward).unwrap_or(-10.0) / 400.0;
            }
        }
        let n = rewards.len();
        let last = rewards[n - 50..].iter().sum::<f64>() / 50.0;
        let mid = rewards[n / 2 - 25..n / 2 + 25].iter().sum::<f64>() / 50.0;
        let r2 = |v: Vec<f64>| v.iter().map(|x| (x * 100.0).round() / 100.0).collect::<Vec<_>>();
        eprintln!(
            "seed {seed}: middle {mid:.3}, last 50 {last:.3}, final mean policy {mean_policy:.3}; std {:?}, mean at s = 4 {:?}",
            r2(pol.std_devs()),
            r2(pol.mean(&[4.0]).unwrap())
        );
        finals.push(last);
    }
    let mean = finals.iter().sum::<f64>() / finals.len() as f64;
    let sd = (finals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (finals.len().max(2) - 1) as f64).sqrt();
    println!("last 50 rollouts: {mean:.3} ± {sd:.3} over {} seeds", finals.len());
}
