//! `cargo run --release -p prefhrl-learner --example model_cost [ROUNDS]`: the cost of one
//! model-based update (`learner.model_iterations` = 20, `model_samples` = 1000, the default
//! config's settings) of the left option, with a forward model fitted to 200 throws of the
//! initial policy and the true-reward surrogate, for the REPS tolerances of the paper's update
//! (`kl_tolerance` 1e-3, `inner_tolerance` 1e-10) and for the model iterations' looser ones
//! (`learner.model_kl_tolerance`); A B A B, one thread. Prints ms per update, the ratio, and the
//! expected noise-free true reward of the improved policy both ways.

use std::time::Instant;

use prefhrl_ball::{BallOption, throw};
use prefhrl_config::Config;
use prefhrl_learner::model::ModelSearch;
use prefhrl_policy::surrogate::{ThrowWindow, ball_model_input, fill_surrogate};
use prefhrl_protocol::*;
use prefhrl_reps::{LinearGaussianPolicy, RepsConfig, RepsWorkspace};
use rand::SeedableRng;

fn expected_reward(policy: &LinearGaussianPolicy, contexts: &[f64], p: &prefhrl_ball::BallParams, rng: &mut rand_chacha::ChaCha8Rng) -> f64 {
    let (mut acc, mut n) = (0.0, 0);
    for &s in contexts {
        for _ in 0..200 {
            let Ok(w) = policy.sample(&[s], rng) else { continue };
            let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
            acc += throw(p, BallOption::Left, &w6, s).map(|t| t.true_reward).unwrap_or(-10.0);
            n += 1;
        }
    }
    acc / n.max(1) as f64
}

fn main() -> anyhow::Result<()> {
    let rounds: usize = std::env::args().nth(1).map_or(Ok(3), |v| v.parse())?;
    let config = Config::default();
    let p = config.ball_params();
    let policy = prefhrl_policy::initial_policies(&config)?.remove(0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let contexts: Vec<f64> = (0..40).map(|i| 2.0 + 0.1 * i as f64).collect();
    let mut window = ThrowWindow::new(200);
    for i in 0..200 {
        let s = contexts[i % contexts.len()];
        let w = policy.sample(&[s], &mut rng)?;
        let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
        let t = throw(&p, BallOption::Left, &w6, s)?;
        let c = prefhrl_ball::ContextFreeOutcome::of_throw(&t);
        let x = ball_model_input(&p, 0, &w).ok_or_else(|| anyhow::anyhow!("no model input"))?;
        window.push(s, x, [c.p_hit[0], c.p_hit[1], c.v0]);
    }
    let mut d = Dataset::boxed_zeroed();
    fill_surrogate(&mut d.surrogate, &RewardTable::boxed_zeroed(), true, &[window.clone(), window], None);
    let base = RepsConfig { epsilon: 2.0, ridge: 1e-2, min_variance: vec![1e-4], max_entropy_decrease: Some(0.2), ..RepsConfig::default() };
    let loose = RepsConfig { kl_tolerance: 0.05, inner_tolerance: 1e-6, ..base.clone() };
    let searches = [("tight (paper's tolerances)", base), ("loose (kl_tolerance 0.05, inner 1e-6)", loose)];
    let mut times = vec![Vec::new(); 2];
    let mut rewards = vec![0.0; 2];
    for _ in 0..rounds {
        for (j, (_, reps)) in searches.iter().enumerate() {
            let search = ModelSearch { iterations: 20, samples: 1000, reps: reps.clone(), params: p.clone(), warm_eta_factor: None, outcome_box: prefhrl_config::ModelOutcomes::Any, outcome_margin: 0.0, trend_penalty: 0.0, newton_dual: false, grouped_dual: false, reward_table: false };
            let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let mut ws = RepsWorkspace::new();
            let t0 = Instant::now();
            let (improved, _) = search.improve(&policy, 0, &[], &contexts, &d.surrogate, &mut r, &mut ws)?;
            times[j].push(t0.elapsed().as_secs_f64() * 1e3);
            rewards[j] = expected_reward(&improved, &contexts, &p, &mut r);
        }
    }
    for (j, (name, _)) in searches.iter().enumerate() {
        let mut t = times[j].clone();
        t.sort_by(f64::total_cmp);
        println!("{name}: median {:.1} ms per update (min {:.1}), expected noise-free reward after {:.3}", t[t.len() / 2], t[0], rewards[j]);
    }
    let med = |v: &Vec<f64>| {
        let mut t = v.clone();
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    println!("ratio tight / loose: {:.2}", med(&times[0]) / med(&times[1]));
    Ok(())
}
