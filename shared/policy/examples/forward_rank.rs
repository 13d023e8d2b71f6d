//! How well each forward model ranks the ω of one context — what the model iterations' C-REPS
//! uses — measured on a run's throws.
//!
//! For learning rollouts e in a block of a run's `episodes.csv`, the models are built from the
//! throws before e exactly as gating builds them: the quadratic model on the option's latest
//! 80 throws (measured ω → (p_hit, v0)), the ballistic model on every earlier landing. Each
//! throw's hit point is recomputed from its executed ω by the task's simulator (it is
//! deterministic given the executed ω). At e's context s, 200 candidates
//! ω′ = ω_e + δ, δ ~ N(0, diag(0.05², 0.05², 0.05², 0.15², 0.15², 0.15²)) (rad, rad/s; about
//! the spread of a late policy) are scored by the true reward of the outcome each model
//! predicts and by the exact true reward of ω′ at s; the line printed is the mean Spearman
//! rank correlation over the block's episodes, and the mean absolute hit error.
//!
//! `cargo run --release -p prefhrl-policy --example forward_rank -- EPISODES_CSV [from] [to]`

use prefhrl_ball::{BallOption, BallParams, ContextFreeOutcome, throw, true_reward};
use prefhrl_policy::ballistic::{BallisticModel, LandscapeSamples};
use prefhrl_policy::surrogate::{ThrowWindow, ball_model_input, model_at};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    for (rank, &i) in idx.iter().enumerate() {
        r[i] = rank as f64;
    }
    r
}

fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).ok_or("usage: forward_rank EPISODES_CSV [from] [to]")?;
    let from: usize = args.get(2).map(|a| a.parse()).transpose()?.unwrap_or(400);
    let to: usize = args.get(3).map(|a| a.parse()).transpose()?.unwrap_or(500);
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty file")?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or(format!("no column {name}"));
    let (c_phase, c_opt, c_s, c_x0) = (col("phase")?, col("option")?, col("context")?, col("executed_0")?);
    let params = BallParams::default();
    let mut windows = vec![ThrowWindow::new(80), ThrowWindow::new(80)];
    let mut ground = LandscapeSamples::new();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let stds = [0.05, 0.05, 0.05, 0.15, 0.15, 0.15];
    let noise: Vec<Normal<f64>> = stds.iter().map(|s| Normal::new(0.0, *s)).collect::<Result<_, _>>()?;
    let (mut learning, mut n, mut cands) = (0usize, 0.0, 0.0);
    let (mut rho_q, mut rho_b, mut err_q, mut err_b) = (0.0, 0.0, 0.0, 0.0);
    for line in lines {
        let r: Vec<&str> = line.split(',').collect();
        let option_index: usize = r[c_opt].parse()?;
        let option = if option_index == 0 { BallOption::Left } else { BallOption::Right };
        let s: f64 = r[c_s].parse()?;
        let executed: [f64; 6] = std::array::from_fn(|i| r[c_x0 + i].parse().unwrap_or(f64::NAN));
        let is_learning = r[c_phase] != "initial";
        if is_learning && learning >= from && learning < to {
            let quad = model_at(&windows[option_index].fit(), s, &params);
            let ball = BallisticModel::new(params.gravity, ground.points().collect());
            if let (Some(quad), Some(ball)) = (quad, ball) {
                let (mut exact, mut pq, mut pb) = (Vec::new(), Vec::new(), Vec::new());
                let mut phi = Vec::new();
                for _ in 0..200 {
                    let w: [f64; 6] = std::array::from_fn(|j| executed[j] + noise[j].sample(&mut rng));
                    let Ok(t) = throw(&params, option, &w, s) else { continue };
                    let Some(x) = ball_model_input(&params, option_index as u32, &w) else { continue };
                    let mut cq = [0.0; 3];
                    if quad.predict(&x, &mut phi, &mut cq).is_none() {
                        continue;
                    }
                    let Some(cb) = ball.predict(&x) else { continue };
                    let score = |c: [f64; 3]| -> f64 {
                        ContextFreeOutcome::new([c[0], c[1]], c[2].max(0.0))
                            .and_then(|f| f.outcome_at(&params, s))
                            .map(|o| true_reward(&params, o))
                            .unwrap_or(f64::NEG_INFINITY)
                    };
                    exact.push(t.true_reward);
                    pq.push(score(cq));
                    pb.push(score(cb));
                    err_q += (cq[0] - t.hit[0]).abs();
                    err_b += (cb[0] - t.hit[0]).abs();
                }
                cands += exact.len() as f64;
                rho_q += spearman(&pq, &exact);
                rho_b += spearman(&pb, &exact);
                n += 1.0;
            }
        }
        // The throw joins the models after it was used, as in gating.
        if let Ok(t) = throw(&params, option, &executed, s) {
            let c = ContextFreeOutcome::of_throw(&t);
            if let Some(x) = ball_model_input(&params, option_index as u32, &executed) {
                windows[option_index].push(s, x, [c.p_hit[0], c.p_hit[1], c.v0]);
                ground.push_landing(c.p_hit, [x[0], x[1]], (params.landscape.x_min, params.landscape.x_max));
            }
        }
        learning += is_learning as usize;
    }
    println!(
        "rollouts {from}-{to} ({n} episodes): Spearman with the exact reward within the context: quadratic {:.3}, ballistic {:.3}; mean |p_hit,x error|: quadratic {:.3} m, ballistic {:.4} m",
        rho_q / n,
        rho_b / n,
        err_q / cands,
        err_b / cands
    );
    Ok(())
}
