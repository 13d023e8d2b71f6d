//! `supervisor`: starts, watches, restarts and stops the prefhrl pipeline.
//!
//! ```text
//! supervisor start CONFIG [--seed N] [--rollouts N] [--run-dir DIR]
//! supervisor status RUN_DIR
//! supervisor stop RUN_DIR
//! supervisor validate CONFIG
//! supervisor report RUN_DIR [RUN_DIR…] [--out DIR] [--window N]
//! supervisor inspect RUN_DIR
//! ```
//! Exit codes: 0 success (a run that spent its budget), 1 a failed or interrupted run,
//! 2 usage and configuration errors.

use clap::{Parser, Subcommand};
use prefhrl_supervisor::{Failure, StartOptions};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(name = "supervisor", about = "Runs the prefhrl pipeline: starts, watches, restarts and stops its processes")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Start a run in the foreground; prints the run directory when done.
    Start {
        /// The run configuration (TOML).
        config: PathBuf,
        /// Override `run.seed`.
        #[arg(long)]
        seed: Option<u64>,
        /// Override `run.rollouts`.
        #[arg(long)]
        rollouts: Option<u64>,
        /// Run directory (default: `<run.runs_dir>/<run-id>`).
        #[arg(long = "run-dir", value_name = "DIR")]
        run_dir: Option<PathBuf>,
    },
    /// Show a run's progress and processes.
    Status { run_dir: PathBuf },
    /// Ask the supervisor of a run to stop it (orderly: stop message, SIGTERM, SIGKILL).
    Stop { run_dir: PathBuf },
    /// Check a configuration file.
    Validate { config: PathBuf },
    /// Plot the learning curves of one or more finished runs (mean ± std over runs) to SVG and
    /// print the table of reward, fraction of ceiling, correct option and queries.
    Report {
        /// Run directories (each with an episodes.csv).
        #[arg(required = true)]
        run_dirs: Vec<PathBuf>,
        /// Where the SVG files go (default: the first run directory's `plots/`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Moving-average window, in rollouts.
        #[arg(long, default_value_t = 25)]
        window: usize,
    },
    /// Performance of a run from its traces: per-stage latency (count, p50, p95, max), IPC hop
    /// latency per message type, the critical path of the median episode, and the share of
    /// wall time the physics sat idle waiting for an Action.
    Inspect { run_dir: PathBuf },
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
        Ok(code) => code,
        Err(Failure::Usage(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Run(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    match cli.command {
        Cmd::Start { config, seed, rollouts, run_dir } => {
            prefhrl_supervisor::start(StartOptions { config, seed, rollouts, run_dir })
        }
        Cmd::Status { run_dir } => prefhrl_supervisor::status(&run_dir),
        Cmd::Stop { run_dir } => prefhrl_supervisor::stop(&run_dir),
        Cmd::Validate { config } => prefhrl_supervisor::validate(&config),
        Cmd::Report { run_dirs, out, window } => {
            let out = out.unwrap_or_else(|| run_dirs[0].join("plots"));
            let table = prefhrl_record::report::render(&run_dirs, &out, window).map_err(Failure::Usage)?;
            print!("{table}");
            println!("plots: {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Inspect { run_dir } => {
            let text = prefhrl_supervisor::inspect::inspect(&run_dir).map_err(Failure::Usage)?;
            print!("{text}");
            Ok(ExitCode::SUCCESS)
        }
    }
}
