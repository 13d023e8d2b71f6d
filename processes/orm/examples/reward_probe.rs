//! Replays a ball run's outcomes and answers through the orm's state machine up to an episode
//! and prints the outcome reward model R̄(o) there, on a grid of outcomes o = (Δp, v0), beside
//! the true reward in the model's units.
//!
//! `cargo run --release -p prefhrl-orm --example reward_probe -- CONFIG RUN_DIR EPISODE`
//!
//! RUN_DIR holds the run's episodes.csv and queries.csv (from `inproc` or `supervisor start`);
//! the machine asks the run's own queries again (it is deterministic) and each gets the run's
//! recorded answer. Printed: the hyper-parameters, then per v0 row R̄(Δp, v0) − R̄(0.1, 7) and
//! (R(Δp, v0) − R(0.1, 7))/√2 (the synthetic oracle's noise N(0, 1) per outcome is the model's
//! preference noise σ_h = 1/√2 per outcome after that scaling), and the outcomes' v0 range.

use std::collections::HashMap;
use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, bail};
use prefhrl_config::Config;
use prefhrl_orm::OrmMachine;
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
    let [config, dir, episode] = args.as_slice() else {
        bail!("usage: reward_probe CONFIG RUN_DIR EPISODE");
    };
    let config = Config::load(Path::new(config))?;
    let until: u64 = episode.parse().with_context(|| format!("EPISODE: not a number: {episode:?}"))?;
    let dir = Path::new(dir);
    let episodes = read_csv(&dir.join("episodes.csv"))?;
    let mut answers = HashMap::new();
    for row in read_csv(&dir.join("queries.csv"))? {
        let id: u64 = field(&row, "query_id", "queries.csv")?;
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
    let true_reward = |dp: f64, v0: f64| -dp - 0.01 * v0 * v0 + 3.0;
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
    Ok(())
}
