//! Replays a ball run's outcomes and answers through the orm's state machine up to an episode
//! and prints the outcome reward model R̄(o) there, on a grid of outcomes o = (Δp, v0), beside
//! the true reward in the model's units.
//!
//! `cargo run --release -p prefhrl-orm --example reward_probe -- CONFIG RUN_DIR EPISODE [LO:HI:FLOOR[:CEILING] ...]`
//!
//! RUN_DIR holds the run's episodes.csv and queries.csv (from `inproc` or `supervisor start`);
//! the machine asks the run's own queries again (it is deterministic) and each gets the run's
//! recorded answer. Printed: the hyper-parameters, then per v0 row R̄(Δp, v0) − R̄(0.1, 7) and
//! (R(Δp, v0) − R(0.1, 7))/√2 (the synthetic oracle's noise N(0, 1) per outcome is the model's
//! preference noise σ_h = 1/√2 per outcome after that scaling), and the outcomes' v0 range.
//!
//! Then a two-feature probit fitted to the same answers, P(a ≻ b) = Φ(w·(o_a − o_b)) with
//! o = (Δp, v0) (maximum likelihood by Newton's method, standard errors from the observed
//! information): how much the answers themselves say about each trend, whatever the GP does.
//!
//! Then the ranking R̄ gives the latest 200 outcomes (those near the learner's optimum): Kendall's
//! τ against the true reward over their pairs, and the same after refitting the hyper-parameters
//! on the same answers with each LO:HI:FLOOR[:CEILING] variant (`orm.lengthscale_span_bounds =
//! [LO, HI]`, `orm.linear_slope_floor = FLOOR`, `orm.linear_slope_ceiling = CEILING`, the
//! config's when left out; the config's other hyper-parameter options).

use std::collections::HashMap;
use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, bail};
use prefhrl_config::{Config, LinearSlopePrior};
use prefhrl_orm::OrmMachine;
use prefhrl_prefgp::{HyperOptions, PreferenceGp};
use prefhrl_protocol::*;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("reward_probe: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// Rows of a CSV file with a header, as maps from column name to field.
fn read_csv(path: &Path) -> anyhow::Result<Vec<HashMap<String, String>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().with_context(|| format!("{}: empty", path.display()))?.split(',').map(str::to_owned).collect();
    Ok(lines.map(|l| header.iter().cloned().zip(l.split(',').map(str::to_owned)).collect()).collect())
}

fn field<T: std::str::FromStr>(row: &HashMap<String, String>, name: &str, file: &str) -> anyhow::Result<T> {
    let s = row.get(name).with_context(|| format!("{file}: no column {name}"))?;
    s.parse().map_err(|_| anyhow::anyhow!("{file}: column {name}: not a number: {s:?}"))
}

fn run() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [config, dir, episode, variants @ ..] = args.as_slice() else {
        bail!("usage: reward_probe CONFIG RUN_DIR EPISODE [LO:HI:FLOOR ...]");
    };
    let config_path = config;
    let config = Config::load(Path::new(config_path))?;
    let until: u64 = episode.parse().with_context(|| format!("EPISODE: not a number: {episode:?}"))?;
    let dir = Path::new(dir);
    let episodes = read_csv(&dir.join("episodes.csv"))?;
    let mut answers = HashMap::new();
    let mut answered = Vec::new();
    for row in read_csv(&dir.join("queries.csv"))? {
        let id: u64 = field(&row, "query_id", "queries.csv")?;
        if id <= until && field::<u32>(&row, "skipped", "queries.csv")? == 0 {
            answered.push((field::<usize>(&row, "winner", "queries.csv")?, field::<usize>(&row, "loser", "queries.csv")?));
        }
        answers.insert(id, (field::<u64>(&row, "winner", "queries.csv")?, field::<u64>(&row, "loser", "queries.csv")?, field::<u32>(&row, "skipped", "queries.csv")?));
    }
    let mut machine = OrmMachine::new(&config, 1)?;
    let mut out = SentLog::default();
    let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for row in episodes.iter().take(until as usize + 1) {
        let mut o = Outcome::boxed_zeroed();
        o.header.episode = field(row, "episode", "episodes.csv")?;
        o.option = field(row, "option", "episodes.csv")?;
        o.context_len = 1;
        o.context[0] = field(row, "context", "episodes.csv")?;
        o.omega_len = 6;
        o.outcome_len = 2;
        o.outcome[0] = field(row, "outcome_0", "episodes.csv")?;
        o.outcome[1] = field(row, "outcome_1", "episodes.csv")?;
        vmin = vmin.min(o.outcome[1]);
        vmax = vmax.max(o.outcome[1]);
        machine.handle(Input::Outcome(&o), &mut out);
        let queries: Vec<u64> = out.0.iter().filter(|(t, _, _)| *t == Topic::Query).map(|(_, e, _)| *e).collect();
        out.0.clear();
        for q in queries {
            let &(winner, loser, skipped) = answers.get(&q).with_context(|| format!("query {q} not in queries.csv (another config?)"))?;
            let mut p = Preference::boxed_zeroed();
            p.query_id = q;
            (p.winner, p.loser, p.skipped) = (winner, loser, skipped);
            machine.handle(Input::Preference(&p), &mut out);
        }
        out.0.clear();
    }
    let model = machine.model();
    println!("# episode {until}: {:?}", model.hyper());
    println!("# v0 of the outcomes so far: {vmin:.2} .. {vmax:.2}");
    let named: std::collections::BTreeSet<usize> = answered.iter().flat_map(|&(w, l)| [w, l]).collect();
    let weights = model.outcome_weights();
    let nonzero = weights.iter().filter(|b| **b != 0.0).count();
    let named_nonzero = weights.iter().enumerate().filter(|(i, b)| **b != 0.0 && named.contains(i)).count();
    println!("# outcomes with a weight ≠ 0: {nonzero} of {} ({named_nonzero} of them named by one of the {} outcomes in answers)", weights.len(), named.len());
    let params = config.ball_params();
    let true_reward = |dp: f64, v0: f64| prefhrl_ball::true_reward(&params, [dp, v0]);
    let (r0, _) = model.predict(&[0.1, 7.0])?;
    let dps = [0.0, 0.1, 0.2, 0.4, 0.7, 1.0];
    print!("v0 \\ dp");
    for dp in dps {
        print!(" | {dp:>11.1}");
    }
    println!("   (R̄ − R̄(0.1, 7) / true, model units)");
    for v0 in [5.0, 6.0, 6.5, 7.0, 7.5, 8.0, 8.5, 9.0, 10.0] {
        print!("{v0:>7.1}");
        for dp in dps {
            let (m, s) = model.predict(&[dp, v0])?;
            print!(" | {:+.2}/{:+.2}±{:.2}", m - r0, (true_reward(dp, v0) - true_reward(0.1, 7.0)) / std::f64::consts::SQRT_2, s);
        }
        println!();
    }
    let mut differences = Vec::with_capacity(answered.len());
    for &(winner, loser) in &answered {
        let (Some(a), Some(b)) = (model.outcome(winner), model.outcome(loser)) else { bail!("queries.csv names outcome {winner} or {loser}, not replayed") };
        differences.push([a[0] - b[0], a[1] - b[1]]);
    }
    let ([w_dp, w_v0], [se_dp, se_v0]) = probit_fit(&differences);
    println!(
        "# probit on the {} answers: w_dp {w_dp:+.3} ± {se_dp:.3}, w_v0 {w_v0:+.3} ± {se_v0:.3} (truth at v0 = 8 m/s: {:+.3}, {:+.3})",
        differences.len(),
        (true_reward(1.0, 8.0) - true_reward(0.0, 8.0)) / std::f64::consts::SQRT_2,
        (true_reward(0.0, 8.0005) - true_reward(0.0, 7.9995)) / 0.001 / std::f64::consts::SQRT_2
    );
    let first = (until as usize + 1).saturating_sub(200);
    let tau = |m: &PreferenceGp| -> f64 {
        let means = m.mean_at_outcomes();
        let truth: Vec<f64> = (first..=until as usize).map(|i| m.outcome(i).map_or(f64::NAN, |o| true_reward(o[0], o[1]))).collect();
        kendall_tau(&means[first..=until as usize], &truth)
    };
    println!("# Kendall tau of R̄ with the true reward over outcomes {first}..={until}: {:.4} ({config_path})", tau(model));
    let spans: Vec<f64> = (0..model.dim())
        .map(|d| {
            let xs = (0..model.num_outcomes()).filter_map(|i| model.outcome(i).map(|o| o[d]));
            let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
            (hi - lo).max(1e-3)
        })
        .collect();
    for variant in variants {
        let parts: Vec<f64> = variant.split(':').map(str::parse).collect::<Result<_, _>>().with_context(|| format!("variant {variant:?}: not LO:HI:FLOOR[:CEILING]"))?;
        let (lo, hi, floor, ceiling) = match parts[..] {
            [lo, hi, floor] => (lo, hi, floor, config.orm.linear_slope_ceiling),
            [lo, hi, floor, ceiling] => (lo, hi, floor, ceiling),
            _ => bail!("variant {variant:?}: not LO:HI:FLOOR[:CEILING]"),
        };
        let mut refit = model.clone();
        let opts = HyperOptions {
            ratio_bounds: (config.orm.min_sigma_ratio, HyperOptions::default().ratio_bounds.1),
            tie_linear: config.orm.linear_slope_prior == LinearSlopePrior::Shared,
            linear_floor: floor,
            linear_ceiling: ceiling,
            lengthscale_bounds: Some(spans.iter().map(|&sp| (lo * sp, hi * sp)).collect()),
            ..HyperOptions::default()
        };
        refit.fit_hyperparameters(&opts)?;
        refit.fit()?;
        let (r0, _) = refit.predict(&[0.1, 7.0])?;
        let row: Vec<String> = [6.0, 7.0, 8.0, 9.0, 10.0].iter().map(|&v0| refit.predict(&[0.1, v0]).map(|(m, _)| format!("{:+.2}", m - r0))).collect::<Result<_, _>>()?;
        println!("# refit {variant}: tau {:.4}; R̄(0.1, v0) − R̄(0.1, 7) at v0 = 6..10: {} (true {}); {:?}", tau(&refit), row.join(" "), [6.0f64, 7.0, 8.0, 9.0, 10.0].iter().map(|&v0| format!("{:+.2}", (true_reward(0.1, v0) - true_reward(0.1, 7.0)) / std::f64::consts::SQRT_2)).collect::<Vec<_>>().join(" "), refit.hyper());
    }
    Ok(())
}

/// Maximum-likelihood w of P(winner ≻ loser) = Φ(w·d) over the differences d = o_winner − o_loser,
/// by Newton's method on Σ ln Φ(w·d); returns w and the standard errors √diag((−H)⁻¹).
fn probit_fit(differences: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    let mut w = [0.0f64; 2];
    let mut covariance = [[f64::NAN; 2]; 2];
    for _ in 0..50 {
        let (mut g, mut h) = ([0.0; 2], [[0.0; 2]; 2]);
        for d in differences {
            let t = prefhrl_prefgp::normal::probit_terms(w[0] * d[0] + w[1] * d[1]);
            for i in 0..2 {
                g[i] += t.d1 * d[i];
                for j in 0..2 {
                    h[i][j] += t.d2 * d[i] * d[j];
                }
            }
        }
        let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
        if !(det.abs() > 0.0) {
            break;
        }
        let inverse = [[h[1][1] / det, -h[0][1] / det], [-h[1][0] / det, h[0][0] / det]];
        w[0] -= inverse[0][0] * g[0] + inverse[0][1] * g[1];
        w[1] -= inverse[1][0] * g[0] + inverse[1][1] * g[1];
        covariance = [[-inverse[0][0], -inverse[0][1]], [-inverse[1][0], -inverse[1][1]]];
    }
    (w, [covariance[0][0].sqrt(), covariance[1][1].sqrt()])
}

/// Kendall's τ_b of two equally long sequences (ties in either count neither way).
fn kendall_tau(a: &[f64], b: &[f64]) -> f64 {
    let (mut concordant, mut discordant, mut ties_a, mut ties_b) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for i in 0..a.len() {
        for j in i + 1..a.len() {
            let (da, db) = (a[i] - a[j], b[i] - b[j]);
            if da == 0.0 && db == 0.0 {
                continue;
            } else if da == 0.0 {
                ties_a += 1.0;
            } else if db == 0.0 {
                ties_b += 1.0;
            } else if da * db > 0.0 {
                concordant += 1.0;
            } else {
                discordant += 1.0;
            }
        }
    }
    (concordant - discordant) / ((concordant + discordant + ties_a) * (concordant + discordant + ties_b)).sqrt()
}
