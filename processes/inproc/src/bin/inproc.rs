//! `inproc CONFIG OUT_DIR [--seed N] [--rollouts N]`: runs a configuration with every state
//! machine in this one process (no IPC) and writes episodes.csv, queries.csv and summary.json
//! into OUT_DIR. The reference the multi-process pipeline is compared against.

use std::process::ExitCode;

use anyhow::{bail, Context as _};

fn run() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut positional = Vec::new();
    let (mut seed, mut rollouts) = (None, None);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--seed" => seed = Some(it.next().context("--seed needs a value")?.parse::<u64>().context("--seed: not an integer")?),
            "--rollouts" => rollouts = Some(it.next().context("--rollouts needs a value")?.parse::<u64>().context("--rollouts: not an integer")?),
            s if s.starts_with("--") => bail!("unknown flag {s}"),
            s => positional.push(s.to_string()),
        }
    }
    let [config_path, out] = positional.as_slice() else { bail!("usage: inproc CONFIG OUT_DIR [--seed N] [--rollouts N]") };
    let mut config = prefhrl_config::Config::load(std::path::Path::new(config_path))?;
    if let Some(s) = seed {
        config.run.seed = s;
    }
    if let Some(r) = rollouts {
        config.run.rollouts = r;
    }
    config.validate().map_err(|(f, m)| anyhow::anyhow!("{f}: {m}"))?;
    let t = std::time::Instant::now();
    let summary = prefhrl_inproc::run_in_process(&config, config.run.seed, std::path::Path::new(out))?;
    eprintln!("{} episodes in {:.1} s", summary.episodes, t.elapsed().as_secs_f64());
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("inproc: {e:#}");
            ExitCode::from(2)
        }
    }
}
