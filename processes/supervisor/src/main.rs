//! `supervisor`: starts, watches, restarts and stops the prefhrl pipeline.
//!
//! ```text
//! supervisor start CONFIG [--seed N] [--rollouts N] [--run-dir DIR]
//! supervisor status RUN_DIR [--salvage]
//! supervisor resume RUN_DIR [--salvage]
//! supervisor stop RUN_DIR
//! supervisor validate CONFIG
//! supervisor report DIR [DIR…] [--out DIR] [--window N] [--salvage]
//! supervisor inspect RUN_DIR [--salvage]
//! supervisor sweep CONFIG… [--seeds 1-8] [--jobs N] [--processes] --out DIR
//! ```
//! Exit codes: 0 success (a run that spent its budget), 1 a failed or interrupted run,
//! 2 usage and configuration errors.

use clap::{Parser, Subcommand};
use prefhrl_supervisor::{Failure, StartOptions};
use std::path::PathBuf;
use std::process::ExitCode;

const AFTER_HELP: &str = "\
Exit codes: 0 success (a run that spent its budget), 1 a failed or interrupted run, 2 usage and
configuration errors.

Logging: WARN and above on stderr (-v for INFO); RUST_LOG (e.g. RUST_LOG=debug) wins over both.
No colours when stderr is not a terminal or NO_COLOR is set. Full plain-text logs of every
process in RUN_DIR/logs/.

Attach mode (oracle.mode = \"attach\"): `start` prints the run's token as the lines to copy,
`oracle web|human --run RUN_DIR --token TOKEN`; an oracle without it is refused.

Every iceoryx2 open and cleanup runs under a deadline (PREFHRL_IPC_DEADLINE_MS, default 30000):
a call stuck past it ends the command with a message naming the file it is stuck on.";

#[derive(Debug, Parser)]
#[command(
    name = "supervisor",
    version,
    about = "Runs the prefhrl pipeline: starts, watches, restarts and stops its processes",
    after_help = AFTER_HELP
)]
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
        /// INFO log lines on stderr (default: WARN and above).
        #[arg(short, long)]
        verbose: bool,
    },
    /// Show a run's progress and processes; names any damage in its journal (exit 1 unless
    /// --salvage).
    Status {
        /// The run directory (printed by `start`).
        run_dir: PathBuf,
        /// Accept a damaged journal: count its intact prefix (the damage is still reported).
        #[arg(long)]
        salvage: bool,
    },
    /// Continue a run whose supervisor died or was stopped, from its journal: the processes
    /// rebuild their state from it and the run goes on with the same episodes as an
    /// uninterrupted run.
    Resume {
        /// The run directory (printed by `start`).
        run_dir: PathBuf,
        /// Continue from the intact prefix of a damaged journal (what was lost is computed
        /// again; answers a person gave after the damage are lost).
        #[arg(long)]
        salvage: bool,
        /// INFO log lines on stderr (default: WARN and above).
        #[arg(short, long)]
        verbose: bool,
    },
    /// Ask the supervisor of a run to stop it (orderly: stop message, SIGTERM, SIGKILL).
    Stop {
        /// The run directory (printed by `start`).
        run_dir: PathBuf,
    },
    /// Check a configuration file.
    Validate {
        /// The run configuration (TOML).
        config: PathBuf,
    },
    /// Plot the learning curves of groups of runs, overlaid (mean ± std over each group's runs),
    /// to SVG, and print each group's table of reward, fraction of ceiling (or success), correct
    /// option and queries in summary.json's 50-rollout blocks.
    Report {
        /// Run directories (each with an episodes.csv: together one group) or folders of runs
        /// (each one group, labelled by the folder's name), e.g. `sweep/ours sweep/paper`.
        #[arg(required = true)]
        run_dirs: Vec<PathBuf>,
        /// Where the SVG files go (default: the first directory's `plots/`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Moving-average window of the curves, in rollouts (at least 1).
        #[arg(long, default_value_t = 25, value_parser = clap::value_parser!(u64).range(1..))]
        window: u64,
        /// Report runs whose journal is damaged (the damage is still named).
        #[arg(long)]
        salvage: bool,
    },
    /// Run every CONFIG × seed (the in-process runner, or the processes with --processes),
    /// JOBS at a time, into OUT/<config>/<seed>/, and write OUT/table.md and OUT/table.csv
    /// (mean ± std over seeds of each run's summary.json). Runs already done are kept: an
    /// interrupted sweep run again finishes the missing runs only.
    Sweep {
        /// Run configurations (TOML); each names its rows and folders by its file stem.
        #[arg(required = true)]
        configs: Vec<PathBuf>,
        /// Seeds: a range `1-8`, a list `1,3,5`, or both `1-4,9`.
        #[arg(long, default_value = "1-8")]
        seeds: String,
        /// Runs at a time (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Run through the processes (`supervisor start`) instead of the in-process runner.
        #[arg(long)]
        processes: bool,
        /// Where the runs and the table go.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Performance of a run from its traces: per-stage latency (count, p50, p95, max), IPC hop
    /// latency per message type, the critical path of the median episode, and the share of
    /// wall time the physics sat idle waiting for an Action.
    Inspect {
        /// The run directory (printed by `start`).
        run_dir: PathBuf,
        /// Use the intact prefix of a damaged journal (the damage is still named).
        #[arg(long)]
        salvage: bool,
    },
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
        Cmd::Start { config, seed, rollouts, run_dir, verbose } => {
            prefhrl_supervisor::start(StartOptions { config, seed, rollouts, run_dir, verbose })
        }
        Cmd::Status { run_dir, salvage } => prefhrl_supervisor::status(&run_dir, salvage),
        Cmd::Resume { run_dir, salvage, verbose } => prefhrl_supervisor::resume(&run_dir, salvage, verbose),
        Cmd::Stop { run_dir } => prefhrl_supervisor::stop(&run_dir),
        Cmd::Validate { config } => prefhrl_supervisor::validate(&config),
        Cmd::Report { run_dirs, out, window, salvage } => {
            let out = out.unwrap_or_else(|| run_dirs[0].join("plots"));
            let groups = prefhrl_record::report::Group::from_dirs(&run_dirs).map_err(Failure::Usage)?;
            let runs: Vec<PathBuf> = groups.iter().flat_map(|g| g.runs.iter().cloned()).collect();
            prefhrl_supervisor::check_journals(&runs, salvage).map_err(Failure::Run)?;
            let report = prefhrl_record::report::render_groups(&groups, &out, window as usize).map_err(Failure::Usage)?;
            for w in &report.warnings {
                eprintln!("warning: {w}");
            }
            print!("{}", report.table);
            println!("plots: {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Sweep { configs, seeds, jobs, processes, out } => {
            for c in &configs {
                prefhrl_config::Config::load(c).map_err(|e| Failure::Usage(e.into()))?;
            }
            let seeds = prefhrl_supervisor::sweep::parse_seeds(&seeds).map_err(Failure::Usage)?;
            let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
            use std::io::IsTerminal as _;
            let opts = prefhrl_supervisor::sweep::SweepOptions { configs, seeds, jobs, processes, out, progress_bar: std::io::stderr().is_terminal() };
            let (table, failures) = prefhrl_supervisor::sweep::sweep(&opts).map_err(Failure::Run)?;
            print!("{table}");
            println!("table: {}", opts.out.join("table.md").display());
            if failures.is_empty() {
                Ok(ExitCode::SUCCESS)
            } else {
                for f in &failures {
                    eprintln!("error: {f}");
                }
                Ok(ExitCode::from(1))
            }
        }
        Cmd::Inspect { run_dir, salvage } => {
            let text = prefhrl_supervisor::inspect::inspect(&run_dir, salvage).map_err(Failure::Run)?;
            print!("{text}");
            Ok(ExitCode::SUCCESS)
        }
    }
}
