//! `inproc CONFIG OUT_DIR [--seed N] [--rollouts N]`: runs a configuration with every state
//! machine in this one process (no IPC) and writes episodes.csv, queries.csv and summary.json
//! into OUT_DIR. The reference the multi-process pipeline is compared against.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "inproc",
    version,
    about = "Runs a configuration with every state machine in one process (no IPC): the reference the multi-process run equals",
    after_help = "Exit codes: 0 the run completed, 1 it failed, 2 usage and configuration errors.\n\
                  Prints the summary (JSON) on stdout; episodes.csv, queries.csv and summary.json go to OUT_DIR."
)]
struct Cli {
    /// The run configuration (TOML).
    config: PathBuf,
    /// Where episodes.csv, queries.csv and summary.json go (created if missing).
    out_dir: PathBuf,
    /// Override `run.seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Override `run.rollouts`.
    #[arg(long)]
    rollouts: Option<u64>,
}

/// A configuration that cannot be used (exit 2) or a run that failed (exit 1).
enum Failure {
    Usage(anyhow::Error),
    Run(anyhow::Error),
}

fn run(cli: Cli) -> Result<(), Failure> {
    let mut config = prefhrl_config::Config::load(&cli.config).map_err(|e| Failure::Usage(e.into()))?;
    if let Some(s) = cli.seed {
        config.run.seed = s;
    }
    if let Some(r) = cli.rollouts {
        config.run.rollouts = r;
    }
    config
        .validate()
        .map_err(|(f, m)| Failure::Usage(anyhow::anyhow!("{}: field `{f}` (from the command line): {m}", cli.config.display())))?;
    let t = std::time::Instant::now();
    let summary = prefhrl_inproc::run_in_process(&config, config.run.seed, &cli.out_dir)
        .with_context(|| format!("run of {} into {}", cli.config.display(), cli.out_dir.display()))
        .map_err(Failure::Run)?;
    eprintln!("{} episodes in {:.1} s", summary.episodes, t.elapsed().as_secs_f64());
    let json = serde_json::to_string_pretty(&summary).map_err(|e| Failure::Run(e.into()))?;
    println!("{json}");
    Ok(())
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(e)) => {
            eprintln!("inproc: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Run(e)) => {
            eprintln!("inproc: {e:#}");
            ExitCode::from(1)
        }
    }
}
