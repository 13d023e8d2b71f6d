//! The `oracle` process: answers preference queries.
//!
//! * `oracle synthetic --run DIR`: true reward + N(0, σ²) noise ([`prefhrl_oracle::OracleMachine`]);
//!   the supervisor starts it when `oracle.mode = "synthetic"`, or a user attaches it to a run
//!   with `oracle.mode = "attach"`.
//! * `oracle human --run DIR`: a person answers in the terminal (not built yet).

use clap::{Parser, Subcommand};
use prefhrl_protocol::ProcessId;
use prefhrl_runtime::RunArgs;
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(name = "oracle", about = "Answers the preference queries of a prefhrl run")]
struct Cli {
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Debug, Subcommand)]
enum Mode {
    /// Answer with the true reward plus Gaussian noise (the paper's simulated human).
    Synthetic(RunArgs),
    /// Ask a person in this terminal.
    Human(RunArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    match cli.mode {
        Mode::Synthetic(args) => prefhrl_runtime::run_process(ProcessId::Oracle, &args, prefhrl_oracle::OracleMachine::new),
        Mode::Human(_) => {
            eprintln!("oracle human: not built yet (the interactive oracle comes with a later issue); use `oracle synthetic`");
            ExitCode::from(2)
        }
    }
}
