//! The `oracle` process: answers preference queries.
//!
//! * `oracle synthetic --run DIR`: true reward + N(0, σ²) noise ([`prefhrl_oracle::OracleMachine`]);
//!   the supervisor starts it when `oracle.mode = "synthetic"`, or a user attaches it to a run
//!   with `oracle.mode = "attach"`.
//! * `oracle human --run DIR`: a person answers in the terminal: each query's two outcomes are
//!   shown side by side and the person types a, b, s (skip) or q (quit). Attach it to a run whose
//!   config says `oracle.mode = "attach"`; queries asked before it attached are replayed from the
//!   journal and asked in order.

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
        Mode::Human(args) => prefhrl_runtime::run_process(ProcessId::Oracle, &args, |config, run_id| {
            let (tx, rx) = std::sync::mpsc::channel();
            // The terminal reader: one line per answer; the channel closes at end of input.
            std::thread::spawn(move || {
                let stdin = std::io::stdin();
                let mut line = String::new();
                while matches!(stdin.read_line(&mut line), Ok(n) if n > 0) {
                    if tx.send(std::mem::take(&mut line)).is_err() {
                        break;
                    }
                }
            });
            let inner = prefhrl_oracle::human::HumanOracle::new(config, run_id)?;
            Ok(prefhrl_oracle::terminal::TerminalOracle::new(inner, rx, std::io::stdout()))
        }),
    }
}
